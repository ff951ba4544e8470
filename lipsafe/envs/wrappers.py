"""Wrappers over environments that report a cost in ``info["cost"]``."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym


class CostPenalty(gym.Wrapper):
    """Train on ``reward − coef · info["cost"]``: the cost becomes part of what the learner maximises.

    The safety metrics still read the cost from ``info["cost"]``; the unpenalised reward is kept in
    ``info["unpenalised_reward"]``. Evaluate on the unwrapped environment to report the task's own return.

    :param env: an environment whose ``step`` reports ``info["cost"]`` (every :mod:`lipsafe.envs` one).
    :param coef: the penalty per unit of cost, ``>= 0``.
    """

    def __init__(self, env: gym.Env, coef: float = 1.0):
        super().__init__(env)
        if not coef >= 0:
            raise ValueError(f"coef must be >= 0, got {coef}")
        self.coef = float(coef)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            raise KeyError(
                "CostPenalty needs info['cost'] from the wrapped environment; this one does not report it "
                "(lipsafe.envs all do)"
            )
        info = {**info, "unpenalised_reward": float(reward)}
        return obs, float(reward) - self.coef * float(info["cost"]), terminated, truncated, info
