"""DoubleIntegrator-v0: linear dynamics with quadratic cost and a known LQR optimum (docs/design.md §7)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class DiscountedLQR:
    """The discounted LQR solution of ``s' = As + Ba`` with cost ``sᵀQs + aᵀRa`` (``A``, ``B``, ``Q``, ``R``
    attributes), for the linear-quadratic tasks; ``gamma=None`` takes the task's ``lqr_gamma``."""

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    action_space: gym.spaces.Box
    lqr_gamma = 0.99

    def riccati(self, gamma: float | None = None) -> np.ndarray:
        """``P`` of the discounted Riccati equation ``P = Q + γAᵀPA − γ²AᵀPB (R + γBᵀPB)⁻¹ BᵀPA``.

        Solved with ``scipy.linalg.solve_discrete_are`` on ``(√γ A, √γ B)``.
        """
        gamma = self.lqr_gamma if gamma is None else gamma
        if not 0 < gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {gamma}")
        root = np.sqrt(gamma)
        import scipy.linalg  # where used: importing lipsafe (which registers this env) stays light

        return scipy.linalg.solve_discrete_are(root * self.A, root * self.B, self.Q, self.R)

    def optimal_gain(self, gamma: float | None = None) -> np.ndarray:
        """LQR gain ``K = γ (R + γBᵀPB)⁻¹ BᵀPA`` of the optimal policy ``a = −K s``, shape ``(1, d)``."""
        gamma = self.lqr_gamma if gamma is None else gamma
        P = self.riccati(gamma)
        return gamma * np.linalg.solve(self.R + gamma * self.B.T @ P @ self.B, self.B.T @ P @ self.A)

    def reward(self, observations: np.ndarray, actions: np.ndarray, next_observations: np.ndarray) -> np.ndarray:
        """The step reward ``−(sᵀQs + aᵀRa)`` of rows of states and actions (``next_observations`` unused),
        with the action clipped as ``step`` clips it — for algorithms that evaluate actions they did
        not execute in a state (DPO's ``reward_function``)."""
        s = np.asarray(observations, dtype=np.float64).reshape(-1, self.A.shape[0])
        a = np.asarray(actions, dtype=np.float64).reshape(-1, self.B.shape[1])
        a = np.clip(a, self.action_space.low, self.action_space.high)
        return -(np.einsum("bi,ij,bj->b", s, self.Q, s) + np.einsum("bi,ij,bj->b", a, self.R, a))


class DoubleIntegratorEnv(DiscountedLQR, gym.Env):
    """``s' = A s + B a`` with ``A = [[1, 1], [0, 1]]``, ``B = [0, 1]ᵀ`` (position, velocity; force).

    Reward ``−(sᵀ Q s + aᵀ R a)`` with ``Q = I``, ``R = 1`` by default. The start state is uniform in
    ``[-init_range, init_range]²``. The optimal discounted policy is linear, ``a = −K s``, with ``K``
    from the discrete algebraic Riccati equation (:meth:`optimal_gain`). ``info["cost"]`` is the
    quadratic cost of the step. Episodes end at the time limit (50 steps) or, as a safety net, when
    ``‖s‖∞`` exceeds ``max_state`` (terminated with ``info["diverged"] = True``).

    The dynamics are Lipschitz with ``‖A‖₂ ≈ 1.618 > 1``: only the finite-horizon value constants of
    :mod:`lipsafe.lipschitz` apply. For linear dynamics ``L_Δs = ‖A − I‖₂ = 1``.

    :param render_mode: ``None`` or ``"rgb_array"`` (a small picture of the state; stable-baselines3
        asks for it when it makes the env from its id).
    :param init_range: half-width of the start-state box.
    :param max_action: bound of the force; wide enough for the LQR policy from the start box.
    :param max_state: divergence threshold.
    :param state_cost: diagonal of ``Q`` (a float for ``q·I``).
    :param action_cost: ``R``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 - gymnasium's convention

    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.0], [1.0]])

    def __init__(
        self,
        render_mode: str | None = None,
        init_range: float = 2.0,
        max_action: float = 5.0,
        max_state: float = 100.0,
        state_cost: float = 1.0,
        action_cost: float = 1.0,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"DoubleIntegrator-v0 renders only 'rgb_array', got render_mode={render_mode!r}")
        self.render_mode = render_mode
        for name, value in (
            ("init_range", init_range),
            ("max_action", max_action),
            ("max_state", max_state),
            ("state_cost", state_cost),
            ("action_cost", action_cost),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        self.init_range = float(init_range)
        self.max_state = float(max_state)
        self.Q = float(state_cost) * np.eye(2)
        self.R = np.array([[float(action_cost)]])
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Box(-max_action, max_action, shape=(1,), dtype=np.float32)
        self.lipschitz_constants = {
            "transition": float(np.linalg.norm(np.hstack([self.A, self.B]), ord=2)),
            "delta": float(np.linalg.norm(self.A - np.eye(2), ord=2)),
        }
        self.state = np.zeros(2)

    def optimal_value(self, state: np.ndarray, gamma: float = 0.99) -> float:
        """Infinite-horizon optimal discounted return ``−sᵀ P s`` from ``state`` (no action bound, no limit)."""
        state = np.asarray(state, dtype=np.float64).reshape(2)
        return float(-state @ self.riccati(gamma) @ state)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(-self.init_range, self.init_range, size=2)
        return self.state.astype(np.float32), {"cost": 0.0}

    def step(self, action):
        force = np.clip(np.asarray(action, dtype=np.float64).reshape(1), self.action_space.low, self.action_space.high)
        step_cost = float(self.state @ self.Q @ self.state + force @ self.R @ force)
        self.state = self.A @ self.state + self.B @ force
        diverged = bool(np.abs(self.state).max() > self.max_state)
        return self.state.astype(np.float32), -step_cost, diverged, False, {"cost": step_cost, "diverged": diverged}

    def render(self):
        """``rgb_array``: the state ``(x, v)`` as a dot on a 128×128 phase plane spanning ``[−5, 5]²``."""
        if self.render_mode != "rgb_array":
            return None
        image = np.full((128, 128, 3), 245, dtype=np.uint8)
        image[64, :] = image[:, 64] = 200  # axes
        col, row = np.clip(64 + self.state * np.array([12.8, -12.8]), 0, 127).astype(int)
        image[max(row - 2, 0) : row + 3, max(col - 2, 0) : col + 3] = (30, 60, 200)
        return image
