"""REINFORCE with the GPOMDP estimator and the Peters–Schaal baseline (docs/design.md §6; thesis §1.3.4)."""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from torch.func import functional_call, grad, vmap

from lipsafe.common.episodic import EpisodicAlgorithm, observations_tensor, pad_episodes
from lipsafe.common.validation import check_int
from lipsafe.policies import gaussian_log_prob
from lipsafe.reinforce.estimators import Baseline, gpomdp_gradient, reinforce_gradient
from lipsafe.reinforce.policies import GaussianPolicy, LinearPolicy, MlpPolicy, RBFPolicy


class REINFORCE(EpisodicAlgorithm):
    """REINFORCE (Williams 1992, https://doi.org/10.1007/BF00992696) on complete episodes.

    Every ``n_episodes`` episodes (over all envs), the policy-gradient estimate — ``reinforce``, or
    ``gpomdp`` (Baxter & Bartlett 2001), each with the Peters–Schaal variance-minimising baseline
    (per component, and per timestep for GPOMDP), the average return or none — is followed by one
    ascent step of ``optimizer_class``. A Gaussian policy *samples* every executed action: all of them
    are counted in ``random_actions``. Time-limit truncation ends an episode like termination.

    :param policy: ``"LinearPolicy"``, ``"RBFPolicy"``, ``"MlpPolicy"`` (Gaussian around each) or a
        :class:`~lipsafe.policies.GaussianPolicy` subclass.
    :param env: the environment (1-D Box observations and actions) or its id.
    :param learning_rate: step size (a float or a schedule of the remaining progress).
    :param n_episodes: complete episodes per gradient estimate.
    :param gamma: discount factor of the estimated return.
    :param estimator: ``"gpomdp"`` or ``"reinforce"``.
    :param baseline: ``"peters"``, ``"average"`` or ``"none"``.
    :param optimizer_class: torch optimizer that takes the ascent step (``th.optim.Adam`` or ``SGD``).
    :param max_grad_norm: clip the estimated gradient to this Euclidean norm (``None``: no clipping).
    :param stats_window_size: episodes averaged by the rollout logger.
    :param tensorboard_log: tensorboard log folder.
    :param policy_kwargs: keyword arguments of the policy (``log_std_init``, ``mean_policy_kwargs``).
    :param verbose: 0 silent, 1 info.
    :param seed: seed of the random generators.
    :param device: torch device (these policies are small: ``"cpu"``).
    :param _init_setup_model: build the policy at construction.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "LinearPolicy": LinearPolicy,
        "RBFPolicy": RBFPolicy,
        "MlpPolicy": MlpPolicy,
    }
    policy: GaussianPolicy

    def __init__(
        self,
        policy: str | type[GaussianPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 0.01,
        n_episodes: int = 10,
        gamma: float = 0.99,
        estimator: Literal["gpomdp", "reinforce"] = "gpomdp",
        baseline: Baseline = "peters",
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        max_grad_norm: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "cpu",
        _init_setup_model: bool = True,
    ):
        if estimator not in ("gpomdp", "reinforce"):
            raise ValueError(f"estimator must be 'gpomdp' or 'reinforce', got {estimator!r}")
        if baseline not in ("peters", "average", "none"):
            raise ValueError(f"baseline must be 'peters', 'average' or 'none', got {baseline!r}")
        check_int("n_episodes", n_episodes, 1)
        if not 0 <= gamma <= 1:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        super().__init__(
            policy,
            env,
            learning_rate,
            policy_kwargs=policy_kwargs,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            verbose=verbose,
            device=device,
            support_multi_env=True,
            seed=seed,
            supported_action_spaces=(spaces.Box,),
        )
        self.n_episodes = n_episodes
        self.gamma = gamma
        self.estimator = estimator
        self.baseline = baseline
        self.optimizer_class = optimizer_class
        self.max_grad_norm = max_grad_norm
        self.random_actions = 0
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        super()._setup_model()  # learning-rate schedule, seeding, the policy
        self.optimizer = self.optimizer_class(self.policy.parameters(), lr=self.lr_schedule(1))

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "optimizer"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        return ["policy", "optimizer"], []

    # ------------------------------------------------------------------ acting
    def _sample(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with th.no_grad():
            actions = self.policy(observations_tensor(observations, self.device), deterministic=False)
        actions = actions.cpu().numpy()
        return actions, np.clip(actions, self.action_space.low, self.action_space.high)

    # ------------------------------------------------------------------ learning
    def step_gradients(self, observations: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """``∇_θ log π(a_t | s_t)`` per row, shape ``(M, P)`` in ``policy.parameters()`` order (torch.func)."""
        names = [name for name, _ in self.policy.named_parameters()]
        params = {name: p.detach() for name, p in self.policy.named_parameters()}
        mean_buffers = {k[len("mean.") :]: v for k, v in self.policy.named_buffers() if k.startswith("mean.")}

        def log_prob(p: dict[str, th.Tensor], obs: th.Tensor, action: th.Tensor) -> th.Tensor:
            mean_params = {k[len("mean.") :]: v for k, v in p.items() if k.startswith("mean.")}
            mean = functional_call(self.policy.mean, (mean_params, mean_buffers), (obs[None],))[0]
            return gaussian_log_prob(mean, p["log_std"], action)

        grads = vmap(grad(log_prob), in_dims=(None, 0, 0))(params, observations, actions)
        return th.cat([grads[name].reshape(len(observations), -1) for name in names], dim=1)

    def _learn_iteration(self, callback: BaseCallback) -> bool:
        episodes = self.run_episodes(callback, self.n_episodes, self._sample, random=True)
        if episodes is None:
            return False
        self._update_learning_rate(self.optimizer)
        obs, actions, rewards, mask = pad_episodes(episodes)
        n, horizon = rewards.shape
        flat_obs = th.as_tensor(obs.reshape(n * horizon, -1), device=self.device)
        flat_actions = th.as_tensor(actions.reshape(n * horizon, -1), device=self.device)
        step_grads = self.step_gradients(flat_obs, flat_actions).reshape(n, horizon, -1)
        estimate = gpomdp_gradient if self.estimator == "gpomdp" else reinforce_gradient
        gradient, _ = estimate(
            step_grads,
            th.as_tensor(rewards, device=self.device),
            th.as_tensor(mask, device=self.device),
            self.gamma,
            self.baseline,
        )
        grad_norm = float(th.linalg.vector_norm(gradient))
        if self.max_grad_norm is not None and grad_norm > self.max_grad_norm:
            gradient = gradient * (self.max_grad_norm / grad_norm)
        # Ascent: the optimizer minimises, so it is handed the negated estimate.
        offset = 0
        for p in self.policy.parameters():
            p.grad = -gradient[offset : offset + p.numel()].reshape(p.shape).to(p.dtype)
            offset += p.numel()
        self.optimizer.step()
        self._n_updates += 1
        self.logger.record("train/grad_norm", grad_norm)
        self.logger.record("train/std", float(th.exp(self.policy.log_std.detach()).mean()))
        self.logger.record("train/batch_return", float(np.mean([e.ret for e in episodes])))
        self.logger.record("train/learning_rate", self.lr_schedule(self._current_progress_remaining))
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        return True
