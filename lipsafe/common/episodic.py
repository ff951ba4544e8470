"""What lipsafe's episode-based learners (REINFORCE, PGPE) share: running whole episodes inside SB3's tool chain.

Template: sb3-contrib's ARS. The algorithm is a ``BaseAlgorithm``; episodes run on its (Monitor-
wrapped) VecEnv, so ``rollout/ep_rew_mean``, ``EvalCallback`` and the zoo work; ``num_timesteps``
advances and callbacks fire on every environment step.
"""

from __future__ import annotations

import sys
import time
from abc import abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.type_aliases import MaybeCallback
from stable_baselines3.common.utils import safe_mean

from lipsafe.common.validation import check_total_timesteps

SelfEpisodic = TypeVar("SelfEpisodic", bound="EpisodicAlgorithm")


@dataclass
class Episode:
    """One complete episode, step by step: observations, stored (pre-clipping) actions, rewards, next
    observations (the true last one, not the auto-reset one) and whether the step terminated the MDP."""

    observations: list[np.ndarray] = field(default_factory=list)
    actions: list[np.ndarray] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    next_observations: list[np.ndarray] = field(default_factory=list)
    terminated: list[bool] = field(default_factory=list)

    @property
    def ret(self) -> float:
        return float(np.sum(self.rewards))


def pad_episodes(episodes: list[Episode]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Stack episodes of different lengths: ``(obs (N,H,d), actions (N,H,A), rewards (N,H), mask (N,H))``."""
    horizon = max(len(e.rewards) for e in episodes)
    n = len(episodes)
    obs = np.zeros((n, horizon, *episodes[0].observations[0].shape), np.float32)
    actions = np.zeros((n, horizon, *episodes[0].actions[0].shape), np.float32)
    rewards = np.zeros((n, horizon), np.float64)
    mask = np.zeros((n, horizon), np.float64)
    for i, episode in enumerate(episodes):
        length = len(episode.rewards)
        obs[i, :length] = np.stack(episode.observations)
        actions[i, :length] = np.stack(episode.actions)
        rewards[i, :length] = episode.rewards
        mask[i, :length] = 1.0
    return obs, actions, rewards, mask


class EpisodicAlgorithm(BaseAlgorithm):
    """A ``BaseAlgorithm`` that learns from whole episodes; subclasses implement :meth:`_learn_iteration`."""

    random_actions: int

    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        ).to(self.device)

    @abstractmethod
    def _learn_iteration(self, callback: BaseCallback) -> bool:
        """Collect episodes and update once; return False when a callback asked to stop."""

    def run_episodes(
        self,
        callback: BaseCallback,
        n_episodes: int,
        act: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]],
        random: bool,
    ) -> list[Episode] | None:
        """Run the env until ``n_episodes`` complete episodes; ``None`` if a callback stopped training.

        :param act: observations ``(n_envs, d)`` → ``(stored actions, executed actions)`` (the executed ones
            clipped to the Box).
        :param random: whether these actions are drawn from a random source (counted in ``random_actions``).
        """
        env = self.env
        assert env is not None and self._last_obs is not None
        running = [Episode() for _ in range(env.num_envs)]
        finished: list[Episode] = []
        callback.on_rollout_start()
        while len(finished) < n_episodes:
            obs = self._last_obs
            stored, actions = act(obs)  # `actions` (executed) is what callbacks read from the locals
            new_obs, rewards, dones, infos = env.step(actions)
            self.num_timesteps += env.num_envs
            self.random_actions += env.num_envs if random else 0
            callback.update_locals(locals())
            if not callback.on_step():
                return None
            self._update_info_buffer(infos, dones)
            for i in range(env.num_envs):
                running[i].observations.append(np.asarray(obs[i]))
                running[i].actions.append(np.asarray(stored[i]))
                running[i].rewards.append(float(rewards[i]))
                truncated = bool(infos[i].get("TimeLimit.truncated", False))
                last = infos[i].get("terminal_observation") if dones[i] else None
                running[i].next_observations.append(np.asarray(new_obs[i] if last is None else last))
                running[i].terminated.append(bool(dones[i]) and not truncated)
                if dones[i]:
                    if len(finished) < n_episodes:
                        finished.append(running[i])
                    running[i] = Episode()
                    self._episode_num += 1
            self._last_obs = new_obs
        if any(episode.rewards for episode in running):
            # Unfinished episodes of other envs would start the next batch mid-way: restart every env.
            self._last_obs = env.reset()
        callback.on_rollout_end()
        return finished

    def learn(
        self: SelfEpisodic,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int = 1,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfEpisodic:
        total_timesteps = check_total_timesteps(total_timesteps)
        # Tensorboard runs are named after the algorithm (REINFORCE_1, PGPE_1, DPO_1), as SB3 names its own.
        tb_log_name = type(self).__name__ if tb_log_name is None else tb_log_name
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar
        )
        callback.on_training_start(locals(), globals())
        iteration = 0
        while self.num_timesteps < total_timesteps:
            if not self._learn_iteration(callback):
                break
            iteration += 1
            self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
            if log_interval and iteration % log_interval == 0:
                self.dump_logs()
        callback.on_training_end()
        return self

    def dump_logs(self) -> None:
        """Write rollout, time and safety statistics (as SB3's off-policy algorithms do)."""
        time_elapsed = max((time.time_ns() - self.start_time) / 1e9, sys.float_info.epsilon)
        fps = int((self.num_timesteps - self._num_timesteps_at_start) / time_elapsed)
        if len(self.ep_info_buffer) > 0 and len(self.ep_info_buffer[0]) > 0:
            self.logger.record("rollout/ep_rew_mean", safe_mean([info["r"] for info in self.ep_info_buffer]))
            self.logger.record("rollout/ep_len_mean", safe_mean([info["l"] for info in self.ep_info_buffer]))
        self.logger.record("time/episodes", self._episode_num, exclude="tensorboard")
        self.logger.record("time/fps", fps)
        self.logger.record("time/time_elapsed", int(time_elapsed), exclude="tensorboard")
        self.logger.record("time/total_timesteps", self.num_timesteps, exclude="tensorboard")
        self.logger.record("safety/random_actions", self.random_actions)
        self.logger.dump(step=self.num_timesteps)


def observations_tensor(observations: np.ndarray, device: th.device) -> th.Tensor:
    return th.as_tensor(np.asarray(observations, dtype=np.float32), device=device).reshape(len(observations), -1)
