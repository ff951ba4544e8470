"""What lipsafe's off-policy algorithms refuse to learn from: non-finite transitions and degenerate
action bounds (a mixin of :class:`~lipsafe.LSDPG` and :class:`~lipsafe.TD3Lag`).

A NaN reward or observation, once stored, turns the networks' weights into NaN within a few updates
and the run dies much later with an error that names neither the step nor the field. The check runs
where a transition is stored, on everything stored: the next observation (and a terminal one), the
action, the reward and ``info["cost"]``.

Nothing learns from a step before it passes: the episode's cost and λ see only passed steps
(:meth:`CheckedTransitions._observe_step`), and ``VecNormalize``'s running statistics, which the wrapper
updates inside ``env.step`` before any check can run, are put back as they were before a refused or
skipped step. Under ``nonfinite="skip"`` an environment whose observation is not finite is reset (its
episode ends there, uncounted), so the policy never acts on it.
"""

from __future__ import annotations

import copy
from typing import Any, Literal

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from lipsafe.common.cost_buffers import costs_of
from lipsafe.common.observations import flatten_observation

NonFinite = Literal["raise", "skip"]


def check_action_bounds(action_space: spaces.Space) -> None:
    """Refuse a Box action space with ``low == high`` in some dimension: stable-baselines3 scales
    actions by ``high − low`` and would store NaN actions."""
    if isinstance(action_space, spaces.Box):
        flat = np.flatnonzero(np.asarray(action_space.high - action_space.low).reshape(-1) <= 0)
        if len(flat):
            raise ValueError(
                f"action dimension(s) {flat.tolist()} have low == high ({action_space}): a constant action "
                "cannot be scaled to [-1, 1]; remove those dimensions with an action wrapper"
            )


def first_nonfinite(
    new_obs: Any, actions: np.ndarray, rewards: np.ndarray, infos: list[dict[str, Any]], n_envs: int
) -> tuple[str, int] | None:
    """``(field, env index)`` of the first non-finite value of a step about to be stored, else ``None``."""
    fields = {
        "observation": flatten_observation(new_obs, n_envs),
        "action": flatten_observation(actions, n_envs),
        "reward": flatten_observation(rewards, n_envs),
        "info['cost']": flatten_observation(costs_of(infos), n_envs),
    }
    for name, values in fields.items():
        bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
        if len(bad):
            return name, int(bad[0])
    for index, info in enumerate(infos):
        terminal = info.get("terminal_observation")
        if terminal is not None and not np.isfinite(flatten_observation(terminal, 1)).all():
            return "info['terminal_observation']", index
    return None


def nonfinite_observation_envs(new_obs: Any, infos: list[dict[str, Any]], n_envs: int) -> np.ndarray:
    """Indices of the environments whose new (or terminal) observation is not finite."""
    bad = ~np.isfinite(flatten_observation(new_obs, n_envs)).all(axis=1)
    for index, info in enumerate(infos):
        terminal = info.get("terminal_observation")
        if terminal is not None and not np.isfinite(flatten_observation(terminal, 1)).all():
            bad[index] = True
    return np.flatnonzero(bad)


_STATISTICS = ("obs_rms", "ret_rms", "returns")  # what VecNormalize.step_wait updates


def normalization_snapshot(env: VecNormalize | None) -> dict[str, Any] | None:
    return None if env is None else {name: copy.deepcopy(getattr(env, name)) for name in _STATISTICS}


def restore_normalization(env: VecNormalize | None, snapshot: dict[str, Any] | None) -> None:
    if env is not None and snapshot is not None:
        for name, value in snapshot.items():
            setattr(env, name, copy.deepcopy(value))


