"""Finite MDPs and bounded-parameter MDPs as arrays, with validation (docs/design.md §3; thesis §1.2, §1.4)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_ATOL = 1e-8


def _check_gamma(gamma: float) -> float:
    if not (isinstance(gamma, (int, float, np.floating)) and 0 <= gamma < 1):
        raise ValueError(f"gamma must be in [0, 1), got {gamma!r}")
    return float(gamma)


def _as_array(name: str, value, ndim: int) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimensions, got shape {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must be finite")
    return array


@dataclass(frozen=True)
class FiniteMDP:
    """``P[s, a, s']`` (rows sum to 1), ``R[s, a]``, discount ``γ ∈ [0, 1)``."""

    P: np.ndarray
    R: np.ndarray
    gamma: float

    def __post_init__(self) -> None:
        P = _as_array("P", self.P, 3)
        R = _as_array("R", self.R, 2)
        n_states, n_actions, n_next = P.shape
        if n_next != n_states:
            raise ValueError(f"P must have shape (S, A, S), got {P.shape}")
        if R.shape != (n_states, n_actions):
            raise ValueError(f"R must have shape (S, A) = {(n_states, n_actions)}, got {R.shape}")
        if (P < -_ATOL).any():
            raise ValueError("P has negative probabilities")
        sums = P.sum(axis=2)
        bad = np.argwhere(np.abs(sums - 1) > 1e-6)
        if len(bad):
            s, a = bad[0]
            raise ValueError(f"rows of P must sum to 1: P[{s}, {a}, :] sums to {sums[s, a]:.6g}")
        object.__setattr__(self, "P", P)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "gamma", _check_gamma(self.gamma))

    @property
    def n_states(self) -> int:
        return self.P.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P.shape[1]


@dataclass(frozen=True)
class BoundedMDP:
    """A bounded-parameter MDP (Givan, Leach & Dean 2000): ``P_lo ≤ P ≤ P_up`` and ``R_lo ≤ R ≤ R_up``.

    Well-formed when, for every ``(s, a)``, ``Σ_s' P_lo ≤ 1 ≤ Σ_s' P_up`` (some distribution lies
    inside the bounds) and the lower bounds do not exceed the upper ones.
    """

    P_lo: np.ndarray
    P_up: np.ndarray
    R_lo: np.ndarray
    R_up: np.ndarray
    gamma: float

    def __post_init__(self) -> None:
        P_lo, P_up = _as_array("P_lo", self.P_lo, 3), _as_array("P_up", self.P_up, 3)
        R_lo, R_up = _as_array("R_lo", self.R_lo, 2), _as_array("R_up", self.R_up, 2)
        if P_lo.shape != P_up.shape or P_lo.shape[0] != P_lo.shape[2]:
            raise ValueError(f"P_lo and P_up must both have shape (S, A, S), got {P_lo.shape} and {P_up.shape}")
        if R_lo.shape != P_lo.shape[:2] or R_up.shape != P_lo.shape[:2]:
            raise ValueError(f"R_lo and R_up must have shape (S, A) = {P_lo.shape[:2]}")
        if (P_lo < -_ATOL).any() or (P_up > 1 + _ATOL).any():
            raise ValueError("probability bounds must lie in [0, 1]")
        if (P_lo > P_up + _ATOL).any():
            s, a, t = np.argwhere(P_lo > P_up + _ATOL)[0]
            raise ValueError(f"P_lo > P_up at [{s}, {a}, {t}]: {P_lo[s, a, t]:.6g} > {P_up[s, a, t]:.6g}")
        if (R_lo > R_up + _ATOL).any():
            s, a = np.argwhere(R_lo > R_up + _ATOL)[0]
            raise ValueError(f"R_lo > R_up at [{s}, {a}]")
        low_sum, up_sum = P_lo.sum(axis=2), P_up.sum(axis=2)
        if (low_sum > 1 + 1e-6).any():
            s, a = np.argwhere(low_sum > 1 + 1e-6)[0]
            raise ValueError(f"Σ P_lo[{s}, {a}, :] = {low_sum[s, a]:.6g} > 1: no distribution fits the bounds")
        if (up_sum < 1 - 1e-6).any():
            s, a = np.argwhere(up_sum < 1 - 1e-6)[0]
            raise ValueError(f"Σ P_up[{s}, {a}, :] = {up_sum[s, a]:.6g} < 1: no distribution fits the bounds")
        for name, value in (("P_lo", P_lo), ("P_up", P_up), ("R_lo", R_lo), ("R_up", R_up)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "gamma", _check_gamma(self.gamma))

    @property
    def n_states(self) -> int:
        return self.P_lo.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P_lo.shape[1]
