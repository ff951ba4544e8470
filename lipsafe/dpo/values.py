"""A value function fitted on the visited states, for DPO's ``values="fitted"`` (docs/design.md §4).

The grid stores one value per cell and interpolates between cell centres; a policy whose states fill a
few central cells cannot be told from its neighbours there. This model is a ridge least-squares fit of a
quadratic in the state, ``V̂(s) = c + bᵀs + sᵀMs``, on the states of the memory, and it carries an
interval: the fit's largest residual on the memory ``ε̂`` (the Bellman residual once value iteration has
converged) bounds ``|V̂ − V|`` by ``ε̂ / (1 − γ)`` where the value class contains the true value, the
linear-quadratic case. Over a box of successors ``[ŝ' − r, ŝ' + r]`` (the transfer's uncertainty) the
quadratic is bounded exactly in its first-order part and by its extreme curvature in the second.
"""

from __future__ import annotations

import numpy as np

from lipsafe.dpo.regression import monomials, ridge_least_squares


class QuadraticValue:
    """``V̂(s) = c + bᵀs + sᵀMs`` fitted by ridge least squares, with bounds over boxes of states.

    :param ridge: L2 penalty on every weight but the constant (relative to the number of samples).
    """

    def __init__(self, ridge: float = 1e-8):
        if not ridge >= 0:
            raise ValueError(f"value_ridge must be >= 0, got {ridge!r}")
        self.ridge = float(ridge)
        self.constant = 0.0
        self.linear: np.ndarray | None = None  # b, (d,)
        self.quadratic: np.ndarray | None = None  # M, (d, d), symmetric
        self._curvature = (0.0, 0.0)  # M's extreme eigenvalues, set by fit

    @staticmethod
    def features(states: np.ndarray) -> np.ndarray:
        """``(..., F)``: ``1``, the coordinates, and the products ``s_i s_j`` (``i ≤ j``, row-major)."""
        return monomials(states, 2)

    def fit(self, states: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """Fit on rows ``(states, targets)``; returns the fitted values ``V̂(states)``."""
        weights = ridge_least_squares(self.features(states), targets, self.ridge)[0]
        d = states.shape[-1]
        self.constant, self.linear = float(weights[0]), weights[1 : 1 + d]
        upper = np.triu_indices(d)
        quadratic = np.zeros((d, d))
        quadratic[upper] = weights[1 + d :]
        self.quadratic = (quadratic + quadratic.T) / 2  # s_i s_j (i < j) splits over M_ij and M_ji
        self._curvature = np.linalg.eigvalsh(self.quadratic)[[0, -1]]
        return self(states)

    def __call__(self, states: np.ndarray) -> np.ndarray:
        if self.linear is None:
            raise RuntimeError("QuadraticValue called before fit")
        return self.constant + states @ self.linear + np.einsum("...i,ij,...j->...", states, self.quadratic, states)

    def box_bounds(self, centres: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of ``V̂`` over the boxes ``centre ± radius`` (per coordinate), each ``centres.shape[:-1]``.

        ``V̂(c + δ) = V̂(c) + gᵀδ + δᵀMδ`` with ``g = b + 2Mc``; ``|gᵀδ| ≤ |g|ᵀr`` and
        ``λ_min ‖r‖² ≤ δᵀMδ ≤ λ_max ‖r‖²`` (only the sign that can occur counts). Point boxes give ``V̂(c)``.
        """
        value = self(centres)
        gradient = self.linear + 2 * centres @ self.quadratic
        first = (np.abs(gradient) * radii).sum(-1)
        square = (radii**2).sum(-1)
        low_curvature, high_curvature = self._curvature
        lower = value - first + min(low_curvature, 0.0) * square
        upper = value + first + max(high_curvature, 0.0) * square
        return lower, upper