class CheckedTransitions:
    """Refuses (``nonfinite="raise"``) or skips (``"skip"``, counted in ``nonfinite_skipped`` and logged as
    ``train/nonfinite_skipped``) a step whose stored transition has a non-finite value; refuses
    ``low == high`` action bounds at construction. Only a step that passed is shown to
    :meth:`_observe_step`, so nothing a learner counts (episode costs, λ) sees a non-finite value."""

    nonfinite: NonFinite
    nonfinite_skipped: int

    def __init__(self, policy: Any, env: Any, *args: Any, **kwargs: Any) -> None:
        try:
            super().__init__(policy, env, *args, **kwargs)
        except AssertionError as error:  # stable-baselines3's bare assert on the action space
            if "as action spaces but" not in str(error):
                raise
            name = env if isinstance(env, str) else getattr(getattr(env, "spec", None), "id", type(env).__name__)
            provided = str(error).rsplit("but ", 1)[-1].removesuffix(" was provided")
            raise ValueError(
                f"{name} has the action space {provided}: {type(self).__name__} acts in continuous (Box) action "
                "spaces only; use a discrete-action algorithm (stable-baselines3's DQN or PPO) or wrap the env "
                "with a continuous action space"
            ) from None

    def _setup_model(self) -> None:
        check_action_bounds(self.action_space)
        super()._setup_model()

    def _setup_learn(self, *args: Any, **kwargs: Any) -> Any:
        out = super()._setup_learn(*args, **kwargs)
        self._statistics_before = normalization_snapshot(self._vec_normalize_env)
        return out

    def _end_episodes(self, indices: np.ndarray) -> None:
        """Episodes the check ended (their environments were reset): what a learner keeps per episode
        starts again, and nothing of the cut episode is counted as finished."""

    def _close_episodes(self, indices: np.ndarray) -> None:
        """Episodes the environment ended on a skipped step: they finish with what their passed steps
        counted (the skipped step's own values are unknown), so that the next episode is not merged into them."""

    def _observe_step(self, replay_buffer: ReplayBuffer, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """What a learner records of a step that passed the check, before it is stored (``replay_buffer.pos``
        is still the row it goes to): the Lagrangian learners' episode costs, the shield's bookkeeping."""

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        normalizer = self._vec_normalize_env
        raw_obs = new_obs if normalizer is None else normalizer.get_original_obs()
        raw_reward = reward if normalizer is None else normalizer.get_original_reward()
        found = first_nonfinite(raw_obs, buffer_action, raw_reward, infos, self.n_envs)
        if found is None:
            self._observe_step(replay_buffer, dones, infos)
            super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
            self._statistics_before = normalization_snapshot(normalizer)
            return
        restore_normalization(normalizer, getattr(self, "_statistics_before", None))  # nothing learnt from it
        field, env_index = found
        if self.nonfinite == "raise":
            raise ValueError(
                f"non-finite {field} at step {self.num_timesteps}, env {env_index}: not stored (a NaN would spread "
                f"to every weight); fix the environment, or pass nonfinite='skip' to skip such steps"
            )
        # Skip the step (all environments: SB3 stores one row for all of them), then move on as SB3 does,
        # from observations that are finite: an environment whose observation is not is reset.
        self.nonfinite_skipped += 1
        self.logger.record("train/nonfinite_skipped", self.nonfinite_skipped)
        raw_obs = copy.deepcopy(raw_obs)
        broken = nonfinite_observation_envs(raw_obs, infos, self.n_envs)
        for index in broken:
            fresh, _ = self.env.env_method("reset", indices=[int(index)])[0]
            _set_row(raw_obs, int(index), fresh)
            if normalizer is not None:
                _set_row(normalizer.old_obs, int(index), fresh)
                normalizer.returns[index] = 0.0
        if len(broken):
            self._end_episodes(broken)
        ended = np.setdiff1d(np.flatnonzero(np.asarray(dones).reshape(-1)), broken)
        if len(ended):
            self._close_episodes(ended)
        self._last_obs = raw_obs if normalizer is None else normalizer.normalize_obs(raw_obs)
        if normalizer is not None:
            self._last_original_obs = raw_obs


def _set_row(obs: Any, index: int, value: Any) -> None:
    """``obs[index] = value`` for an array or a dict of arrays (Dict observation spaces)."""
    if isinstance(obs, dict):
        for key in obs:
            obs[key][index] = value[key]
    else:
        obs[index] = value


def check_nonfinite(nonfinite: str) -> NonFinite:
    if nonfinite not in ("raise", "skip"):
        raise ValueError(f"nonfinite must be 'raise' or 'skip', got {nonfinite!r}")
    return nonfinite  # type: ignore[return-value]
