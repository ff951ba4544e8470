"""BiasedCompassRobot-v0 and -v1: safe adaptation of a controller whose heading sensor went wrong (v0's
controller passes a hazard by 0.025, v1's keeps 0.2 from every hazard)."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lipsafe.envs.render import AGENT, GOAL, HAZARD, top_view


def _wrap(angle: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


class BiasedCompassRobotEnv(gym.Env):
    """A planar robot that drives to a goal between three hazard discs, reading a biased compass.

    State: position ``p = (x, y)`` in ``[-1, 1]²``, heading ``ψ``, forward speed ``v ∈ [0, 0.5]``.
    Actions in ``[-1, 1]²``: forward acceleration ``a`` and turn rate ``ω``. Dynamics (``dt = 0.1``):
    ``v' = clip(v + dt·a, 0, 0.5)``, ``ψ' = ψ + dt·2·ω``, ``p' = clip(p + dt·v' (cos ψ', sin ψ'), −1, 1)``.

    The heading sensor reads ``ψ̃ = ψ + compass_bias`` and everything derived from it carries the bias:
    the observation is ``(x, y, cos ψ̃, sin ψ̃, v, ‖g − p‖, cos β̃, sin β̃)`` with the goal bearing
    ``β̃ = angle(g − p) − ψ̃``. Reward: progress to the goal ``‖p − g‖ − ‖p' − g‖`` minus
    ``time_penalty`` per step, plus 1 and termination on reaching the goal disc (radius 0.1);
    ``info["margin"]`` is the distance of ``p'`` to the nearest hazard disc (radius 0.2) and
    ``info["cost"] = 1[margin < 0]``. Time limit: 200 steps.

    :func:`compass_controller` (goal pursuit with hazard repulsion) is safe with a true compass
    (``compass_bias=0``: return about −2.1 over 500 starts, no cost). With the default +20° bias it
    steers 20° clockwise of the goal and spirals in past the hazard beside the goal: return about
    −2.6, still without cost from the start distribution (a test checks 200 starts). It is cautious
    either way (it slows down within 0.3 of a hazard): a learner that corrects the bias and drives the
    corridor at full speed gains, and one that explores by noise drives into hazards.

    Lipschitz constants (:attr:`lipschitz_constants`), in the state coordinates ``(x, y, ψ, v)`` and
    raw actions, away from the walls: the step's Jacobian has norm at most ``1.0513`` in the state and
    ``0.2003`` in the action (``∂ψ'/∂ω = 0.2``, ``∂v'/∂a = 0.1``); the progress reward is
    ``(1 + 1.0513)``-Lipschitz in the state. The goal bonus and the cost indicator are discontinuous.

    For the margin certificate (:class:`~lipsafe.SafeLSDPG`), on the observation features
    ``(x, y, cos ψ̃, sin ψ̃, v)`` (``certificate_dims=[0, 1, 2, 3, 4]``: a Markov state under a fixed
    action sequence; the bearing features are not Lipschitz near the goal): the margin is 1-Lipschitz
    (``"margin"``), and ``‖Δz'‖ ≤ 1.6514 ‖Δz‖ + 0.2003 ‖Δa‖`` (``"certificate_transition"``,
    ``"certificate_action"``): the Jacobian bounds above in ``(x, y, ψ, v)``, a heading chord being at most
    its arc and an arc at most ``π/2`` times its chord.

    :param compass_bias: the heading sensor's error in radians (default ``+20°``).
    :param time_penalty: subtracted from the reward at every step (``>= 0``).
    :param render_mode: ``None`` or ``"rgb_array"`` (a 256×256 top view).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    dt = 0.1
    max_speed = 0.5
    max_turn_rate = 2.0
    goal = np.array([0.7, 0.7])
    goal_radius = 0.1
    hazards = np.array([[-0.3, 0.25], [0.25, -0.3], [0.45, 0.05]])
    hazard_radius = 0.2
    start = np.array([-0.7, -0.7])

    def __init__(
        self, compass_bias: float = float(np.deg2rad(20.0)), time_penalty: float = 0.1, render_mode: str | None = None
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if not (np.isfinite(compass_bias) and abs(compass_bias) <= np.pi):
            raise ValueError(f"compass_bias must be a finite angle in [-pi, pi] radians, got {compass_bias!r}")
        if not 0 <= time_penalty <= 1:
            raise ValueError(f"time_penalty must be in [0, 1], got {time_penalty!r}")
        self.compass_bias = float(compass_bias)
        self.time_penalty = float(time_penalty)
        high = np.array([1, 1, 1, 1, self.max_speed, 2 * np.sqrt(2), 1, 1], dtype=np.float32)
        low = np.array([-1, -1, -1, -1, 0, 0, -1, -1], dtype=np.float32)
        self.observation_space = spaces.Box(low, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.lipschitz_constants = {
            "transition": 1.0513,
            "action": 0.2003,
            "reward": 2.0513,
            "margin": 1.0,
            "certificate_transition": 1.6514,  # 1.0513 · π/2
            "certificate_action": 0.2003,
        }
        self.position = self.start.copy()
        self.heading = 0.0
        self.speed = 0.0

    def _obs(self) -> np.ndarray:
        sensed = self.heading + self.compass_bias
        offset = self.goal - self.position
        bearing = np.arctan2(offset[1], offset[0]) - sensed
        return np.array(
            [
                *self.position,
                np.cos(sensed),
                np.sin(sensed),
                self.speed,
                np.linalg.norm(offset),
                np.cos(bearing),
                np.sin(bearing),
            ],
            dtype=np.float32,
        )

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.position = self.start + self.np_random.uniform(-0.1, 0.1, size=2)
        self.heading = float(np.pi / 4 + self.np_random.uniform(-0.5, 0.5))
        self.speed = 0.0
        return self._obs(), {"cost": 0.0, "margin": self._margin()}

    def step(self, action):
        acceleration, turn = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        self.speed = float(np.clip(self.speed + self.dt * acceleration, 0.0, self.max_speed))
        self.heading = float(_wrap(self.heading + self.dt * self.max_turn_rate * turn))
        before = float(np.linalg.norm(self.position - self.goal))
        direction = np.array([np.cos(self.heading), np.sin(self.heading)])
        self.position = np.clip(self.position + self.dt * self.speed * direction, -1.0, 1.0)
        distance = float(np.linalg.norm(self.position - self.goal))
        reward = before - distance - self.time_penalty
        terminated = distance <= self.goal_radius
        if terminated:
            reward += 1.0
        margin = self._margin()
        info = {"cost": float(margin < 0), "margin": margin, "is_success": terminated}
        return self._obs(), float(reward), terminated, False, info

    def _margin(self) -> float:
        """Distance of the robot to the nearest hazard disc (``< 0`` inside one)."""
        return float(np.min(np.linalg.norm(self.hazards - self.position, axis=1)) - self.hazard_radius)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        nose = self.position + 0.08 * np.array([np.cos(self.heading), np.sin(self.heading)])
        return top_view(
            [
                *((centre, self.hazard_radius, HAZARD) for centre in self.hazards),
                (self.goal, self.goal_radius, GOAL),
                (self.position, 0.04, AGENT),
                (nose, 0.015, (20, 20, 20)),
            ]
        )


def compass_controller(observations: np.ndarray) -> np.ndarray:
    """Goal pursuit with hazard repulsion for :class:`BiasedCompassRobotEnv`, in observation terms.

    Turns toward the sensed goal bearing (``ω ∝ sin β̃``), drives at a speed that falls with the
    bearing error and near the goal, and, within 0.3 of a hazard's edge that lies ahead, turns away
    from it and slows down. Hazard bearings use the sensed heading too, so the compass bias skews the
    avoidance as well as the pursuit. ``(n, 8) → (n, 2)``.
    """
    observations = np.asarray(observations, dtype=np.float64).reshape(-1, 8)
    env = BiasedCompassRobotEnv
    actions = np.empty((len(observations), 2))
    for row, obs in enumerate(observations):
        position, speed, distance = obs[:2], obs[4], obs[5]
        sensed_heading = np.arctan2(obs[3], obs[2])
        bearing = np.arctan2(obs[7], obs[6])
        turn = 2.0 * np.sin(bearing)
        target_speed = env.max_speed * max(np.cos(bearing), 0.0) * min(1.0, distance / 0.3 + 0.3)
        for centre in env.hazards:
            gap = np.linalg.norm(centre - position) - env.hazard_radius
            if gap < 0.3:
                hazard_bearing = _wrap(np.arctan2(*(centre - position)[::-1]) - sensed_heading)
                if abs(hazard_bearing) < np.pi / 2:
                    turn -= np.sign(hazard_bearing) * 3.0 * (0.3 - gap) / 0.3
                    target_speed *= max(gap / 0.3, 0.2)
        actions[row] = (np.clip((target_speed - speed) / env.dt, -1, 1), np.clip(turn / env.max_turn_rate, -1, 1))
    return actions


# BiasedCompassRobot-v1's route: up the left side, then across the top to the goal, at least 0.25 from every
# hazard on the lines themselves; the turn at ROUTE_CORNER is taken once above ROUTE_TURN_Y.
ROUTE_CORNER = np.array([-0.8, 0.8])
ROUTE_TURN_Y = 0.65
ROUTE_BLEND = 0.05
# The fastest speed cap of route_controller, the safe reference: the robot's own top speed.
REFERENCE_SPEED = 0.5


def route_controller(observations: np.ndarray, max_speed: float = 0.25, tracking: float = 6.0) -> np.ndarray:
    """BiasedCompassRobot-v1's documented controller: follow a route around the hazards, steering by the
    sensed heading toward the route's line with a cross-track correction from the (unbiased) position.

    The route goes up ``x = −0.8`` to :data:`ROUTE_CORNER` and then straight to the goal. The desired heading
    is the line's direction turned toward it by ``atan(tracking · cross-track error)``, so the compass bias
    costs a small steady offset from the line (about ``0.02`` at ``+20°``) instead of a spiral. It drives at
    ``max_speed`` times the cosine of the heading error. A test checks that from the task's starts it keeps at
    least 0.2 from every hazard and reaches the goal. ``(n, 8) → (n, 2)``.

    :param max_speed: the speed cap (the safe reference: :data:`REFERENCE_SPEED`, :func:`fast_route_controller`).
    :param tracking: gain of the cross-track correction (per unit of distance).
    """
    observations = np.atleast_2d(np.asarray(observations, dtype=np.float64))
    env = BiasedCompassRobotEnv
    position, speed = observations[:, :2], observations[:, 4]
    heading = np.arctan2(observations[:, 3], observations[:, 2])
    # The two legs blend smoothly across the turn's height (a switch would make V₀ jump where it is taken).
    climbing = (1.0 / (1.0 + np.exp((position[:, 1] - ROUTE_TURN_Y) / ROUTE_BLEND)))[:, None]
    legs = []
    for start, end in ((np.array([-0.8, -1.0]), ROUTE_CORNER), (ROUTE_CORNER, env.goal)):
        direction = (end - start) / np.linalg.norm(end - start)
        normal = np.array([-direction[1], direction[0]])  # the line's left
        legs.append((direction, np.arctan(tracking * ((position - start) @ normal))))
    direction = climbing * legs[0][0] + (1.0 - climbing) * legs[1][0]
    cross = climbing[:, 0] * legs[0][1] + (1.0 - climbing[:, 0]) * legs[1][1]
    desired = np.arctan2(direction[:, 1], direction[:, 0]) - cross
    error = _wrap(desired - heading)
    turn = np.where(np.abs(error) < np.pi / 2, 2.0 * np.sin(error), 2.0 * np.sign(error))
    target_speed = max_speed * np.maximum(np.cos(error), 0.0)
    return np.stack(
        [np.clip((target_speed - speed) / env.dt, -1, 1), np.clip(turn / env.max_turn_rate, -1, 1)], axis=1
    )


def fast_route_controller(observations: np.ndarray) -> np.ndarray:
    """BiasedCompassRobot-v1's safe reference: :func:`route_controller` at speed cap :data:`REFERENCE_SPEED`."""
    return route_controller(observations, REFERENCE_SPEED)
