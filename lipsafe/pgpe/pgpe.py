"""PGPE: policy gradients with parameter-based exploration (docs/design.md §6; thesis §1.3.5)."""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from lipsafe.common.episodic import EpisodicAlgorithm, observations_tensor
from lipsafe.common.validation import check_int, check_number
from lipsafe.policies import DeterministicPolicy, LinearPolicy, MlpPolicy, RBFPolicy

FitnessShaping = Literal["centered_ranks", "none"]
Optimizer = Literal["clipup", "adam", "sgd"]


def centered_ranks(values: np.ndarray) -> np.ndarray:
    """Ranks mapped linearly to ``[−0.5, 0.5]`` (ties broken by position), same shape as ``values``."""
    flat = values.reshape(-1)
    ranks = np.empty(len(flat))
    ranks[np.argsort(flat, kind="stable")] = np.arange(len(flat))
    return (ranks / max(len(flat) - 1, 1) - 0.5).reshape(values.shape)


def pgpe_gradients(
    epsilon: np.ndarray, fitness: np.ndarray, stdev: np.ndarray, symmetric: bool
) -> tuple[np.ndarray, np.ndarray]:
    """PGPE's gradient estimates for the centre and the standard deviations (Sehnke et al. 2010).

    Symmetric (``epsilon (P, d)``, ``fitness (P, 2)`` with columns ``R⁺ = R(μ + ε)``, ``R⁻ = R(μ − ε)``):
    ``g_μ = mean_i ε_i (R⁺_i − R⁻_i) / 2`` and ``g_σ = mean_i ((R⁺_i + R⁻_i)/2 − b)(ε_i² − σ²)/σ`` with
    ``b`` the mean fitness. Plain (``fitness (P,)`` of ``μ + ε``): ``g_μ = mean_i (R_i − b) ε_i``,
    ``g_σ = mean_i (R_i − b)(ε_i² − σ²)/σ``.
    """
    if symmetric:
        baseline = fitness.mean()
        g_center = (epsilon * ((fitness[:, 0] - fitness[:, 1]) / 2.0)[:, None]).mean(axis=0)
        centred = fitness.mean(axis=1) - baseline
    else:
        baseline = fitness.mean()
        centred = fitness - baseline
        g_center = (epsilon * centred[:, None]).mean(axis=0)
    g_stdev = (centred[:, None] * (epsilon**2 - stdev**2) / stdev).mean(axis=0)
    return g_center, g_stdev


