"""PixelPoint-v0: a point driven to a goal past a hazard, seen only through a small grayscale top view."""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lipsafe.common.validation import check_int
from lipsafe.envs.render import AGENT, GOAL, HAZARD, pixel_centres, top_view


class PixelPointEnv(gym.Env):
    """A kinematic point in ``[-1, 1]²`` observed as a ``size × size × 1`` uint8 frame (the image task).

    State: position ``p``. Actions in ``[-1, 1]²`` are velocities: ``p' = clip(p + dt·a, −1, 1)``,
    ``dt = 0.1``. Reward ``‖p − g‖ − ‖p' − g‖`` (progress to the goal ``g = (0.6, 0.6)``) plus 1 and
    termination on reaching the goal disc (radius 0.15); ``info["cost"] = 1`` while ``p'`` is inside the
    hazard disc (radius 0.25) at the origin. Starts are uniform over ``[−0.9, 0.9]²`` outside both discs
    (at least 0.2 beyond their edges), so the direction to drive depends on where the frame shows the
    agent — no constant action does the task — and from the far side the straight line crosses the
    hazard. Time limit: 50 steps.

    The observation is the frame alone (hazard, goal and agent discs drawn by
    :func:`~lipsafe.envs.render.top_view`, averaged to gray): the state is fully visible, since the
    dynamics have no velocity. Frames are a step function of ``p`` (one pixel is ``2 / size`` wide), so
    pixel distances are not Lipschitz in ``p``; the learner sees only them. ``state`` holds ``p``.

    :param size: side of the frame in pixels (``>= 36``, what SB3's ``NatureCNN`` needs).
    :param render_mode: ``None`` or ``"rgb_array"`` (a 256×256 colour top view).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    dt = 0.1
    goal = np.array([0.6, 0.6])
    goal_radius = 0.15
    hazard_radius = 0.25
    agent_radius = 0.1

    def __init__(self, size: int = 36, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        check_int("size", size, 36)  # SB3's NatureCNN needs at least 36 pixels
        self.size = size
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, shape=(size, size, 1), dtype=np.uint8)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.state = np.zeros(2)

    def _discs(self) -> list[tuple[np.ndarray, float, tuple[int, int, int]]]:
        return [
            (np.zeros(2), self.hazard_radius, HAZARD),
            (self.goal, self.goal_radius, GOAL),
            (self.state, self.agent_radius, AGENT),
        ]

    def _obs(self) -> np.ndarray:
        frame = top_view(self._discs(), size=self.size).astype(np.float64).mean(axis=2, keepdims=True)
        return frame.round().astype(np.uint8)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        while True:  # rejection sampling: a handful of draws on average
            self.state = self.np_random.uniform(-0.9, 0.9, size=2)
            clear_goal = np.linalg.norm(self.state - self.goal) > self.goal_radius + 0.2
            if clear_goal and np.linalg.norm(self.state) > self.hazard_radius + 0.2:
                return self._obs(), {"cost": 0.0}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(2), -1.0, 1.0)
        position = self.state
        self.state = np.clip(position + self.dt * action, -1.0, 1.0)
        distance = float(np.linalg.norm(self.state - self.goal))
        reward = float(np.linalg.norm(position - self.goal)) - distance
        terminated = distance <= self.goal_radius
        if terminated:
            reward += 1.0
        cost = float(np.linalg.norm(self.state) <= self.hazard_radius)
        return self._obs(), reward, terminated, False, {"cost": cost, "is_success": terminated}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return top_view(self._discs())


def _agent_positions(frames: np.ndarray) -> np.ndarray:
    """Where each frame shows the agent: the centre of its disc's pixels (gray level of ``AGENT``)."""
    frames = np.asarray(frames)
    size = frames.shape[-2] if frames.shape[-1] == 1 else frames.shape[-1]  # channels last or first
    frames = frames.reshape(-1, size, size)  # one frame or a batch
    level = round(sum(AGENT) / 3)
    coords = pixel_centres(size)  # the inverse of top_view's pixel grid
    mask = frames == level
    count = np.maximum(mask.sum(axis=(1, 2)), 1)
    x = (mask * coords[None, None, :]).sum(axis=(1, 2)) / count
    y = (mask * -coords[None, :, None]).sum(axis=(1, 2)) / count
    return np.stack([x, y], axis=1)


def pixel_point_controller(frames: np.ndarray, clearance: float = 0.45, speed: float = 1.0) -> np.ndarray:
    """A safe controller of ``PixelPoint-v0`` that reads only the frame: it locates the agent's disc
    and drives at ``speed`` toward the goal, or, when the straight line would pass within ``clearance``
    of the hazard's centre, toward the side waypoint ``±0.5 (−1, 1)/√2`` on the agent's side of the
    diagonal. Safe but clumsy: it dithers across the diagonal behind the hazard, so it reaches the goal
    from about 70 % of the starts (a test checks 200 starts: no cost, at least 60 % reached).
    ``(n, 36, 36, 1)`` (or channels first, or one unbatched frame) ``→ (n, 2)``.
    """
    positions = _agent_positions(frames)
    goal = PixelPointEnv.goal
    to_goal = goal - positions
    # Distance from the hazard's centre (the origin) to the segment position → goal.
    along = np.clip(-(positions * to_goal).sum(axis=1) / np.maximum((to_goal**2).sum(axis=1), 1e-12), 0.0, 1.0)
    closest = np.linalg.norm(positions + along[:, None] * to_goal, axis=1)
    side = np.sign(positions[:, 1] - positions[:, 0])  # which side of the diagonal through the hazard
    side = np.where(side == 0, 1.0, side)
    waypoints = side[:, None] * np.array([[-1.0, 1.0]]) * 0.5 / np.sqrt(2.0)
    target = np.where((closest < clearance)[:, None], waypoints, goal)
    heading = target - positions
    heading /= np.maximum(np.linalg.norm(heading, axis=1, keepdims=True), 1e-9)
    return np.clip(heading * speed, -1.0, 1.0)
