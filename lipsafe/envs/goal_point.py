"""A goal-conditioned point in the plane: the smallest task of the gymnasium-robotics kind (Dict
observation with ``observation`` / ``achieved_goal`` / ``desired_goal``, a vectorised
``compute_reward``, ``info["is_success"]``), for hindsight relabelling without MuJoCo.

The point moves by ``dt · a`` (``a`` in [-1, 1]², clipped to the unit square); a new goal is drawn
uniformly in the square at each reset. Sparse reward: ``-1`` until the point is within
``distance_threshold`` of the goal, ``0`` there (FetchReach's convention); dense: minus the distance.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lipsafe.envs.render import AGENT, GOAL, top_view


class GoalPointEnv(gym.Env):
    """:param reward_type: ``"sparse"`` or ``"dense"``.
    :param distance_threshold: success radius around the goal.
    :param dt: step length at full action.
    :param render_mode: ``None`` or ``"rgb_array"`` (a 256×256 top view)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        reward_type: Literal["sparse", "dense"] = "sparse",
        distance_threshold: float = 0.1,
        dt: float = 0.1,
        render_mode: str | None = None,
    ):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        if reward_type not in ("sparse", "dense"):
            raise ValueError(f"reward_type must be 'sparse' or 'dense', got {reward_type!r}")
        self.reward_type = reward_type
        self.distance_threshold = float(distance_threshold)
        self.dt = float(dt)
        box = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-1.0, 1.0, (2,), dtype=np.float32)
        self._position = np.zeros(2, dtype=np.float32)
        self._goal = np.zeros(2, dtype=np.float32)

    def compute_reward(self, achieved_goal: np.ndarray, desired_goal: np.ndarray, info: Any) -> np.ndarray:
        """Reward of reaching ``achieved_goal`` when ``desired_goal`` is wanted (batched over leading axes)."""
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        if self.reward_type == "dense":
            return -distance.astype(np.float32)
        return -(distance > self.distance_threshold).astype(np.float32)

    def _obs(self) -> dict[str, np.ndarray]:
        return {
            "observation": self._position.copy(),
            "achieved_goal": self._position.copy(),
            "desired_goal": self._goal.copy(),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._position = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        self._goal = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        return self._obs(), {"is_success": self._success(), "cost": 0.0}

    def _success(self) -> float:
        return float(np.linalg.norm(self._position - self._goal) <= self.distance_threshold)

    def step(self, action: np.ndarray):
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        self._position = np.clip(self._position + self.dt * action, -1.0, 1.0).astype(np.float32)
        reward = float(self.compute_reward(self._position, self._goal, None))
        return self._obs(), reward, False, False, {"is_success": self._success(), "cost": 0.0}

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return top_view([(self._goal, self.distance_threshold, GOAL), (self._position, 0.04, AGENT)])
