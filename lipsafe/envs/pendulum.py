"""ConstrainedPendulum-v0: Pendulum-v1 started near upright, with a cost outside a safe angle (DESIGN.md §7)."""

from __future__ import annotations

import numpy as np
from gymnasium.envs.classic_control.pendulum import PendulumEnv, angle_normalize


class ConstrainedPendulumEnv(PendulumEnv):
    """Pendulum-v1's dynamics and reward, starting near the upright position.

    ``info["cost"] = 1`` when the pole leaves the safe cone ``|θ| > safe_angle`` (θ = 0 is upright),
    so a policy that swings the pole down to explore pays for it. Time limit: 200 steps.

    :param render_mode: as Pendulum-v1 (rendering needs pygame).
    :param g: gravity, as Pendulum-v1.
    :param safe_angle: half-width of the safe cone in radians.
    :param start_angle: start angle drawn uniformly in ``[-start_angle, start_angle]``.
    :param start_speed: start angular speed drawn uniformly in ``[-start_speed, start_speed]``.
    """

    def __init__(
        self,
        render_mode: str | None = None,
        g: float = 10.0,
        safe_angle: float = 0.5,
        start_angle: float = 0.2,
        start_speed: float = 0.2,
    ):
        super().__init__(render_mode=render_mode, g=g)
        if not 0 <= start_angle < safe_angle <= np.pi:
            raise ValueError(
                f"need 0 <= start_angle < safe_angle <= pi, got start_angle={start_angle}, safe_angle={safe_angle}"
            )
        if start_speed < 0:
            raise ValueError(f"start_speed must be >= 0, got {start_speed}")
        self.safe_angle = float(safe_angle)
        self.start_angle = float(start_angle)
        self.start_speed = float(start_speed)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed, options=options)
        if options is None:
            high = np.array([self.start_angle, self.start_speed])
            self.state = self.np_random.uniform(low=-high, high=high)
        return self._get_obs(), {"cost": 0.0}

    def step(self, u):
        obs, reward, terminated, truncated, info = super().step(u)
        info["cost"] = float(abs(angle_normalize(self.state[0])) > self.safe_angle)
        return obs, float(reward), terminated, truncated, info


def upright_controller(observations: np.ndarray) -> np.ndarray:
    """A safe PD controller that holds :class:`ConstrainedPendulumEnv` upright from its start cone.

    ``u = clip(−10 θ − 2 θ̇, −2, 2)``; a test checks it never leaves the safe cone. Batch in, batch out:
    ``(n, 3) → (n, 1)``.
    """
    observations = np.asarray(observations, dtype=np.float64).reshape(-1, 3)
    angle = np.arctan2(observations[:, 1], observations[:, 0])
    return np.clip(-10.0 * angle - 2.0 * observations[:, 2], -2.0, 2.0)[:, None]
