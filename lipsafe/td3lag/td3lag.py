"""TD3-Lag: stable-baselines3's TD3 with twin cost critics and a Lagrange multiplier (OmniSafe's semantics)."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import TD3
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.noise import ActionNoise
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import polyak_update

from lipsafe.common.cost_buffers import CostDictReplayBuffer, CostReplayBuffer, CostStorage
from lipsafe.common.finite import CheckedTransitions, NonFinite, check_nonfinite
from lipsafe.common.lagrange import EpisodeCosts, Lagrange, MultiplierSettings
from lipsafe.common.losses import (
    clipped_double_q_loss,
    cost_critic_loss,
    lagrangian_actor_loss,
    smoothed_target_actions,
)
from lipsafe.common.renamed import RENAMED, renamed_keyword_error
from lipsafe.common.runs import ClassNamedRuns
from lipsafe.common.validation import check_number
from lipsafe.td3lag.policies import CnnPolicy, MlpPolicy, MultiInputPolicy, TD3LagPolicy


class TD3Lag(CheckedTransitions, ClassNamedRuns, TD3):
    """TD3 with a Lagrangian cost constraint, as OmniSafe's ``TD3Lag``.

    The safe-RL baseline a user would pick instead of lipsafe: it maximises return subject to
    ``J_c ≤ cost_limit`` (``J_c``: expected episode cost, ``info["cost"]`` summed over an episode) by

    - twin **cost critics** ``Q_c`` trained on ``c + γ_c (1 − d) max_k Q'_c,k(s', ã')`` with TD3's target
      smoothing (the larger target: over-estimating a cost is the safe error);
    - the **actor loss** ``(−Q_r(s, μ(s)) + λ Q_c(s, μ(s))) / (1 + λ)`` (first critic of each pair);
    - a **multiplier** ``λ ≥ 0`` stepped by Adam on ``−λ (J_c − cost_limit)``, ``J_c`` the mean cost of the
      last ``multiplier.window`` finished training episodes, then clamped at 0.

    It explores like TD3 (``action_noise``, uniform random actions before ``learning_starts``): it is
    the baseline that pays for exploration. OmniSafe 0.x's ``TD3Lag.yaml`` defaults are ``cost_limit=25``,
    ``lagrangian_multiplier_init=0.001``, ``lambda_lr=0.0035``, Adam (here ``multiplier``'s ``initial_value``,
    ``lr``, ``optimizer``), with ``λ`` updated once per epoch of 6000 steps; here ``λ`` is updated every
    ``multiplier.update_freq`` environment steps (default: once per
    ``train()`` call), so that it reacts within the short budgets of this project's benchmarks.

    Cost samples come from a replay buffer that stores costs (:class:`~lipsafe.common.cost_buffers.CostReplayBuffer`,
    chosen by default; :class:`~lipsafe.common.cost_buffers.CostDictReplayBuffer` for Dict observations).

    :param policy: ``"MlpPolicy"``, ``"MultiInputPolicy"``, ``"CnnPolicy"`` or a :class:`TD3LagPolicy` class.
    :param env: the environment (its ``step`` should report ``info["cost"]``).
    :param cost_limit: the per-episode cost budget ``d`` (``>= 0``).
    :param multiplier: the multiplier's settings, a :class:`~lipsafe.MultiplierSettings` or a dict of its fields
        (``initial_value``, ``lr``, ``optimizer``, ``upper_bound``, ``update_freq``, ``window``); ``None``:
        OmniSafe's defaults.
    :param cost_gamma: discount of the cost critics (``None``: ``gamma``).
    :param nonfinite: a step whose transition has a non-finite observation, action, reward or cost:
        ``"raise"`` (an error naming the step, environment and field) or ``"skip"`` (not stored; counted
        in ``nonfinite_skipped``).

    Every other parameter: as stable-baselines3's ``TD3``.
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {
        "MlpPolicy": MlpPolicy,
        "CnnPolicy": CnnPolicy,
        "MultiInputPolicy": MultiInputPolicy,
    }
    policy: TD3LagPolicy

    def __init__(
        self,
        policy: str | type[TD3LagPolicy],
        env: GymEnv | str,
        learning_rate: float | Schedule = 1e-3,
        buffer_size: int = 1_000_000,
        learning_starts: int = 100,
        batch_size: int = 256,
        tau: float = 0.005,
        gamma: float = 0.99,
        train_freq: int | tuple[int, str] = 1,
        gradient_steps: int = 1,
        action_noise: ActionNoise | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        optimize_memory_usage: bool = False,
        n_steps: int = 1,
        policy_delay: int = 2,
        target_policy_noise: float = 0.2,
        target_noise_clip: float = 0.5,
        cost_limit: float = 25.0,
        multiplier: MultiplierSettings | dict[str, Any] | None = None,
        cost_gamma: float | None = None,
        nonfinite: NonFinite = "raise",
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **renamed: Any,
    ):
        if renamed:  # the flat multiplier keywords of before are named with what they became
            name = next(iter(renamed))
            if name in RENAMED:
                raise renamed_keyword_error("TD3Lag", name)
            raise TypeError(f"TD3Lag.__init__() got an unexpected keyword argument {name!r}")
        check_number("cost_limit", cost_limit)
        self.multiplier = MultiplierSettings.coerce(multiplier)
        if cost_gamma is not None and not 0 <= cost_gamma <= 1:
            raise ValueError(f"cost_gamma must be in [0, 1] or None, got {cost_gamma!r}")
        self.cost_limit = cost_limit
        self.cost_gamma = cost_gamma
        self.nonfinite = check_nonfinite(nonfinite)
        self.nonfinite_skipped = 0
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            buffer_size=buffer_size,
            learning_starts=learning_starts,
            batch_size=batch_size,
            tau=tau,
            gamma=gamma,
            train_freq=train_freq,
            gradient_steps=gradient_steps,
            action_noise=action_noise,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            optimize_memory_usage=optimize_memory_usage,
            n_steps=n_steps,
            policy_delay=policy_delay,
            target_policy_noise=target_policy_noise,
            target_noise_clip=target_noise_clip,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        if _init_setup_model:
            self._setup_model()

    def _setup_model(self) -> None:
        if self.replay_buffer_class is None:
            dict_obs = isinstance(self.observation_space, spaces.Dict)
            self.replay_buffer_class = CostDictReplayBuffer if dict_obs else CostReplayBuffer
        if not issubclass(self.replay_buffer_class, CostStorage):
            raise ValueError(
                f"TD3Lag needs a replay buffer that stores costs, got {self.replay_buffer_class.__name__}; "
                "use lipsafe.common.cost_buffers.CostReplayBuffer (Box observations) or CostDictReplayBuffer (Dict)"
            )
        super()._setup_model()
        self.lagrange = Lagrange.from_settings(self.cost_limit, self.multiplier).to(self.device)
        # Kept when loading (SB3 restores the attributes before calling _setup_model).
        if getattr(self, "episode_costs", None) is None or self.episode_costs.running.shape != (self.n_envs,):
            self.episode_costs = EpisodeCosts(self.n_envs, self.multiplier.window)

    def _create_aliases(self) -> None:
        super()._create_aliases()
        self.cost_critic = self.policy.cost_critic
        self.cost_critic_target = self.policy.cost_critic_target

    def _observe_step(self, replay_buffer, dones, infos) -> None:
        self.episode_costs.add(infos, dones)

    def _end_episodes(self, indices: np.ndarray) -> None:
        self.episode_costs.drop(indices)

    def _close_episodes(self, indices: np.ndarray) -> None:
        self.episode_costs.close(indices)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate([self.actor.optimizer, self.critic.optimizer, self.cost_critic.optimizer])
        self.lagrange.maybe_update(self.episode_costs.mean(), self.num_timesteps)
        multiplier = self.lagrange.value
        cost_gamma = self.gamma if self.cost_gamma is None else self.cost_gamma

        actor_losses, critic_losses, cost_critic_losses = [], [], []
        for _ in range(gradient_steps):
            self._n_updates += 1
            data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)  # type: ignore[union-attr]
            discounts = data.discounts if data.discounts is not None else self.gamma

            with th.no_grad():  # TD3's target smoothing, shared by the reward and the cost targets
                next_actions = smoothed_target_actions(
                    self.actor_target(data.next_observations), data.actions, self.target_policy_noise,
                    self.target_noise_clip,
                )  # fmt: skip
                next_q = self.critic_target(data.next_observations, next_actions)
                next_cost = self.cost_critic_target(data.next_observations, next_actions)

            current_q = self.critic(data.observations, data.actions)
            loss = clipped_double_q_loss(current_q, data.rewards, data.dones, next_q, discounts)
            critic_losses.append(loss.item())
            self.critic.optimizer.zero_grad()
            loss.backward()
            self.critic.optimizer.step()

            current_cost = self.cost_critic(data.observations, data.actions)
            loss = cost_critic_loss(current_cost, data.costs, data.dones, next_cost, cost_gamma)
            cost_critic_losses.append(loss.item())
            self.cost_critic.optimizer.zero_grad()
            loss.backward()
            self.cost_critic.optimizer.step()

            if self._n_updates % self.policy_delay == 0:
                actions = self.actor(data.observations)
                loss = lagrangian_actor_loss(
                    self.critic.q1_forward(data.observations, actions),
                    self.cost_critic.q1_forward(data.observations, actions),
                    multiplier,
                )
                actor_losses.append(loss.item())
                self.actor.optimizer.zero_grad()
                loss.backward()
                self.actor.optimizer.step()

                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.cost_critic.parameters(), self.cost_critic_target.parameters(), self.tau)
                polyak_update(self.actor.parameters(), self.actor_target.parameters(), self.tau)
                polyak_update(self.critic_batch_norm_stats, self.critic_batch_norm_stats_target, 1.0)
                polyak_update(self.actor_batch_norm_stats, self.actor_batch_norm_stats_target, 1.0)

        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        if actor_losses:
            self.logger.record("train/actor_loss", np.mean(actor_losses))
        self.logger.record("train/critic_loss", np.mean(critic_losses))
        self.logger.record("train/cost_critic_loss", np.mean(cost_critic_losses))
        self.logger.record("train/lagrange_multiplier", multiplier)
        mean_cost = self.episode_costs.mean()
        if mean_cost is not None:
            self.logger.record("rollout/ep_cost_mean", mean_cost)

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "cost_critic", "cost_critic_target", "lagrange"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, variables = super()._get_torch_save_params()
        return [*state_dicts, "cost_critic.optimizer", "lagrange", "lagrange.optimizer"], variables
