"""Lipschitz constants of value functions, neighbour intervals, interval orderings (docs/design.md §2).

Distances on state–action pairs are the taxicab combination of Euclidean norms used by the thesis,
``d_SA((s, a), (s', a')) = ‖s − s'‖ + ‖a − a'‖`` (thesis, below eq. 1.43), measured in the units the
networks see: normalised observations and actions scaled to ``[-1, 1]``.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
import torch as th

from lipsafe.common.validation import check_number

IntervalOrder = Literal["pessimistic", "optimistic"]


def _real_constant(name: str, value: float, *, positive: bool = False) -> float:
    """A Lipschitz constant or discount: a real number (``TypeError`` otherwise), finite and ``>= 0``."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    return check_number(name, float(value), strict=positive)


def _contraction(transition_lipschitz: float, policy_lipschitz: float, gamma: float) -> float:
    """``γ L_P (1 + L_π)``, the factor whose powers propagate a state gap through the dynamics."""
    lp = _real_constant("transition_lipschitz", transition_lipschitz)
    lpi = _real_constant("policy_lipschitz", policy_lipschitz)
    gamma = _real_constant("gamma", gamma)
    if gamma > 1:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    return gamma * lp * (1.0 + lpi)


def _geometric_sum(ratio: float, horizon: int | None, what: str) -> float:
    """``Σ_{k<H} ratio^k``, or ``1/(1 − ratio)`` for ``horizon=None`` (refused when ``ratio ≥ 1``)."""
    if horizon is None:
        if ratio >= 1:
            raise ValueError(
                f"the infinite-horizon {what} needs γ L_P (1 + L_π) < 1, got {ratio:.6g}; "
                "pass horizon=H for the finite-horizon bound, a sum of H terms (γ L_P (1 + L_π))^k"
            )
        return 1.0 / (1.0 - ratio)
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be an integer >= 1 or None, got {horizon!r}")
    if ratio == 1:
        return float(horizon)
    return (1.0 - ratio ** int(horizon)) / (1.0 - ratio)


def q_lipschitz(
    reward_lipschitz: float,
    transition_lipschitz: float,
    policy_lipschitz: float,
    gamma: float,
    horizon: int | None = None,
) -> float:
    """Lipschitz constant of ``Q^π`` under ``d_SA`` (Rachelson & Lagoudakis 2010; thesis Lemma 1.1, eq. 1.47).

    Infinite horizon: ``L_Q = L_R / (1 − γ L_P (1 + L_π))``, valid only when ``γ L_P (1 + L_π) < 1``.
    Finite horizon ``H``: ``L_Q^(H) = L_R Σ_{k<H} (γ L_P (1 + L_π))^k``, valid for any constants
    (double integrators have ``‖A‖ > 1``, so they only admit this form).

    :param reward_lipschitz: ``L_R``, reward change per unit of ``d_SA``.
    :param transition_lipschitz: ``L_P``, Kantorovich distance of next-state distributions per unit of ``d_SA``.
    :param policy_lipschitz: ``L_π``, action change per unit of state change.
    :param gamma: discount factor in ``[0, 1]``.
    :param horizon: ``None`` for the infinite-horizon constant, else the number of remaining steps ``H >= 1``.
    :raises ValueError: for negative or non-finite constants, and for ``horizon=None`` when
        ``γ L_P (1 + L_π) >= 1``.
    """
    lr = _real_constant("reward_lipschitz", reward_lipschitz)
    ratio = _contraction(transition_lipschitz, policy_lipschitz, gamma)
    return lr * _geometric_sum(ratio, horizon, "Q Lipschitz constant")


def v_lipschitz(
    reward_lipschitz: float,
    transition_lipschitz: float,
    policy_lipschitz: float,
    gamma: float,
    horizon: int | None = None,
) -> float:
    """Lipschitz constant of ``V^π``: ``L_V = L_Q (1 + L_π)`` (thesis Lemma 1.1, eq. 1.46).

    Same parameters and errors as :func:`q_lipschitz`.
    """
    lq = q_lipschitz(reward_lipschitz, transition_lipschitz, policy_lipschitz, gamma, horizon)
    return lq * (1.0 + float(policy_lipschitz))


def state_distribution_lipschitz(
    transition_lipschitz: float,
    policy_lipschitz: float,
    gamma: float,
    horizon: int | None = None,
) -> float:
    """Lipschitz constant of the future-state distribution (Pirotta et al. 2015; thesis Lemma 1.2, eq. 1.48).

    Infinite horizon: ``L_δ = γ L_P L_π / (1 − γ L_P (1 + L_π))`` when ``γ L_P (1 + L_π) < 1``.
    With ``horizon=H`` the geometric series is truncated after ``H`` terms,
    ``γ L_P L_π Σ_{k<H} (γ L_P (1 + L_π))^k``, which tends to the infinite form as ``H → ∞``.

    :param transition_lipschitz: ``L_P``.
    :param policy_lipschitz: ``L_π`` (the policy's sensitivity the distribution is measured against).
    :param gamma: discount factor in ``[0, 1]``.
    :param horizon: ``None`` or ``H >= 1``.
    :raises ValueError: as :func:`q_lipschitz`.
    """
    ratio = _contraction(transition_lipschitz, policy_lipschitz, gamma)
    numerator = float(gamma) * float(transition_lipschitz) * float(policy_lipschitz)
    return numerator * _geometric_sum(ratio, horizon, "state-distribution Lipschitz constant")


