"""The episode in progress, rebuilt on resume: what ``train -i`` needs to continue a run exactly.

A checkpoint holds the model, its replay buffer and the random-number states of the learner, but not the
environments, which cannot be pickled in general (file handles, simulators). What can be kept is how each
environment's current episode began and what was done in it since: the state of its reset generator
before the reset (or the seed it was reset with) and the actions executed. :class:`RecordedEpisode`, the
outermost wrapper of every training environment the zoo makes, keeps both; on resume each environment is
reset from that generator state and the actions are executed again, so the environment (and the Monitor
and TimeLimit wrappers beneath it, which see the same steps) is where the straight run's was.

This is exact for an environment whose reset draws only from its own ``np_random`` and whose steps are a
function of the state, the action and that generator (gymnasium's own environments, lipsafe's, MuJoCo's);
an environment drawing from a generator of its own that the zoo cannot reach is caught by comparing the
rebuilt observation with the checkpoint's, and the resumed run then starts a new episode, with a warning.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


def _generator(env: gym.Env) -> np.random.Generator | None:
    return getattr(env.unwrapped, "_np_random", None)


class RecordedEpisode(gym.Wrapper):
    """Keeps the current episode's start (reset generator state, seed, options) and its actions."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self._start: dict[str, Any] | None = None
        self._actions: list[np.ndarray] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        generator = _generator(self.env)
        state = None if generator is None else generator.bit_generator.state
        self._start = {"generator": state, "seed": seed, "options": options}
        self._actions = []
        return self.env.reset(seed=seed, options=options)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict]:
        self._actions.append(np.array(action, copy=True))
        return self.env.step(action)

    def episode_record(self) -> dict[str, Any] | None:
        """How the current episode began and its actions so far (``None`` before the first reset)."""
        return None if self._start is None else {"start": dict(self._start), "actions": list(self._actions)}

    def rebuild_episode(self, record: dict[str, Any]) -> Any:
        """Reset as ``record``'s episode was reset and execute its actions again; returns the observation."""
        start = record["start"]
        if start["seed"] is None and start["generator"] is not None:
            self.env.unwrapped.np_random.bit_generator.state = start["generator"]
        observation, _ = self.reset(seed=start["seed"], options=start["options"])
        for action in record["actions"]:
            observation, *_ = self.step(action)
        return observation
