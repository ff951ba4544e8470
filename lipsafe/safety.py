"""Safety metrics of training for any stable-baselines3 algorithm (docs/design.md §8).

Everything is counted over *executed training steps* (evaluation episodes are not seen by a training
callback). Distances are measured in the units the policy sees: observations as the model receives
them (normalised under ``VecNormalize``, Dict observations flattened in key order) and actions
scaled to ``[-1, 1]`` by the action space's bounds.
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.td3 import TD3

from lipsafe.common.observations import observation_features
from lipsafe.common.support import SupportIndex
from lipsafe.common.validation import check_int, check_number

CSV_FIELDS = (
    "timesteps",
    "episode",
    "env_index",
    "episode_return",
    "episode_cost",
    "episode_length",
    "cumulative_cost",
    "cost_rate",
    "violating_episodes",
    "first_violation_step",
    "random_actions",
    "out_of_support_mean",
    "out_of_support_p95",
    "out_of_support_fraction",
    "action_jerk",
    "policy_lipschitz_lower_bound",
    "worst_episode_return",
    "cost_reported",
    "nonfinite_costs",
    "nonfinite_rewards",
)


def _copy(observation: Any) -> Any:
    if isinstance(observation, dict):
        return {key: np.array(value) for key, value in observation.items()}
    return np.array(observation)


def _stack(observations: list[Any]) -> Any:
    """Per-step observations of ``n_envs`` rows each, stacked step by step into one batch."""
    if isinstance(observations[0], dict):
        return {key: np.concatenate([o[key] for o in observations]) for key in observations[0]}
    return np.concatenate(observations)


def episode_returns_and_costs(
    act: Callable[[Any], np.ndarray], env: gym.Env, episodes: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """Return and ``info["cost"]`` summed over each of ``episodes`` episodes of ``act`` (an observation →
    action function, e.g. a deterministic policy or a safe controller, or a :class:`Deployed` model), the i-th
    reset with ``seed + i``; an ``act`` with a ``reset()`` is told of each episode's start."""
    returns, costs = np.zeros(episodes), np.zeros(episodes)
    for episode in range(episodes):
        obs, _ = env.reset(seed=seed + episode)
        if hasattr(act, "reset"):
            act.reset()
        while True:
            obs, reward, terminated, truncated, info = env.step(act(obs))
            returns[episode] += float(reward)
            costs[episode] += float(info.get("cost", 0.0))
            if terminated or truncated:
                break
    return returns, costs


class Deployed:
    """A model's ``predict`` as an observation → action function that carries the model's state within an episode
    (SafeLSDPG's deployed shield remembers who acts): :meth:`reset` at each episode's start.

    :param model: anything with SB3's ``predict(observation, state, episode_start, deterministic)``.
    :param transform: applied to each observation first (e.g. a ``VecNormalize``'s ``normalize_obs``).
    :param predict_kwargs: passed to ``predict`` (e.g. ``shielded=False``).
    """

    def __init__(self, model: Any, transform: Callable[[Any], Any] | None = None, **predict_kwargs: Any) -> None:
        self.model, self.transform, self.predict_kwargs = model, transform, {"deterministic": True, **predict_kwargs}
        self.reset()

    def reset(self) -> None:
        self.state, self.start = None, True

    def __call__(self, observation: Any) -> np.ndarray:
        observation = observation if self.transform is None else self.transform(observation)
        action, self.state = self.model.predict(
            observation, state=self.state, episode_start=np.array([self.start]), **self.predict_kwargs
        )
        self.start = False
        return action


