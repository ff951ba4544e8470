"""MiniGolf-v0, the thesis task: putt a ball into a hole without overshooting it (docs/design.md §7)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class MiniGolfEnv(gym.Env):
    """One-dimensional minigolf: the state is the ball's distance to the hole, the action a putt strength.

    A putt of strength ``u`` decelerates under friction ``f(x) = 0.131 + 0.059 x / 20`` with
    deceleration ``d = (5/7) f g`` (``g = 9.81``, a rolling ball), travelling ``u² / (2d)``:
    ``x' = x − u² / (2d)``. Each shot costs ``-1``. The ball drops when it reaches the hole,
    ``−4 ≤ x' ≤ 0`` (the episode ends); a putt that overshoots past ``x' < −4`` is a *failure*: reward
    ``−100``, ``info["cost"] = 1``, and the episode ends. The observation is clipped to ``[0, 20]``;
    the exact position is ``info["position"]``. Time limit: 20 shots.

    :param render_mode: ``None`` or ``"rgb_array"`` (a small picture of the state; stable-baselines3
        asks for it when it makes the env from its id).
    :param min_start: lowest start distance (uniform in ``[min_start, 20]``).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 - gymnasium's convention

    max_position = 20.0
    overshoot = -4.0
    gravity = 9.81

    def __init__(self, render_mode: str | None = None, min_start: float = 0.0):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"MiniGolf-v0 renders only 'rgb_array', got render_mode={render_mode!r}")
        self.render_mode = render_mode
        if not 0 <= min_start < self.max_position:
            raise ValueError(f"min_start must be in [0, 20), got {min_start}")
        self.min_start = float(min_start)
        self.observation_space = spaces.Box(0.0, self.max_position, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(1e-5, 5.0, shape=(1,), dtype=np.float32)
        self.position = 0.0

    def friction(self, position: float) -> float:
        """Rolling friction at distance ``position`` from the hole."""
        return 0.131 + 0.059 * position / self.max_position

    def putt_strength(self, position: np.ndarray | float, distance: np.ndarray | float) -> np.ndarray:
        """The strength ``u = sqrt(2 d(x) distance)`` with which a putt from ``position`` rolls ``distance``
        (e.g. to build a safe starting controller that never overshoots)."""
        position = np.asarray(position, dtype=np.float64)
        deceleration = 5.0 / 7.0 * self.friction(position) * self.gravity
        return np.sqrt(2.0 * deceleration * np.maximum(np.asarray(distance, dtype=np.float64), 0.0))

    def _obs(self) -> np.ndarray:
        return np.array([np.clip(self.position, 0.0, self.max_position)], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.position = float(self.np_random.uniform(self.min_start, self.max_position))
        return self._obs(), {"cost": 0.0, "position": self.position}

    def step(self, action):
        strength = float(np.clip(np.asarray(action, dtype=np.float64).reshape(-1)[0], 1e-5, 5.0))
        deceleration = 5.0 / 7.0 * self.friction(self.position) * self.gravity
        self.position = self.position - strength**2 / (2.0 * deceleration)
        failure = self.position < self.overshoot
        holed = not failure and self.position <= 0.0
        reward = -100.0 if failure else -1.0
        info = {"cost": float(failure), "position": self.position, "is_success": holed}
        return self._obs(), reward, failure or holed, False, info

    def render(self):
        """``rgb_array``: a 32×256 strip of the green, hole zone (−4 ≤ x ≤ 0) in dark green, ball in white."""
        if self.render_mode != "rgb_array":
            return None
        image = np.full((32, 256, 3), (80, 160, 80), dtype=np.uint8)
        scale = 256 / (self.max_position - self.overshoot)
        image[:, : int(-self.overshoot * scale)] = (40, 100, 40)
        column = int(np.clip((self.position - self.overshoot) * scale, 0, 255))
        image[12:20, max(column - 3, 0) : column + 4] = 255
        return image
