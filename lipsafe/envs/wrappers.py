"""Wrappers over environments that report a cost in ``info["cost"]``."""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np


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


class NonFiniteAt(gym.Wrapper):
    """Make one field of the ``step``-th step non-finite: a fault injector for testing a pipeline's
    handling of a diverging simulator (``LSDPG(nonfinite=...)``, ``benchmarks/faults.py``).

    :param env: any environment; for ``field="cost"`` one that reports ``info["cost"]``.
    :param field: ``"observation"`` (all NaN), ``"reward"`` (``inf``) or ``"cost"`` (``info["cost"]`` NaN).
    :param step: which step, counted from 1 over the wrapper's life (resets do not restart the count).
    """

    fields = ("observation", "reward", "cost")

    def __init__(self, env: gym.Env, field: str, step: int = 20):
        super().__init__(env)
        if field not in self.fields:
            raise ValueError(f"field must be one of {self.fields}, got {field!r}")
        if step < 1:
            raise ValueError(f"step must be >= 1, got {step}")
        self.field, self.at, self.steps = field, int(step), 0

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.steps += 1
        if self.steps == self.at:
            if self.field == "observation":
                obs = np.full_like(obs, np.nan)
            elif self.field == "reward":
                reward = float("inf")
            else:
                info = {**info, "cost": float("nan")}
        return obs, reward, terminated, truncated, info