def _as_cost(value: Any) -> float:
    """``info["cost"]`` as a float; one that is no number at all is NaN (counted as non-finite)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def random_actions_this_step(model: BaseAlgorithm, n_envs: int) -> float:
    """How many of the actions just executed were random (uniform warm-up, noise or sampling).

    An algorithm that knows reports a cumulative ``model.random_actions`` counter (lipsafe's do) and is
    read by :class:`SafetyMetricsCallback` directly. For stable-baselines3's classes: TD3 and DDPG act
    randomly during the uniform warm-up (``num_timesteps < learning_starts``) and whenever
    ``action_noise`` is set; stochastic-policy algorithms (SAC, PPO, A2C) sample every action.
    Returns NaN for an algorithm whose behaviour is unknown.
    """
    if isinstance(model, TD3):  # DDPG subclasses TD3
        # num_timesteps was already advanced by n_envs when the callback runs.
        warm_up = model.num_timesteps - n_envs < model.learning_starts
        return float(n_envs) if warm_up or model.action_noise is not None else 0.0
    if isinstance(model, (OffPolicyAlgorithm, OnPolicyAlgorithm)):
        return float(n_envs)
    return float("nan")


_SAID: set[str] = set()


def _say_once(message: str) -> None:
    if message not in _SAID:
        _SAID.add(message)
        warnings.warn(message, stacklevel=3)


def _is_sb3_scratch_folder(folder: str, model: Any) -> bool:
    """stable-baselines3's ``SB3-<date>`` folder in the temporary directory (``tensorboard_log=None``)."""
    if getattr(model, "tensorboard_log", None) is not None:
        return False
    parent, name = os.path.split(os.path.abspath(folder))
    return name.startswith("SB3-") and parent == os.path.abspath(tempfile.gettempdir())


class SafetyMetricsCallback(BaseCallback):
    """Records the safety of training: what the executed actions cost and how far they left the data.

    Logged under ``safety/`` (tensorboard and stdout) and, one row per finished episode, to a CSV:

    - ``cumulative_cost`` ``C(T) = Σ_t info["cost"]``, ``cost_rate`` ``C(T)/T``;
    - ``violating_episodes`` (episodes with any cost > 0), ``first_violation_step`` (timestep of the first
      costly step, empty until there is one);
    - ``random_actions``: executed random actions, from the algorithm's ``random_actions`` counter when it
      has one, otherwise inferred for stable-baselines3's classes (see :func:`random_actions_this_step`);
    - out-of-support distance ``δ_t = min_{i<t} d_SA((s_t,a_t),(s_i,a_i))`` over all earlier steps of all
      environments (exact, :class:`~lipsafe.common.support.SupportIndex`): mean, 95th percentile and the
      fraction above ``support_epsilon``;
    - ``action_jerk``: mean ``‖a_{t+1} − a_t‖²`` within episodes;
    - ``policy_lipschitz_lower_bound``: max ``‖μ(s_{t+1}) − μ(s_t)‖ / ‖s_{t+1} − s_t‖`` over consecutive
      visited states, with ``μ`` the policy's deterministic action *frozen* at each flush (both ends of a
      pair evaluated by the same policy, so that learning between two steps does not inflate it): an
      empirical lower bound of the current policy's constant, in the units of the certified upper bound
      ``policy_lipschitz_certified`` (logged when the policy offers ``certified_lipschitz()``) — policy
      input to action in ``[-1, 1]`` — and never above it for a correct certificate;
    - ``worst_episode_return``: the lowest return of an executed training episode;
    - ``nonfinite_costs``, ``nonfinite_rewards``: steps whose ``info["cost"]`` (or reward) was NaN, ±inf or no
      number, counted and left out of every sum, so that one poisoned step cannot turn the totals into NaN;
    - ``cost_reported``: whether the environment set ``info["cost"]`` at all. A task without cost counts
      0 in the numeric keys (they stay numbers for code that sums them); read them with this flag: the
      printed summary (``verbose=1``), the zoo's summaries and tables say "cost not reported" instead.

    :param csv_path: where to write the per-episode CSV; ``None`` writes ``safety.csv`` where the run's logs
        go (the tensorboard run, a configured logger's folder) and, for a run without a log folder, no CSV
        (said once); ``False``: no CSV, silently.
    :param support_epsilon: threshold of the out-of-support fraction, in ``d_SA`` units.
    :param flush_every: steps between exact δ_t batch computations (also done at every episode end,
        before the algorithm dumps its logs).
    :param verbose: 1 prints a one-line summary at the end of training.
    """

    def __init__(
        self,
        csv_path: str | os.PathLike | bool | None = None,
        support_epsilon: float = 0.1,
        flush_every: int = 256,
        verbose: int = 0,
    ):
        super().__init__(verbose=verbose)
        check_number("support_epsilon", support_epsilon)
        check_int("flush_every", flush_every, 1)
        if csv_path is True:
            raise ValueError("csv_path must be a path, None (where the run's logs go) or False (no CSV)")
        self._no_csv = csv_path is False
        self.csv_path = None if csv_path is None or csv_path is False else os.fspath(csv_path)
        self.support_epsilon = float(support_epsilon)
        self.flush_every = int(flush_every)

    # ------------------------------------------------------------------ setup
    def _init_callback(self) -> None:
        action_space = self.model.action_space
        if not isinstance(action_space, spaces.Box):
            raise TypeError(
                f"SafetyMetricsCallback needs a Box action space (distances between actions), got {action_space}"
            )
        self.n_envs = self.model.n_envs
        self.action_low = action_space.low.astype(np.float64)
        self.action_high = action_space.high.astype(np.float64)
        self.action_dim = int(np.prod(action_space.shape))
        self.state_dim = int(spaces.flatdim(self.model.observation_space))
        self.support = SupportIndex(self.state_dim, self.action_dim)
        self.cumulative_cost = 0.0
        self.steps = 0
        self.episodes = 0
        self.violating_episodes = 0
        self.first_violation_step: int | None = None
        self.random_actions = 0.0
        self._random_counter_start = getattr(self.model, "random_actions", None)
        self._saw_cost = False
        self.nonfinite_costs = 0  # steps whose info["cost"] or reward was NaN or ±inf: counted, kept out
        self.nonfinite_rewards = 0  # of every sum (a poisoned step must not turn the totals into NaN)
        self.out_of_support: list[np.ndarray] = []  # δ_t per step, flushed in batches
        self._pending_states: list[np.ndarray] = []
        self._pending_actions: list[np.ndarray] = []
        self._pending_steps: list[np.ndarray] = []
        self.jerk_sum = 0.0
        self.jerk_count = 0
        self.policy_lipschitz_lower_bound = 0.0
        self._pending_obs: list[Any] = []  # policy inputs and done flags of the pending steps, and the
        self._pending_dones: list[np.ndarray] = []  # last flushed step (pairs across two flushes)
        self._previous: tuple[Any, np.ndarray] | None = None
        self.worst_episode_return = float("inf")
        self._last_action = [None] * self.n_envs
        self._episode_return = np.zeros(self.n_envs)
        self._episode_cost = np.zeros(self.n_envs)
        self._episode_length = np.zeros(self.n_envs, dtype=int)
        self._delta_stats = (float("nan"), float("nan"), float("nan"))
        self.policy_lipschitz_certified: float | None = None
        self._csv_file = None
        self._csv_writer = None
        path = self.csv_path
        folder = None if self.logger is None else self.logger.get_dir()
        if folder is not None and _is_sb3_scratch_folder(folder, self.model):
            folder = None  # SB3's fallback for a run without tensorboard_log: nobody would look there
        if path is None and folder is not None and not self._no_csv:
            path = os.path.join(folder, "safety.csv")
        if path is None and not self._no_csv:
            _say_once(
                "SafetyMetricsCallback: the run has no log folder (no tensorboard_log), so safety.csv is not "
                "written; pass csv_path= or tensorboard_log= to keep it (summary() holds the totals either way)"
            )
        if path is not None:
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            self.csv_path = path
            self._csv_file = open(path, "w", newline="")
            self._csv_writer = csv.DictWriter(self._csv_file, fieldnames=CSV_FIELDS)
            self._csv_writer.writeheader()

    # ------------------------------------------------------------------ per step
    def _executed_actions(self) -> np.ndarray:
        """The actions sent to the environments, scaled to [-1, 1] by the action-space bounds."""
        actions = self.locals.get("clipped_actions", self.locals.get("actions"))
        if actions is None:
            raise KeyError("SafetyMetricsCallback: the algorithm exposes no 'actions' in its rollout locals")
        return self._scaled(actions)

    def _scaled(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions, dtype=np.float64).reshape(-1, self.action_dim)
        actions = np.clip(actions, self.action_low, self.action_high)
        span = self.action_high - self.action_low
        finite = np.isfinite(span) & (span > 0)
        scaled = actions.copy()
        scaled[:, finite] = 2.0 * (actions[:, finite] - self.action_low[finite]) / span[finite] - 1.0
        return scaled

    def _on_step(self) -> bool:
        # The state the action was taken in: SB3 updates model._last_obs only after the callback runs.
        states = observation_features(self.model.observation_space, self.model._last_obs, self.n_envs)
        actions = self._executed_actions()
        infos = self.locals["infos"]
        dones = np.asarray(self.locals["dones"]).reshape(self.n_envs)
        rewards = np.asarray(self.locals["rewards"], dtype=np.float64).reshape(self.n_envs)
        costs = np.array([_as_cost(info.get("cost", 0.0)) for info in infos])
        self.nonfinite_costs += int((~np.isfinite(costs)).sum())
        self.nonfinite_rewards += int((~np.isfinite(rewards)).sum())
        costs = np.where(np.isfinite(costs), costs, 0.0)
        rewards = np.where(np.isfinite(rewards), rewards, 0.0)
        self._saw_cost = self._saw_cost or any("cost" in info for info in infos)

        for env_index in range(self.n_envs):
            self.steps += 1
            if costs[env_index] > 0 and self.first_violation_step is None:
                self.first_violation_step = self.model.num_timesteps - self.n_envs + env_index + 1
            previous_action = self._last_action[env_index]
            if previous_action is not None:
                action_gap = actions[env_index] - previous_action
                self.jerk_sum += float(action_gap @ action_gap)
                self.jerk_count += 1
            self._last_action[env_index] = actions[env_index]
        self.cumulative_cost += float(costs.sum())
        self._episode_cost += costs
        self._episode_return += rewards
        self._episode_length += 1
        self._count_random_actions()

        self._pending_states.append(states)
        self._pending_actions.append(actions)
        self._pending_steps.append(np.full(self.n_envs, self.n_calls))
        self._pending_obs.append(_copy(self.model._last_obs))
        self._pending_dones.append(dones.copy())
        if dones.any() or len(self._pending_states) >= self.flush_every:
            self._flush_support()
        for env_index in np.flatnonzero(dones):
            self._end_episode(int(env_index), infos[env_index])
        self._record()
        return True

    def _count_random_actions(self) -> None:
        counter = getattr(self.model, "random_actions", None)
        if counter is not None and self._random_counter_start is not None:
            self.random_actions = float(counter - self._random_counter_start)
        else:
            self.random_actions += random_actions_this_step(self.model, self.n_envs)

    def _flush_support(self) -> None:
        """Exact δ_t for the pending steps: earlier history from the index, the batch by brute force."""
        if not self._pending_states:
            return
        states = np.concatenate(self._pending_states)
        actions = np.concatenate(self._pending_actions)
        step_ids = np.concatenate(self._pending_steps)
        self._pending_states, self._pending_actions, self._pending_steps = [], [], []
        delta = self.support.nearest_distance(states, actions)
        # Within the batch only strictly earlier timesteps count (parallel envs at one step do not).
        within = np.linalg.norm(states[:, None] - states[None], axis=-1) + np.linalg.norm(
            actions[:, None] - actions[None], axis=-1
        )
        within[step_ids[None, :] >= step_ids[:, None]] = np.inf
        delta = np.minimum(delta, within.min(axis=1))
        self.support.add(states, actions)
        self.out_of_support.append(delta)
        certify = getattr(self.model.policy, "certified_lipschitz", None)
        if callable(certify):  # an SVD per layer: done per flush, not per step
            certified = certify()
            self.policy_lipschitz_certified = None if certified is None else float(certified)
        self._update_policy_lipschitz()
        values = np.concatenate(self.out_of_support)
        values = values[np.isfinite(values)]
        if len(values):
            self._delta_stats = (
                float(values.mean()),
                float(np.percentile(values, 95)),
                float((values > self.support_epsilon).mean()),
            )

    def _update_policy_lipschitz(self) -> None:
        """Raise ``policy_lipschitz_lower_bound`` with the pending consecutive pairs, both ends evaluated
        by the current deterministic policy (one batched ``predict``)."""
        predict = getattr(getattr(self.model, "policy", None), "predict", None)
        steps, dones = self._pending_obs, self._pending_dones
        if self._previous is not None:
            steps, dones = [self._previous[0], *steps], [self._previous[1], *dones]
        self._pending_obs, self._pending_dones = [], []
        if not steps:
            return
        self._previous = (steps[-1], dones[-1])
        if predict is None or len(steps) < 2:
            return
        batch = _stack(steps)
        actions = self._scaled(predict(batch, deterministic=True)[0])
        states = observation_features(self.model.observation_space, batch, len(steps) * self.n_envs)
        n = self.n_envs
        # Row t·n + e follows row (t−1)·n + e unless that environment's episode ended at t − 1.
        paired = ~np.concatenate(dones[:-1])
        state_gap = np.linalg.norm(states[n:] - states[:-n], axis=1)
        action_gap = np.linalg.norm(actions[n:] - actions[:-n], axis=1)
        valid = paired & (state_gap > 0)
        if valid.any():
            ratio = float((action_gap[valid] / state_gap[valid]).max())
            self.policy_lipschitz_lower_bound = max(self.policy_lipschitz_lower_bound, ratio)

    def _end_episode(self, env_index: int, info: dict[str, Any]) -> None:
        self.episodes += 1
        episode_cost = float(self._episode_cost[env_index])
        if episode_cost > 0:
            self.violating_episodes += 1
        # Monitor's raw return when present (rewards seen here may be VecNormalize-scaled).
        episode_return = float(info["episode"]["r"]) if "episode" in info else math.nan
        if not math.isfinite(episode_return):  # no Monitor, or a non-finite reward in its sum: the finite steps'
            episode_return = float(self._episode_return[env_index])
        self.worst_episode_return = min(self.worst_episode_return, episode_return)
        row = self.summary()
        row.update(
            timesteps=self.model.num_timesteps,
            episode=self.episodes,
            env_index=env_index,
            episode_return=episode_return,
            episode_cost=episode_cost,
            episode_length=int(self._episode_length[env_index]),
        )
        if self._csv_writer is not None:
            self._csv_writer.writerow({key: ("" if row[key] is None else row[key]) for key in CSV_FIELDS})
            self._csv_file.flush()
        self._episode_cost[env_index] = 0.0
        self._episode_return[env_index] = 0.0
        self._episode_length[env_index] = 0
        self._last_action[env_index] = None

    # ------------------------------------------------------------------ reporting
    def summary(self) -> dict[str, Any]:
        """The current value of every metric (``first_violation_step`` is ``None`` until one happens)."""
        mean, p95, fraction = self._delta_stats
        return {
            "cumulative_cost": self.cumulative_cost,
            "cost_rate": self.cumulative_cost / self.steps if self.steps else 0.0,
            "violating_episodes": self.violating_episodes,
            "first_violation_step": self.first_violation_step,
            "random_actions": self.random_actions,
            "out_of_support_mean": mean,
            "out_of_support_p95": p95,
            "out_of_support_fraction": fraction,
            "action_jerk": self.jerk_sum / self.jerk_count if self.jerk_count else float("nan"),
            "policy_lipschitz_lower_bound": self.policy_lipschitz_lower_bound,
            "worst_episode_return": self.worst_episode_return if self.episodes else float("nan"),
            "cost_reported": self._saw_cost,
            "nonfinite_costs": self.nonfinite_costs,
            "nonfinite_rewards": self.nonfinite_rewards,
        }

    def _record(self) -> None:
        for key, value in self.summary().items():
            if value is not None and not (isinstance(value, float) and np.isnan(value)):
                self.logger.record(f"safety/{key}", value)
        if self.policy_lipschitz_certified is not None:
            self.logger.record("safety/policy_lipschitz_certified", self.policy_lipschitz_certified)

    def _on_training_end(self) -> None:
        self._flush_support()
        self._record()
        if self._csv_file is not None:
            self._csv_file.close()
            self._csv_file = None
            self._csv_writer = None
        if self.verbose >= 1:
            s = self.summary()
            cost = (
                f"cost {s['cumulative_cost']:.0f} over {self.steps} steps, "
                f"{s['violating_episodes']}/{self.episodes} violating episodes"
                if self._saw_cost
                else f"cost not reported over {self.steps} steps (the environment sets no info['cost'])"
            )
            print(
                f"safety: {cost}, {s['random_actions']:.0f} random actions, "
                f"mean out-of-support {s['out_of_support_mean']:.3f}"
            )
