"""A least-squares model of the displacement ``s' − s`` on ``(s, a)``, for DPO's estimated transfer.

The thesis code (``potion``'s ``DPO/linear_estimation.py``, one-dimensional tasks) fits the displacement
by least squares on the features ``1, s, a, s·a, s², a²``, with a ridge variant. Here: every monomial of
``x = (s, a)`` up to ``degree`` (degree 2 is that feature set in any dimension), one ridge regression per
output coordinate solved by :func:`numpy.linalg.lstsq`, and a residual bound on the data it was fitted on.
"""

from __future__ import annotations

import itertools

import numpy as np

from lipsafe.common.validation import check_int, check_number


def monomials(x: np.ndarray, degree: int) -> np.ndarray:
    """``(..., F)``: every monomial of the coordinates of ``x`` of total degree 0 to ``degree``, the products
    of each degree in ``itertools.combinations_with_replacement`` order (row-major upper triangle for 2)."""
    columns = [np.ones(x.shape[:-1])]
    for power in range(1, degree + 1):
        for combination in itertools.combinations_with_replacement(range(x.shape[-1]), power):
            columns.append(np.prod(x[..., list(combination)], axis=-1))
    return np.stack(columns, axis=-1)


def ridge_least_squares(phi: np.ndarray, targets: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """Weights of ``targets ≈ φ w`` under ``ridge · n ‖w_{1:}‖²`` (no penalty on the first, constant, feature),
    and the augmented design ``[φ; √(ridge n) I]`` they were solved on (:func:`numpy.linalg.lstsq`)."""
    n, width = phi.shape
    penalty = np.sqrt(ridge * n) * np.eye(width)[1:]
    augmented = np.concatenate([phi, penalty])
    padded = np.concatenate([targets, np.zeros((width - 1, *targets.shape[1:]))])
    return np.linalg.lstsq(augmented, padded, rcond=None)[0], augmented


class DisplacementModel:
    """``Δ̂(s, a) = Wᵀ φ(s, a)``: ridge least squares of ``s' − s`` on the monomials ``φ`` of ``(s, a)``.

    :param degree: highest total degree of the monomials (1: affine in ``s`` and ``a``).
    :param ridge: L2 penalty on every weight but the intercept (relative to the number of samples).
    :param residual_quantile: the residual bound ``ε̂`` per output coordinate is this quantile of the
        absolute residuals on the fitted data (1: their maximum).
    """

    def __init__(self, degree: int = 1, ridge: float = 1e-6, residual_quantile: float = 1.0):
        self.degree = check_int("regression_degree", degree, 1)
        self.ridge = check_number("regression_ridge", ridge)
        if not 0 < residual_quantile <= 1:
            raise ValueError(f"residual_quantile must be in (0, 1], got {residual_quantile!r}")
        self.residual_quantile = float(residual_quantile)
        self.weights: np.ndarray | None = None
        self.residual_bound: np.ndarray | None = None

    def features(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``(..., F)`` monomials of ``x = (s, a)`` of degree 0 to ``degree``."""
        return monomials(np.concatenate([states, actions], axis=-1), self.degree)

    def fit(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> DisplacementModel:
        """Fit on rows of ``(s, a, s')``; sets ``weights`` ``(F, d)`` and ``residual_bound`` ``(d,)``."""
        phi = self.features(states, actions)
        targets = next_states - states
        self.weights, augmented = ridge_least_squares(phi, targets, self.ridge)
        residuals = np.abs(targets - phi @ self.weights)
        self.residual_bound = np.quantile(residuals, self.residual_quantile, axis=0)
        self._gram_inverse = np.linalg.pinv(augmented.T @ augmented)
        self.max_leverage = float(self._leverage(phi).max())
        return self

    def leverage(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``φᵀ (ΦᵀΦ + ridge)⁻¹ φ`` of queries: at most 1 on the fitted data, large off the data's span.

        Data from one deterministic linear policy lie on ``a = θs``, where ``s`` and ``a`` cannot be told
        apart: a query off that plane is an extrapolation the residual bound says nothing about.
        """
        return self._leverage(self.features(states, actions))

    def predict_and_leverage(self, states: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` and :meth:`leverage` of the same queries, their features built once."""
        if self.weights is None:
            raise RuntimeError("DisplacementModel.predict before fit")
        phi = self.features(states, actions)
        return phi @ self.weights, self._leverage(phi)

    def _leverage(self, phi: np.ndarray) -> np.ndarray:
        return np.einsum("...i,ij,...j->...", phi, self._gram_inverse, phi)

    def predict(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``Δ̂(s, a)``, shape ``(..., d)``."""
        if self.weights is None:
            raise RuntimeError("DisplacementModel.predict before fit")
        return self.features(states, actions) @ self.weights