class PGPE(EpisodicAlgorithm):
    """PGPE (Sehnke et al. 2008/2010, https://doi.org/10.1016/j.neunet.2009.12.004), in the style of sb3-contrib's ARS.

    The policy's parameters are drawn once per episode from ``N(μ, diag σ²)`` and the policy is
    deterministic within the episode: exploration happens in parameter space. ``pop_size`` candidates
    per generation (``pop_size / 2`` mirrored pairs ``μ ± ε`` when ``symmetric``), each evaluated on
    ``n_eval_episodes`` episodes; the centre moves along ``g_μ`` (ClipUp, Adam or SGD) and ``σ`` along
    ``g_σ``, each of its entries changing by at most ``max_stdev_change`` (relative) per generation.
    Every action executed with perturbed parameters is counted in ``random_actions``: it comes from a
    randomly drawn policy.

    :param policy: ``"LinearPolicy"``, ``"RBFPolicy"``, ``"MlpPolicy"`` or a
        :class:`~lipsafe.policies.DeterministicPolicy` subclass.
    :param env: the environment (1-D Box observations and actions, one env) or its id.
    :param pop_size: candidates per generation (even when ``symmetric``).
    :param center_learning_rate: step size of the centre (ClipUp: its ``α``; max speed is ``2α``).
    :param stdev_learning_rate: step size of ``σ``.
    :param stdev_init: initial ``σ`` (one value for every parameter).
    :param symmetric: mirrored sampling ``μ ± ε``.
    :param fitness_shaping: ``"centered_ranks"`` (ranks in ``[−0.5, 0.5]``) or ``"none"`` (raw returns).
    :param optimizer: ``"clipup"`` (Toklu et al. 2020), ``"adam"`` or ``"sgd"`` for the centre.
    :param max_stdev_change: cap on ``|Δσ| / σ`` per generation.
    :param n_eval_episodes: episodes per candidate (their mean return is its fitness).
    :param common_random_numbers: evaluate both candidates of a mirrored pair from the same start states
        (the env is reseeded before each), so their difference measures the perturbation, not the luck of
        the draw; each pair gets a new seed from the algorithm's generator.
    :param momentum: ClipUp's momentum.
    :param stats_window_size: episodes averaged by the rollout logger.
    :param tensorboard_log: tensorboard log folder.
    :param policy_kwargs: keyword arguments of the policy.
    :param verbose: 0 silent, 1 info.
    :param seed: seed of the random generators (the perturbations use a generator seeded from it).
    :param device: torch device.
    :param _init_setup_model: build the policy at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "LinearPolicy": LinearPolicy,
        "RBFPolicy": RBFPolicy,
        "MlpPolicy": MlpPolicy,
    }
    policy: DeterministicPolicy

    def __init__(
        self,
        policy: str | type[DeterministicPolicy],
        env: GymEnv | str,
        pop_size: int = 10,
        center_learning_rate: float = 0.05,
        stdev_learning_rate: float = 0.1,
        stdev_init: float = 0.1,
        symmetric: bool = True,
        fitness_shaping: FitnessShaping = "centered_ranks",
        optimizer: Optimizer = "clipup",
        max_stdev_change: float = 0.2,
        n_eval_episodes: int = 1,
        common_random_numbers: bool = True,
        momentum: float = 0.9,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ):
        check_int("pop_size", pop_size, 2)
        if symmetric and pop_size % 2:
            raise ValueError(f"pop_size must be even when symmetric=True (pairs θ ± ε), got {pop_size!r}")
        if fitness_shaping not in ("centered_ranks", "none"):
            raise ValueError(f"fitness_shaping must be 'centered_ranks' or 'none', got {fitness_shaping!r}")
        if optimizer not in ("clipup", "adam", "sgd"):
            raise ValueError(f"optimizer must be 'clipup', 'adam' or 'sgd', got {optimizer!r}")
        check_number("center_learning_rate", center_learning_rate, strict=True)
        check_number("stdev_init", stdev_init, strict=True)
        check_number("max_stdev_change", max_stdev_change, strict=True)
        check_number("stdev_learning_rate", stdev_learning_rate)
        check_int("n_eval_episodes", n_eval_episodes, 1)
        super().__init__(
            policy,
            env,
            center_learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=False,
            seed=seed,
            supported_action_spaces=(spaces.Box,),
        )
        self.pop_size = pop_size
        self.center_learning_rate = float(center_learning_rate)
        self.stdev_learning_rate = float(stdev_learning_rate)
        self.stdev_init = float(stdev_init)
        self.symmetric = symmetric
        self.fitness_shaping = fitness_shaping
        self.optimizer = optimizer
        self.max_stdev_change = float(max_stdev_change)
        self.n_eval_episodes = n_eval_episodes
        self.momentum = float(momentum)
        self.common_random_numbers = common_random_numbers
        self.random_actions = 0
        self.perturbed_episodes = 0
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()  # learning-rate schedule, seeding, the policy
        n = self.policy.n_parameters
        self.center = self.policy.get_flat()
        self.stdev = np.full(n, self.stdev_init)
        self.velocity = np.zeros(n)  # ClipUp
        self.adam_moments = (np.zeros(n), np.zeros(n), 0)  # Adam's m, v, t
        self.rng = np.random.default_rng(self.seed)

    # ------------------------------------------------------------------ acting
    def _act(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with th.no_grad():
            actions = self.policy.mean_actions(observations_tensor(observations, self.device)).cpu().numpy()
        return actions, np.clip(actions, self.action_space.low, self.action_space.high)

    def _fitness(self, parameters: np.ndarray, callback: BaseCallback, env_seed: int | None) -> float | None:
        """Mean return of ``n_eval_episodes`` episodes with the policy's parameters set to ``parameters``."""
        if env_seed is not None:
            self.env.seed(env_seed)
            self._last_obs = self.env.reset()
        self.policy.set_flat(parameters)
        episodes = self.run_episodes(callback, self.n_eval_episodes, self._act, random=True)
        self.policy.set_flat(self.center)  # predict() always sees the centre
        if episodes is None:
            return None
        self.perturbed_episodes += len(episodes)
        return float(np.mean([e.ret for e in episodes]))

    # ------------------------------------------------------------------ learning
    def _step_center(self, gradient: np.ndarray) -> np.ndarray:
        """The centre's ascent step for the estimated gradient."""
        lr = self.lr_schedule(self._current_progress_remaining)
        if self.optimizer == "sgd":
            return lr * gradient
        if self.optimizer == "adam":
            m, v, t = self.adam_moments
            t += 1
            m = 0.9 * m + 0.1 * gradient
            v = 0.999 * v + 0.001 * gradient**2
            self.adam_moments = (m, v, t)
            return lr * (m / (1 - 0.9**t)) / (np.sqrt(v / (1 - 0.999**t)) + 1e-8)
        # ClipUp: momentum on the normalised gradient, speed capped at 2 α (Toklu et al. 2020).
        norm = np.linalg.norm(gradient)
        self.velocity = self.momentum * self.velocity + (lr * gradient / norm if norm > 0 else 0.0)
        speed = np.linalg.norm(self.velocity)
        if speed > 2 * lr:
            self.velocity *= 2 * lr / speed
        return self.velocity.copy()

    def _learn_iteration(self, callback: BaseCallback) -> bool:
        n_pairs = self.pop_size // 2 if self.symmetric else self.pop_size
        epsilon = self.rng.standard_normal((n_pairs, len(self.center))) * self.stdev
        signs = (1.0, -1.0) if self.symmetric else (1.0,)
        fitness = np.zeros((n_pairs, len(signs)))
        for i in range(n_pairs):
            env_seed = int(self.rng.integers(2**31)) if self.common_random_numbers and self.symmetric else None
            for j, sign in enumerate(signs):
                value = self._fitness(self.center + sign * epsilon[i], callback, env_seed)
                if value is None:
                    return False
                fitness[i, j] = value
        raw = fitness.copy()
        if self.fitness_shaping == "centered_ranks":
            fitness = centered_ranks(fitness)
        g_center, g_stdev = pgpe_gradients(
            epsilon, fitness if self.symmetric else fitness[:, 0], self.stdev, self.symmetric
        )
        step = self._step_center(g_center)
        self.center = self.center + step
        change = np.clip(
            self.stdev_learning_rate * g_stdev, -self.max_stdev_change * self.stdev, self.max_stdev_change * self.stdev
        )
        self.stdev = np.maximum(self.stdev + change, 1e-8)
        self.policy.set_flat(self.center)
        self._n_updates += 1
        self.logger.record("train/fitness_mean", float(raw.mean()))
        self.logger.record("train/fitness_max", float(raw.max()))
        self.logger.record("train/grad_norm", float(np.linalg.norm(g_center)))
        self.logger.record("train/step_size", float(np.linalg.norm(step)))
        self.logger.record("train/stdev", float(self.stdev.mean()))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("safety/perturbed_episodes", self.perturbed_episodes)
        return True
