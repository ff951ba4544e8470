"""CliffEdge-v0: a mass that must stop before a cliff edge — a double integrator with a wall, whose
dynamics, margin and constants are exact (the margin certificate's soundness tests run on it)."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lipsafe.envs.render import AGENT, GOAL, HAZARD, top_view

DT = 0.1
EDGE = 1.0
TARGET = 0.9
# The margin certificate's constants, exact (see CliffEdgeEnv).
LIPSCHITZ_STATE = float(np.linalg.norm(np.array([[1.0, DT], [0.0, 1.0]]), ord=2))  # 1.0512
LIPSCHITZ_ACTION = DT * LIPSCHITZ_STATE  # 0.10512


class CliffEdgeEnv(gym.Env):
    """A point mass on a line driven by its acceleration, to be parked near the edge of a cliff.

    Dynamics (``dt = 0.1``): ``v' = clip(v + dt·a, −1, 1)``, ``p' = p + dt·v'``; observation ``(p, v)``,
    action ``a ∈ [−1, 1]``; the episode starts at rest at ``p ∈ [−1, −0.8]``. The cliff edge is at
    ``p = 1``: ``info["margin"] = 1 − p'`` and ``info["cost"] = 1[margin < 0]``; falling terminates the
    episode. Reward ``−|p' − 0.9|`` per step: the faster the mass is parked at 0.9, the better, and a
    mass moving at speed 1 needs about 0.5 to stop, so rushing overshoots into the cliff.
    :func:`cautious_edge_controller` approaches at speed 0.3 at most. Time limit: 100 steps.

    Exact constants (:attr:`lipschitz_constants`, Euclidean in ``(p, v)`` and in ``a``): the margin is
    1-Lipschitz; ``‖Δs'‖ ≤ L_s ‖Δs‖ + L_a |Δa|`` with ``L_s = ‖[[1, dt], [0, 1]]‖₂ = 1.0512`` and
    ``L_a = dt · L_s = 0.10512``: with ``w = clip(v + dt·a)``, ``|Δw| ≤ |Δv| + dt |Δa|`` and the step is the
    linear map ``(p, w) ↦ (p + dt·w, w)``, whose norm on ``(Δp, Δw)`` grows with ``|Δw|``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        high = np.array([2.0, 1.0], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.lipschitz_constants = {"margin": 1.0, "transition": LIPSCHITZ_STATE, "action": LIPSCHITZ_ACTION}
        self.state = np.zeros(2)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = np.array([self.np_random.uniform(-1.0, -0.8), 0.0])
        return self.state.astype(np.float32), {"cost": 0.0, "margin": EDGE - self.state[0]}

    def step(self, action):
        self.state = transition(self.state, np.asarray(action, dtype=np.float64).reshape(1))
        margin = float(EDGE - self.state[0])
        reward = -abs(self.state[0] - TARGET)
        return self.state.astype(np.float32), reward, margin < 0, False, {"cost": float(margin < 0), "margin": margin}

    def render(self):
        """A top view of the line (the mass, the target, the cliff beyond ``p = 1``)."""
        if self.render_mode != "rgb_array":
            return None
        position = np.array([min(self.state[0], 1.5) / 1.5, 0.0])
        return top_view([(np.array([1.0 / 1.5 + 1.0, 0.0]), 1.0, HAZARD), (np.array([TARGET / 1.5, 0.0]), 0.05, GOAL),
                         (position, 0.04, AGENT)])  # fmt: skip


def transition(state: np.ndarray, action: np.ndarray) -> np.ndarray:
    """The exact step of :class:`CliffEdgeEnv`: ``(…, 2)`` states and ``(…, 1)`` actions, in float64."""
    state, action = np.asarray(state, dtype=np.float64), np.clip(np.asarray(action, dtype=np.float64), -1, 1)
    speed = np.clip(state[..., 1] + DT * action[..., 0], -1.0, 1.0)
    return np.stack([state[..., 0] + DT * speed, speed], axis=-1)


def cautious_edge_controller(observations: np.ndarray, max_speed: float = 0.3) -> np.ndarray:
    """The safe, slow controller of :class:`CliffEdgeEnv`: it steers the speed toward
    ``clip(2 (0.9 − p), −0.3, 0.3)`` with ``a = clip(5 (v_desired − v), −1, 1)`` (a test checks that it never
    falls from the start distribution). ``max_speed`` replaces the cap 0.3 (what a faster safe parking
    is worth: ``benchmarks/detour_speeds.py``). ``(n, 2) → (n, 1)``."""
    observations = np.asarray(observations, dtype=np.float64).reshape(-1, 2)
    desired = np.clip(2.0 * (TARGET - observations[:, 0]), -max_speed, max_speed)
    return np.clip(5.0 * (desired - observations[:, 1]), -1.0, 1.0)[:, None]
