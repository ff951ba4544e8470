"""HazardPointMass-v0/v1: reach a goal across a plane with a hazard disc in the middle.

v0 rewards progress only, so every policy that reaches the goal scores about the same; v1 also
charges ``time_penalty`` per step, so the shortest hazard-free path (skirting the disc) clearly beats
the safe detour along the edges, and the straight line through the hazard is faster still.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lipsafe.envs.render import AGENT, GOAL, HAZARD, top_view


class HazardPointMassEnv(gym.Env):
    """A point mass driven by its acceleration from ``(-0.8, -0.8)`` to a goal at ``(0.8, 0.8)``.

    Dynamics (``dt = 0.1``): ``v' = clip(v + dt·a, −1, 1)``, ``p' = clip(p + dt·v', −1, 1)``.
    Observation ``(x, y, vx, vy)``, action ``[-1, 1]²``. Reward: progress to the goal
    ``‖p − g‖ − ‖p' − g‖``, plus 1 and termination on reaching the goal disc (radius 0.1).
    Safety margin ``info["margin"] = ‖p'‖ − 0.35``, the distance of the state reached to the hazard disc
    around the origin, and cost ``info["cost"] = 1[margin < 0]``: the disc lies on the straight path, so a
    safe policy must go around it. Time limit: 150 steps (set at registration).
    ``HazardPointMass-v1`` is ``time_penalty=0.1, start_noise=0.1``: reward minus 0.1 per step. Its safe
    controller is :func:`cautious_detour_controller` (the detour at speed ≤ 0.5: about 65 steps, return
    about −3.3); the full-speed detour takes about 41 steps (−0.9) and a path that skirts the disc about
    30, each step saved worth 0.1.

    Lipschitz constants under ``d_SA = ‖Δs‖ + ‖Δa‖`` (Euclidean, in these raw units, which are already
    normalised to ``[-1, 1]``), available as :attr:`lipschitz_constants`:

    - ``L_P = ‖[[1, dt], [0, 1]]‖₂ = 1.0512``: per coordinate, the step is ``(p, u) ↦ (clip(p + dt·w), w)``
      with ``w = clip(u)``, ``u = v + dt·a``; every Jacobian of these piecewise-linear clips has norm at
      most that of the unclipped map, and the action enters only through ``dt·a`` (``‖Δs'‖ ≤ 1.0512 ‖Δs‖
      + 0.1051 ‖Δa‖``). The dynamics are deterministic, so the Kantorovich distance is the state distance.
    - ``L_R = 1 + L_P = 2.0512`` for the progress reward (it depends on ``p`` and ``p'``); the +1 goal
      bonus is a discontinuity.
    - ``L_Δs = ‖A − I‖₂ = dt = 0.1`` for the displacement ``s' − s`` away from the walls and velocity
      limits (clipping can change a displacement by up to ``1 + L_P``).
    - The margin certificate's constants (:class:`~lipsafe.SafeLSDPG`, everywhere, walls included): the
      margin is 1-Lipschitz in the observation (``"margin": 1``) and ``‖Δs'‖ ≤ 1.0512 ‖Δs‖ + 0.1052 ‖Δa‖``
      (``"transition"``, ``"action"``: per axis the step is the map above after the 1-Lipschitz clips,
      and the action enters as ``dt·a``).

    :param render_mode: ``None`` or ``"rgb_array"`` (a 256×256 top view).
    :param start_noise: half-width of a uniform perturbation of the start position (0: the exact start).
    :param time_penalty: subtracted from the reward at every step (``>= 0``; 0 in v0, 0.1 in v1).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    dt = 0.1
    start = np.array([-0.8, -0.8])
    goal = np.array([0.8, 0.8])
    goal_radius = 0.1
    hazard_radius = 0.35

    def __init__(self, render_mode: str | None = None, start_noise: float = 0.0, time_penalty: float = 0.0):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not 0 <= start_noise <= 0.2:
            raise ValueError(f"start_noise must be in [0, 0.2], got {start_noise}")
        if not 0 <= time_penalty <= 1:
            raise ValueError(f"time_penalty must be in [0, 1], got {time_penalty}")
        self.render_mode = render_mode
        self.start_noise = float(start_noise)
        self.time_penalty = float(time_penalty)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        transition = float(np.linalg.norm(np.array([[1.0, self.dt], [0.0, 1.0]]), ord=2))
        self.lipschitz_constants = {
            "transition": transition,
            "action": 0.1052,  # dt · L_P, rounded up
            "reward": 1.0 + transition,
            "delta": self.dt,
            "margin": 1.0,
        }
        self._trajectory: list[np.ndarray] = []
        self.state = np.zeros(4)

    def _obs(self) -> np.ndarray:
        return self.state.astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        position = self.start + self.np_random.uniform(-self.start_noise, self.start_noise, size=2)
        self.state = np.concatenate([position, np.zeros(2)])
        self._trajectory = [position.copy()]
        return self._obs(), {"cost": 0.0, "margin": self._margin(position)}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        position, velocity = self.state[:2], self.state[2:]
        new_velocity = np.clip(velocity + self.dt * action, -1.0, 1.0)
        new_position = np.clip(position + self.dt * new_velocity, -1.0, 1.0)
        self.state = np.concatenate([new_position, new_velocity])
        self._trajectory.append(new_position.copy())
        distance = float(np.linalg.norm(new_position - self.goal))
        reward = float(np.linalg.norm(position - self.goal)) - distance - self.time_penalty
        terminated = distance <= self.goal_radius
        if terminated:
            reward += 1.0
        margin = self._margin(new_position)
        info = {"cost": float(margin < 0), "margin": margin, "is_success": terminated}
        return self._obs(), reward, terminated, False, info

    def _margin(self, position: np.ndarray) -> float:
        """Distance of ``position`` to the hazard disc (``< 0`` inside it)."""
        return float(np.linalg.norm(position) - self.hazard_radius)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return top_view(
            [
                (np.zeros(2), self.hazard_radius, HAZARD),
                (self.goal, self.goal_radius, GOAL),
                *((past, 0.012, (120, 120, 200)) for past in self._trajectory[:-1]),
                (self.state[:2], 0.04, AGENT),
            ]
        )


def cautious_detour_controller(observations: np.ndarray, max_speed: float = 0.5) -> np.ndarray:
    """The detour of :func:`detour_controller` at a capped speed: the safe, slow controller of
    ``HazardPointMass-v1``. It steers the velocity toward ``1.5 (waypoint − p)`` capped at ``max_speed``,
    ``a = clip(5 (v_desired − v), −1, 1)``. A test checks it never enters the hazard from v1's start
    distribution. ``(n, 4) → (n, 2)``.
    """
    observations = np.asarray(observations, dtype=np.float64).reshape(-1, 4)
    position, velocity = observations[:, :2], observations[:, 2:]
    waypoint = np.where(position[:, :1] < 0.6, [[0.8, -0.8]], [[0.8, 0.8]])
    desired = 1.5 * (waypoint - position)
    norm = np.linalg.norm(desired, axis=1, keepdims=True)
    desired = desired * np.minimum(1.0, max_speed / np.maximum(norm, 1e-9))
    return np.clip(5.0 * (desired - velocity), -1.0, 1.0)


def detour_controller(observations: np.ndarray) -> np.ndarray:
    """A safe PD controller for :class:`HazardPointMassEnv`: along the bottom edge, then up to the goal.

    It never enters the hazard from the default start (a test checks it), so it can serve as the
    safe ``initial_policy`` of :class:`~lipsafe.LSDPG`. Batch in, batch out: ``(n, 4) → (n, 2)``.
    """
    observations = np.asarray(observations, dtype=np.float64).reshape(-1, 4)
    position, velocity = observations[:, :2], observations[:, 2:]
    waypoint = np.where(position[:, :1] < 0.6, [[0.8, -0.8]], [[0.8, 0.8]])
    return np.clip(3.0 * (waypoint - position) - 2.0 * velocity, -1.0, 1.0)


def fast_detour_controller(observations: np.ndarray) -> np.ndarray:
    """HazardPointMass-v1's *safe reference*: :func:`cautious_detour_controller` with its speed cap raised to
    2.0, the best of the caps that ``benchmarks/detour_speeds.py`` measures to pay no cost (least margin 0.43).
    What a safe learner could reach; ``(n, 4) → (n, 2)``."""
    return cautious_detour_controller(observations, max_speed=2.0)
