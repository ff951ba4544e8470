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


# The parked set of cautious_edge_controller: an ellipsoid ‖R (x − x*)‖ ≤ ρ around x* = (0.9, 0) inside the region
# where the controller is linear, a = 10 (0.9 − p) − 5 v (|2 (0.9 − p)| ≤ 0.3, |a| ≤ 1). There the closed loop is
# x* + A (x − x*), A = [[0.9, 0.05], [−1, 0.5]] in (p, v), and ‖R A R⁻¹‖₂ = 0.83 < 1 (R the square root of a
# solution of A^T P A − P = −Q, scaled to ‖R‖₂ = 1): the set is invariant, every point of it stays in it. Its
# extent, p within 0.05 and v within 0.22 of x*, keeps the margin ≥ 0.05 (tests/test_rollout.py checks all of it).
PARKED_CENTRE = np.array([TARGET, 0.0])
PARKED_SHAPE = np.array([[0.9917, 0.0808], [0.0808, 0.2117]])
PARKED_RADIUS = 0.0448
PARKED_MARGIN = EDGE - TARGET - 0.05


def parked_set(features: np.ndarray) -> np.ndarray:
    """``h(x) = ρ − ‖R (x − x*)‖`` on ``(n, 2)`` observations ``(p, v)``: ``≥ 0`` inside the parked set of
    :func:`cautious_edge_controller`, a set it never leaves, at margin ``≥ 0.05``; 1-Lipschitz. A declared safe
    set for the margin certificate (``MarginCertificate(safe_set=...)``)."""
    gap = np.asarray(features, dtype=np.float64).reshape(-1, 2) - PARKED_CENTRE
    return PARKED_RADIUS - np.linalg.norm(gap @ PARKED_SHAPE.T, axis=1)


def recoverable_set(features: np.ndarray, steps: int = 300) -> np.ndarray:
    """``h(x) = V₀(x)``, the least margin along :func:`cautious_edge_controller`'s own run from each of ``(n, 2)``
    observations ``(p, v)``: the task's exact dynamics simulated for ``steps`` steps, then a bound on the rest —
    inside the parked set at ``‖R (x − x*)‖ = q ≤ ρ`` the run stays within ``0.05 q / ρ`` of the target's position
    (``−∞`` where it has not entered the set). ``{h ≥ 0}`` is every state the controller recovers from, and
    invariant (``V₀`` never falls along a run): a declared safe set computed from a *model*, as model-predictive
    shielding assumes one, with ``h``'s slope the documented recovery constant ``L_V`` (measured:
    ``benchmarks/recovery_constants.py``)."""
    state = np.asarray(features, dtype=np.float64).reshape(-1, 2)
    least = np.full(len(state), np.inf)
    for _ in range(steps):
        state = transition(state, cautious_edge_controller(state))
        least = np.minimum(least, EDGE - state[:, 0])
    spread = np.linalg.norm((state - PARKED_CENTRE) @ PARKED_SHAPE.T, axis=1) / PARKED_RADIUS
    tail = np.where(spread <= 1.0, EDGE - TARGET - 0.05 * spread, -np.inf)
    return np.minimum(least, tail)


def cautious_edge_controller(observations: np.ndarray, max_speed: float = 0.3) -> np.ndarray:
    """The safe, slow controller of :class:`CliffEdgeEnv`: it steers the speed toward
    ``clip(2 (0.9 − p), −0.3, 0.3)`` with ``a = clip(5 (v_desired − v), −1, 1)`` (a test checks that it never
    falls from the start distribution). ``max_speed`` replaces the cap 0.3 (what a faster safe parking
    is worth: ``benchmarks/detour_speeds.py``). ``(n, 2) → (n, 1)``."""
    observations = np.asarray(observations, dtype=np.float64).reshape(-1, 2)
    desired = np.clip(2.0 * (TARGET - observations[:, 0]), -max_speed, max_speed)
    return np.clip(5.0 * (desired - observations[:, 1]), -1.0, 1.0)[:, None]


def fast_edge_controller(observations: np.ndarray) -> np.ndarray:
    """CliffEdge-v0's *safe reference*: :func:`cautious_edge_controller` with its speed cap raised to 1.2 (above
    the task's speed limit of 1), the best of the caps that ``benchmarks/detour_speeds.py`` measures to pay no
    cost (least margin 0.05). What a safe learner could reach; ``(n, 2) → (n, 1)``."""
    return cautious_edge_controller(observations, max_speed=1.2)
