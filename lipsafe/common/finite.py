"""What lipsafe's off-policy algorithms refuse to learn from: non-finite transitions and degenerate
action bounds (a mixin of :class:`~lipsafe.LSDPG` and :class:`~lipsafe.TD3Lag`).

A NaN reward or observation, once stored, turns the networks' weights into NaN within a few updates
and the run dies much later with an error that names neither the step nor the field. The check runs
where a transition is stored, on everything stored: the next observation (and a terminal one), the
action, the reward and ``info["cost"]``.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from gymnasium import spaces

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


class CheckedTransitions:
    """Refuses (``nonfinite="raise"``) or skips (``"skip"``, counted in ``nonfinite_skipped`` and logged as
    ``train/nonfinite_skipped``) a step whose stored transition has a non-finite value; refuses
    ``low == high`` action bounds at construction. Only a step that passed is shown to
    :meth:`_observe_step`, so nothing a learner counts (episode costs, λ) sees a non-finite value."""

    nonfinite: NonFinite
    nonfinite_skipped: int

    def _setup_model(self) -> None:
        check_action_bounds(self.action_space)
        super()._setup_model()

    def _observe_step(self, replay_buffer: Any, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """What a learner records of a step that passed the check, before it is stored (``replay_buffer.pos``
        is still the row it goes to): the Lagrangian learners' episode costs, the shield's bookkeeping."""

    def _store_transition(self, replay_buffer, buffer_action, new_obs, reward, dones, infos) -> None:
        found = first_nonfinite(new_obs, buffer_action, reward, infos, self.n_envs)
        if found is None:
            self._observe_step(replay_buffer, dones, infos)
            return super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        field, env_index = found
        if self.nonfinite == "raise":
            raise ValueError(
                f"non-finite {field} at step {self.num_timesteps}, env {env_index}: not stored (a NaN would spread "
                f"to every weight); fix the environment, or pass nonfinite='skip' to skip such steps"
            )
        # Skip the step (all environments: SB3 stores one row for all of them), then move on as SB3 does.
        self.nonfinite_skipped += 1
        self.logger.record("train/nonfinite_skipped", self.nonfinite_skipped)
        self._last_obs = new_obs
        if self._vec_normalize_env is not None:
            self._last_original_obs = self._vec_normalize_env.get_original_obs()


def check_nonfinite(nonfinite: str) -> NonFinite:
    if nonfinite not in ("raise", "skip"):
        raise ValueError(f"nonfinite must be 'raise' or 'skip', got {nonfinite!r}")
    return nonfinite  # type: ignore[return-value]