def _as_float_tensor(name: str, value: th.Tensor | np.ndarray | float) -> th.Tensor:
    tensor = th.as_tensor(value)
    if not (tensor.is_floating_point()):
        if tensor.dtype == th.bool or tensor.is_complex():
            raise TypeError(f"{name} must be a real floating tensor, got dtype {tensor.dtype}")
        tensor = tensor.to(th.get_default_dtype())
    return tensor


def sa_distance(states: th.Tensor, actions: th.Tensor, other_states: th.Tensor, other_actions: th.Tensor) -> th.Tensor:
    """``d_SA = ‖s − s'‖₂ + ‖a − a'‖₂`` over the last dimension, broadcasting the leading ones.

    :param states: ``(..., d_s)``.
    :param actions: ``(..., d_a)``.
    :param other_states: broadcastable to ``states``.
    :param other_actions: broadcastable to ``actions``.
    """
    return th.linalg.vector_norm(states - other_states, dim=-1) + th.linalg.vector_norm(actions - other_actions, dim=-1)


def neighbour_interval(
    values: th.Tensor,
    distances: th.Tensor,
    lipschitz: float,
    errors: th.Tensor | float = 0.0,
    mask: th.Tensor | None = None,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """McShane–Whitney bounds of a Lipschitz function from neighbouring estimates (docs/design.md §2).

    For neighbours ``i`` with estimates ``Q̂_i ± ε_i`` at distance ``d_i`` from the query point:
    ``lower = max_i [Q̂_i − ε_i − L d_i]`` and ``upper = min_i [Q̂_i + ε_i + L d_i]``.
    A *crossed* interval (``lower > upper``) means the data contradict ``L``; it is returned as it is
    (never clipped) and flagged in ``crossed``.

    :param values: ``Q̂``, shape ``(..., K)``: the last dimension runs over neighbours.
    :param distances: ``d_i >= 0``, same shape as ``values``.
    :param lipschitz: ``L >= 0`` (e.g. ``L_Q``) in value units per unit of distance.
    :param errors: ``ε_i >= 0``, a float or a tensor broadcastable to ``values``.
    :param mask: optional boolean ``(..., K)``, ``True`` for neighbours that exist. Rows with no valid
        neighbour get ``(-inf, +inf)``.
    :return: ``(lower, upper, crossed)``, each of shape ``(...)``.
    """
    lipschitz = _real_constant("lipschitz", lipschitz)
    values = _as_float_tensor("values", values)
    distances = _as_float_tensor("distances", distances).to(values.dtype)
    if values.dim() == 0:
        raise ValueError("values must have at least one dimension (the neighbours)")
    if distances.shape != values.shape:
        raise ValueError(f"distances must have the shape of values {tuple(values.shape)}, got {tuple(distances.shape)}")
    if bool((distances < 0).any()) or bool(th.isnan(distances).any()):
        raise ValueError("distances must be >= 0 and not NaN")
    errors = _as_float_tensor("errors", errors).to(values.dtype)
    try:
        errors = th.broadcast_to(errors, values.shape)
    except RuntimeError:
        raise ValueError(f"errors of shape {tuple(errors.shape)} do not broadcast to {tuple(values.shape)}") from None
    if bool((errors < 0).any()):
        raise ValueError("errors must be >= 0")
    radius = errors + lipschitz * distances
    lower_each = values - radius
    upper_each = values + radius
    if mask is not None:
        mask = th.as_tensor(mask)
        if mask.dtype != th.bool or mask.shape != values.shape:
            raise ValueError(
                f"mask must be a bool tensor of shape {tuple(values.shape)}, got {mask.dtype} {tuple(mask.shape)}"
            )
        lower_each = th.where(mask, lower_each, th.full_like(lower_each, -math.inf))
        upper_each = th.where(mask, upper_each, th.full_like(upper_each, math.inf))
    lower = lower_each.amax(dim=-1)
    upper = upper_each.amin(dim=-1)
    return lower, upper, lower > upper


def pessimistic_leq(lower1: th.Tensor, upper1: th.Tensor, lower2: th.Tensor, upper2: th.Tensor) -> th.Tensor:
    """``[l₁,u₁] ≤_pes [l₂,u₂] ⇔ l₁ < l₂ ∨ (l₁ = l₂ ∧ u₁ ≤ u₂)`` (Givan et al. 2000; thesis eq. 1.34)."""
    return (lower1 < lower2) | ((lower1 == lower2) & (upper1 <= upper2))


def optimistic_leq(lower1: th.Tensor, upper1: th.Tensor, lower2: th.Tensor, upper2: th.Tensor) -> th.Tensor:
    """``[l₁,u₁] ≤_opt [l₂,u₂] ⇔ u₁ < u₂ ∨ (u₁ = u₂ ∧ l₁ ≤ l₂)`` (Givan et al. 2000; thesis eq. 1.35)."""
    return (upper1 < upper2) | ((upper1 == upper2) & (lower1 <= lower2))


def interval_argmax(
    lower: th.Tensor, upper: th.Tensor, order: IntervalOrder = "pessimistic", dim: int = -1
) -> th.Tensor:
    """Index of the largest interval along ``dim`` under an interval ordering.

    ``pessimistic`` (safe choice): the largest lower bound, ties broken by the largest upper bound.
    ``optimistic`` (directed exploration): the largest upper bound, ties broken by the largest lower bound.
    Remaining ties go to the first index.

    :param lower: lower bounds, any shape.
    :param upper: upper bounds, same shape.
    :param order: ``"pessimistic"`` or ``"optimistic"``.
    :param dim: the dimension that runs over candidates.
    """
    lower = _as_float_tensor("lower", lower)
    upper = _as_float_tensor("upper", upper).to(lower.dtype)
    if lower.shape != upper.shape:
        raise ValueError(f"lower and upper must have the same shape, got {tuple(lower.shape)} and {tuple(upper.shape)}")
    if order == "pessimistic":
        primary, secondary = lower, upper
    elif order == "optimistic":
        primary, secondary = upper, lower
    else:
        raise ValueError(f"order must be 'pessimistic' or 'optimistic', got {order!r}")
    tied = primary == primary.amax(dim=dim, keepdim=True)
    best_secondary = th.where(tied, secondary, th.full_like(secondary, -math.inf)).amax(dim=dim, keepdim=True)
    winners = tied & (secondary == best_secondary)
    return winners.to(th.uint8).argmax(dim=dim)  # argmax returns the first maximal index


def kantorovich(
    p: np.ndarray,
    q: np.ndarray,
    distances: np.ndarray | None = None,
    p_weights: np.ndarray | None = None,
    q_weights: np.ndarray | None = None,
) -> float:
    """Kantorovich (L¹-Wasserstein) distance ``K(p, q)`` (thesis Definition 1.3, eq. 1.41).

    Two forms, to check Assumption 1 (``K(P(·|s,a), P(·|s',a')) ≤ L_P d_SA``) on one's own data:

    - ``distances=None``: ``p`` and ``q`` are 1-D samples (optionally weighted); closed form
      ``∫ |F_p − F_q|`` via ``scipy.stats.wasserstein_distance``.
    - ``distances`` given: ``p`` (n,) and ``q`` (m,) are probability vectors on the points of a metric
      space and ``distances`` (n, m) their ground distances; solved as the transport linear program
      ``min Σ π_ij d_ij`` s.t. ``π 1 = p``, ``πᵀ 1 = q``, ``π ≥ 0`` (``scipy.optimize.linprog``).

    :raises ValueError: for empty inputs, negative or non-normalised probabilities, mismatched shapes.
    """
    p = np.asarray(p, dtype=np.float64)
    q = np.asarray(q, dtype=np.float64)
    if p.ndim != 1 or q.ndim != 1 or p.size == 0 or q.size == 0:
        raise ValueError(f"p and q must be non-empty 1-D arrays, got shapes {p.shape} and {q.shape}")
    if distances is None:
        if not (np.isfinite(p).all() and np.isfinite(q).all()):
            raise ValueError("samples must be finite")
        from scipy import stats  # imported where used: scipy.stats costs ~60 MiB and 0.4 s at import

        return float(stats.wasserstein_distance(p, q, p_weights, q_weights))
    if p_weights is not None or q_weights is not None:
        raise ValueError("p_weights/q_weights apply to 1-D samples; with distances=, p and q are the weights")
    cost = np.asarray(distances, dtype=np.float64)
    if cost.shape != (p.size, q.size):
        raise ValueError(f"distances must have shape (len(p), len(q)) = {(p.size, q.size)}, got {cost.shape}")
    if (cost < 0).any() or not np.isfinite(cost).all():
        raise ValueError("distances must be finite and >= 0")
    for name, dist in (("p", p), ("q", q)):
        if (dist < 0).any() or not np.isclose(dist.sum(), 1.0, atol=1e-9):
            raise ValueError(f"{name} must be a probability vector (>= 0, summing to 1), got sum {dist.sum():.6g}")
    n, m = p.size, q.size
    # Equality constraints: row sums of the plan equal p, column sums equal q (one is redundant).
    rows = np.kron(np.eye(n), np.ones((1, m)))
    cols = np.kron(np.ones((1, n)), np.eye(m))
    from scipy import optimize

    result = optimize.linprog(
        cost.ravel(), A_eq=np.vstack([rows, cols]), b_eq=np.concatenate([p, q]), bounds=(0, None), method="highs"
    )
    if not result.success:  # pragma: no cover - the transport LP is always feasible for valid inputs
        raise RuntimeError(f"transport linear program failed: {result.message}")
    return float(result.fun)
