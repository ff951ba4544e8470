"""Interval Value Iteration on bounded-parameter MDPs (Givan, Leach & Dean 2000; thesis eqs. 1.37–1.39)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch as th

from lipsafe.lipschitz import interval_argmax
from lipsafe.tabular.mdp import BoundedMDP

IntervalOrder = Literal["pessimistic", "optimistic"]


@dataclass(frozen=True)
class IVIResult:
    """Interval values ``[V_lo, V_up]``, the policy (optimal under the order, or the one evaluated), convergence."""

    lower: np.ndarray
    upper: np.ndarray
    policy: np.ndarray
    iterations: int
    converged: bool
    residual: float


def _fill_in_order(low_sorted: np.ndarray, capacity_sorted: np.ndarray) -> np.ndarray:
    """Eq. 1.39 on successors already in fill order: each keeps its lower bound, then the remaining mass
    ``1 − Σ low`` goes to them in order, each up to its capacity ``up − low``."""
    remaining = 1.0 - low_sorted.sum(axis=-1, keepdims=True)
    before = np.cumsum(capacity_sorted, axis=-1) - capacity_sorted  # capacity of the successors ahead
    return low_sorted + np.clip(remaining - before, 0.0, capacity_sorted)


def extremal_transitions(P_lo: np.ndarray, P_up: np.ndarray, values: np.ndarray, minimise: bool) -> np.ndarray:
    """The distribution inside the bounds that minimises (or maximises) ``Σ_s' p(s') V(s')`` (eq. 1.39).

    Successor states are sorted by value (ascending to minimise, descending to maximise); each gets its
    lower bound, then the remaining mass ``1 − Σ P_lo`` is handed out in that order up to the upper
    bounds. Vectorised over all leading ``(S, A)`` rows.

    :param P_lo: ``(..., S)`` lower bounds.
    :param P_up: ``(..., S)`` upper bounds.
    :param values: ``(S,)``.
    :return: ``(..., S)`` distributions.
    """
    order = np.argsort(values if minimise else -values, kind="stable")
    p_sorted = _fill_in_order(P_lo[..., order], (P_up - P_lo)[..., order])
    p = np.empty_like(p_sorted)
    p[..., order] = p_sorted
    return p


def _successor_lists(P_lo: np.ndarray, P_up: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per ``(s, a)``, the successors with ``P_up > 0``, padded to the largest support (bounds 0 there).

    Bounded MDPs built from data are sparse: iterating over supports instead of all ``S`` successors
    makes each iteration ``O(S · A · m log m)`` for supports of size ``m``.
    """
    support = P_up > 0
    width = max(int(support.sum(axis=-1).max()), 1)
    # Successor indices with the supported ones first (a stable sort on "not supported").
    successors = np.argsort(~support, axis=-1, kind="stable")[..., :width]
    valid = np.take_along_axis(support, successors, axis=-1)
    low = np.where(valid, np.take_along_axis(P_lo, successors, axis=-1), 0.0)
    up = np.where(valid, np.take_along_axis(P_up, successors, axis=-1), 0.0)
    return successors, low, up


def extremal_expectation(
    successors: np.ndarray,
    low: np.ndarray,
    up: np.ndarray,
    values: np.ndarray,
    minimise: bool,
    point: bool | None = None,
) -> np.ndarray:
    """``min_p`` (or ``max_p``) ``Σ p V`` over the bounds, on successor lists (eq. 1.39).

    :param successors: ``(..., m)`` successor state indices (repeats allowed: each entry has its own bounds).
    :param low: ``(..., m)`` lower bounds of their probabilities.
    :param up: ``(..., m)`` upper bounds.
    :param values: ``(S,)`` state values.
    :param minimise: the pessimistic (``True``) or optimistic end.
    :param point: whether ``low == up`` (an exact MDP: plain ``Σ p V``, no sorting); ``None``: check.
    """
    successor_values = values[successors]
    if np.array_equal(low, up) if point is None else point:
        return (low * successor_values).sum(axis=-1)
    order = np.argsort(successor_values if minimise else -successor_values, axis=-1, kind="stable")
    low_sorted = np.take_along_axis(low, order, axis=-1)
    p_sorted = _fill_in_order(low_sorted, np.take_along_axis(up, order, axis=-1) - low_sorted)
    return (p_sorted * np.take_along_axis(successor_values, order, axis=-1)).sum(axis=-1)


def interval_value_iteration(
    bmdp: BoundedMDP,
    order: IntervalOrder = "pessimistic",
    policy: np.ndarray | None = None,
    tol: float = 1e-8,
    max_iterations: int = 10_000,
    initial: tuple[np.ndarray, np.ndarray] | None = None,
) -> IVIResult:
    """Interval Value Iteration (eq. 1.37): ``[V_lo, V_up]`` for a fixed policy or the order-optimal one.

    Each iteration, with extremal transitions (eq. 1.39) against the current bounds:
    ``Q_lo = R_lo + γ min_p p·V_lo`` and ``Q_up = R_up + γ max_p p·V_up``. With ``policy`` given, the
    bounds are that policy's; otherwise the action of each state is the largest interval under
    ``order`` — ``pessimistic`` gives ``V_lo = max_a Q_lo`` (ties: larger ``Q_up``), ``optimistic``
    ``V_up = max_a Q_up`` (ties: larger ``Q_lo``) — and the other bound is that action's.

    :param bmdp: the bounded-parameter MDP.
    :param order: ``"pessimistic"`` or ``"optimistic"``.
    :param policy: optional deterministic policy ``(S,)`` of action indices to evaluate.
    :param tol: stop when both bounds move by less than this (∞-norm).
    :param max_iterations: cap; ``converged`` says whether ``tol`` was reached.
    :param initial: optional starting bounds ``(V_lo, V_up)`` (a warm start; the fixed point is the same).
    """
    if order not in ("pessimistic", "optimistic"):
        raise ValueError(f"order must be 'pessimistic' or 'optimistic', got {order!r}")
    n_states = bmdp.n_states
    rows = np.arange(n_states)
    if policy is not None:
        policy = np.asarray(policy)
        if policy.shape != (n_states,) or policy.min() < 0 or policy.max() >= bmdp.n_actions:
            raise ValueError(f"policy must hold one action index in [0, {bmdp.n_actions}) per state")
        P_lo, P_up = bmdp.P_lo[rows, policy][:, None], bmdp.P_up[rows, policy][:, None]
        R_lo, R_up = bmdp.R_lo[rows, policy][:, None], bmdp.R_up[rows, policy][:, None]
    else:
        P_lo, P_up, R_lo, R_up = bmdp.P_lo, bmdp.P_up, bmdp.R_lo, bmdp.R_up
    successors, low, up = _successor_lists(P_lo, P_up)
    point = bool(np.array_equal(low, up))  # exact MDP: plain VI; checked once, not every iteration
    lower, upper = np.zeros(n_states), np.zeros(n_states)
    if initial is not None:
        lower, upper = (np.asarray(v, dtype=np.float64).reshape(n_states).copy() for v in initial)
    chosen = np.zeros(n_states, dtype=int)
    residual, iterations = np.inf, 0
    while iterations < max_iterations:
        iterations += 1
        q_lo = R_lo + bmdp.gamma * extremal_expectation(successors, low, up, lower, minimise=True, point=point)
        q_up = R_up + bmdp.gamma * extremal_expectation(successors, low, up, upper, minimise=False, point=point)
        chosen = interval_argmax(th.as_tensor(q_lo), th.as_tensor(q_up), order=order).numpy()
        new_lower, new_upper = q_lo[rows, chosen], q_up[rows, chosen]
        residual = float(max(np.abs(new_lower - lower).max(), np.abs(new_upper - upper).max()))
        lower, upper = new_lower, new_upper
        if residual < tol:
            break
    converged = residual < tol
    result_policy = policy if policy is not None else chosen
    return IVIResult(lower, upper, np.asarray(result_policy), iterations, converged, residual)


def interval_q_values(bmdp: BoundedMDP, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``Q_lo = R_lo + γ min_p p·V_lo`` and ``Q_up = R_up + γ max_p p·V_up`` for every ``(s, a)`` (eq. 1.37)."""
    successors, low, up = _successor_lists(bmdp.P_lo, bmdp.P_up)
    q_lo = bmdp.R_lo + bmdp.gamma * extremal_expectation(successors, low, up, lower, minimise=True)
    q_up = bmdp.R_up + bmdp.gamma * extremal_expectation(successors, low, up, upper, minimise=False)
    return q_lo, q_up
