"""Dynamic programming on finite MDPs (thesis eqs. 1.14–1.17; docs/design.md §3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lipsafe.tabular.mdp import FiniteMDP


@dataclass(frozen=True)
class DPResult:
    """Values, greedy policy and how the iteration ended."""

    values: np.ndarray
    policy: np.ndarray
    iterations: int
    converged: bool
    residual: float


def _policy_matrices(mdp: FiniteMDP, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``P^π (S, S)`` and ``R^π (S,)`` for a deterministic ``(S,)`` or stochastic ``(S, A)`` policy."""
    policy = np.asarray(policy)
    if policy.shape == (mdp.n_states,):
        if not np.issubdtype(policy.dtype, np.integer) or policy.min() < 0 or policy.max() >= mdp.n_actions:
            raise ValueError(f"a deterministic policy holds one action index in [0, {mdp.n_actions}) per state")
        rows = np.arange(mdp.n_states)
        return mdp.P[rows, policy], mdp.R[rows, policy]
    if policy.shape == (mdp.n_states, mdp.n_actions):
        if (policy < 0).any() or np.abs(policy.sum(axis=1) - 1).max() > 1e-6:
            raise ValueError("a stochastic policy's rows must be probabilities summing to 1")
        return np.einsum("sa,sat->st", policy, mdp.P), (policy * mdp.R).sum(axis=1)
    raise ValueError(f"policy must have shape (S,) or (S, A) = {(mdp.n_states, mdp.n_actions)}, got {policy.shape}")


def policy_evaluation(mdp: FiniteMDP, policy: np.ndarray) -> np.ndarray:
    """``V^π = (I − γ P^π)^{-1} R^π`` (eq. 1.15), solved exactly."""
    P_pi, R_pi = _policy_matrices(mdp, policy)
    return np.linalg.solve(np.eye(mdp.n_states) - mdp.gamma * P_pi, R_pi)


def q_values(mdp: FiniteMDP, values: np.ndarray) -> np.ndarray:
    """``Q(s, a) = R(s, a) + γ Σ_s' P(s' | s, a) V(s')``."""
    return mdp.R + mdp.gamma * mdp.P @ values


def value_iteration(mdp: FiniteMDP, tol: float = 1e-8, max_iterations: int = 10_000) -> DPResult:
    """``V_{k+1} = max_a [R + γ P V_k]`` (eq. 1.17) until ``‖V_{k+1} − V_k‖_∞ < tol (1 − γ) / (2γ)``.

    The stopping rule guarantees the greedy policy's values are within ``tol`` of optimal.
    """
    values = np.zeros(mdp.n_states)
    threshold = tol * (1 - mdp.gamma) / (2 * mdp.gamma) if mdp.gamma > 0 else tol
    residual = np.inf
    for iteration in range(1, max_iterations + 1):
        new_values = q_values(mdp, values).max(axis=1)
        residual = float(np.abs(new_values - values).max())
        values = new_values
        if residual < threshold:
            return DPResult(values, q_values(mdp, values).argmax(axis=1), iteration, True, residual)
    return DPResult(values, q_values(mdp, values).argmax(axis=1), max_iterations, False, residual)


def policy_iteration(mdp: FiniteMDP, policy: np.ndarray | None = None, max_iterations: int = 1_000) -> DPResult:
    """Exact evaluation (eq. 1.15) and greedy improvement (eq. 1.16) until the policy is stable."""
    policy = np.zeros(mdp.n_states, dtype=int) if policy is None else np.asarray(policy, dtype=int)
    for iteration in range(1, max_iterations + 1):
        values = policy_evaluation(mdp, policy)
        q = q_values(mdp, values)
        # Keep the current action on ties, so the iteration cannot cycle between equal policies.
        improved = np.where(q.max(axis=1) > q[np.arange(mdp.n_states), policy] + 1e-12, q.argmax(axis=1), policy)
        if np.array_equal(improved, policy):
            return DPResult(values, policy, iteration, True, 0.0)
        policy = improved
    return DPResult(policy_evaluation(mdp, policy), policy, max_iterations, False, float("nan"))
