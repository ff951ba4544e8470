"""LQG1D-v0: the thesis code's one-dimensional linear-quadratic regulator, with its known optimal gain."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from lipsafe.envs.double_integrator import DiscountedLQR


class LQG1DEnv(DiscountedLQR, gym.Env):
    """``s' = clip(A s + B a + σ ε, −max_state, max_state)``, scalar, with ``A = B = 1`` by default.

    The task of the ``potion`` repository's ``lqg1D`` experiments: reward ``−(Q s² + R a²)`` with
    ``Q = R = 0.5``, start state uniform in ``[−max_state, max_state]``, 20 steps, discount 0.9 in its
    experiments, actions clipped to ``[−max_action, max_action]``. The optimal discounted policy of the
    unclipped system is linear, ``a = θ* s`` with ``θ* = −K`` from the discrete algebraic Riccati
    equation (:meth:`optimal_gain`, at ``γ = 0.9`` by default: ``θ* ≈ −0.588``). ``info["cost"]`` is the step's
    quadratic cost. For ``s' = As + Ba``: ``L_Δs = |A − 1| = 0``.

    :param noise_std: ``σ`` of the Gaussian transition noise (0: deterministic, as the thesis runs).
    :param max_state: bound of the state (and of the start box).
    :param max_action: bound of the action.
    :param state_cost: ``Q``.
    :param action_cost: ``R``.
    """

    metadata = {"render_modes": [], "render_fps": 10}  # noqa: RUF012 - gymnasium's convention

    A = np.array([[1.0]])
    B = np.array([[1.0]])
    lqr_gamma = 0.9  # the discount of the thesis code's LQG runs

    def __init__(
        self,
        noise_std: float = 0.0,
        max_state: float = 2.0,
        max_action: float = 2.0,
        state_cost: float = 0.5,
        action_cost: float = 0.5,
    ):
        if not noise_std >= 0:
            raise ValueError(f"noise_std must be >= 0, got {noise_std}")
        for name, value in (("max_state", max_state), ("max_action", max_action), ("state_cost", state_cost),
                            ("action_cost", action_cost)):  # fmt: skip
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        self.noise_std = float(noise_std)
        self.max_state = float(max_state)
        self.Q = np.array([[float(state_cost)]])
        self.R = np.array([[float(action_cost)]])
        self.observation_space = spaces.Box(-self.max_state, self.max_state, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Box(-max_action, max_action, shape=(1,), dtype=np.float32)
        self.lipschitz_constants = {
            "transition": float(np.linalg.norm(np.hstack([self.A, self.B]), ord=2)),
            "delta": float(abs(self.A[0, 0] - 1.0)),
        }
        self.state = np.zeros(1)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-self.max_state, self.max_state, size=1)
        return self.state.astype(np.float32), {"cost": 0.0}

    def step(self, action):
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(1), self.action_space.low, self.action_space.high)
        step_cost = float(self.Q[0, 0] * self.state[0] ** 2 + self.R[0, 0] * u[0] ** 2)
        noise = self.noise_std * self.np_random.standard_normal(1) if self.noise_std > 0 else 0.0
        self.state = np.clip(self.A @ self.state + self.B @ u + noise, -self.max_state, self.max_state)
        return self.state.astype(np.float32), -step_cost, False, False, {"cost": step_cost}
