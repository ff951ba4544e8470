"""The grid of macrostates DPO abstracts the state space with, and interpolation onto its cell centres."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np


class GridAbstraction:
    """Macrostates: the cells of a regular grid over the clip box ``[low, high]`` (states outside are clipped).

    A successor state is spread over the centres of the cells around it by multilinear interpolation
    (Munos & Moore 2002), so values vary smoothly inside a cell instead of jumping at its border: with
    piecewise-constant values a small action that stays inside its cell always looks best, because its
    cheaper reward is seen and its worse successor is not.

    :param low: lower corner, one value per observation dimension.
    :param high: upper corner.
    :param bins: cells per dimension (an int or one per dimension).
    """

    def __init__(self, low: Sequence[float], high: Sequence[float], bins: int | Sequence[int]):
        self.low = np.asarray(low, dtype=np.float64).reshape(-1)
        self.high = np.asarray(high, dtype=np.float64).reshape(-1)
        if isinstance(bins, bool) or np.any(np.asarray(bins) < 1) or np.asarray(bins).dtype.kind not in "iu":
            raise ValueError(f"bins must be integers >= 1 (one or one per dimension), got {bins!r}")
        self.bins = np.broadcast_to(np.asarray(bins, dtype=int), self.low.shape).copy()
        if not (np.isfinite(self.low).all() and np.isfinite(self.high).all() and (self.high > self.low).all()):
            raise ValueError(f"the clip box needs finite low < high, got low={self.low}, high={self.high}")
        self.width = (self.high - self.low) / self.bins
        self.n_cells = int(np.prod(self.bins))

    def coordinates(self, states: np.ndarray) -> np.ndarray:
        """Integer cell coordinates ``(..., d)`` of states (clipped into the grid)."""
        return np.clip(np.floor((states - self.low) / self.width).astype(int), 0, self.bins - 1)

    def index(self, states: np.ndarray) -> np.ndarray:
        """Flat cell index of each state, shape ``states.shape[:-1]``."""
        return np.ravel_multi_index(np.moveaxis(self.coordinates(states), -1, 0), self.bins)

    def centres(self) -> np.ndarray:
        """``(n_cells, d)`` cell centres in flat-index order."""
        axes = [self.low[i] + (np.arange(b) + 0.5) * self.width[i] for i, b in enumerate(self.bins)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(self.bins))

    def box_cells(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices ``(..., M)`` of the cells each box ``[lower, upper]`` intersects, and which are real.

        Boxes touch different numbers of cells: the ``M`` slots are padded, ``valid`` marks the real ones.
        """
        first, last = self.coordinates(lower), self.coordinates(upper)
        per_dim = []
        for i in range(len(self.bins)):
            span = int((last[..., i] - first[..., i]).max(initial=0)) + 1
            coords = first[..., i, None] + np.arange(span)
            per_dim.append((np.minimum(coords, self.bins[i] - 1), coords <= last[..., i, None]))
        cells, valid = [], []
        for combo in itertools.product(*(range(c.shape[-1]) for c, _ in per_dim)):
            cells.append(np.ravel_multi_index([c[..., j] for (c, _), j in zip(per_dim, combo, strict=True)], self.bins))
            valid.append(np.logical_and.reduce([v[..., j] for (_, v), j in zip(per_dim, combo, strict=True)]))
        return np.stack(cells, -1), np.stack(valid, -1)

    def interpolation(self, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Interpolation weights on cell centres, bounded over the boxes ``[lower, upper]`` (``(..., d)``).

        The weight of centre ``c`` at a point is the product over dimensions of the hat ``max(0, 1 − |u − c|)``
        (``u``: the point in centre units, clipped into the grid); at every point the weights sum to 1.
        Over a box, each weight lies between the product of its per-dimension minima and the product of
        its maxima, so ``Σ lower ≤ 1 ≤ Σ upper`` (a well-formed bounded transition). A point box gives
        equal bounds: the interpolation weights themselves.

        :return: ``(cells, w_lower, w_upper)``, each ``(..., C)``: flat cell indices and weight bounds of the
            ``C`` centres the boxes can touch (unused slots carry weight 0).
        """
        per_dim = [self._hat_bounds(lower[..., i], upper[..., i], i) for i in range(len(self.bins))]
        cells, w_lo, w_up = [], [], []
        for combo in itertools.product(*(range(idx.shape[-1]) for idx, _, _ in per_dim)):
            coords = [idx[..., c] for (idx, _, _), c in zip(per_dim, combo, strict=True)]
            cells.append(np.ravel_multi_index(coords, self.bins))
            w_lo.append(np.prod([lo[..., c] for (_, lo, _), c in zip(per_dim, combo, strict=True)], axis=0))
            w_up.append(np.prod([up[..., c] for (_, _, up), c in zip(per_dim, combo, strict=True)], axis=0))
        return np.stack(cells, -1), np.stack(w_lo, -1), np.stack(w_up, -1)

    def _hat_bounds(self, lower: np.ndarray, upper: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per dimension: the centres an interval ``[lower, upper]`` touches and the hat's min and max over it."""
        last = self.bins[dim] - 1
        u_lo = np.clip((lower - self.low[dim]) / self.width[dim] - 0.5, 0.0, last)
        u_up = np.clip((upper - self.low[dim]) / self.width[dim] - 0.5, 0.0, last)
        first = np.floor(u_lo).astype(int)
        span = int((np.ceil(u_up).astype(int) - first).max(initial=0)) + 1
        centres = first[..., None] + np.arange(span)  # (..., span)
        valid = (centres <= last) & (centres <= np.ceil(u_up)[..., None])
        centres = np.minimum(centres, last)

        def hat(u: np.ndarray) -> np.ndarray:
            return np.clip(1.0 - np.abs(u[..., None] - centres), 0.0, 1.0)

        at_lo, at_up = hat(u_lo), hat(u_up)
        inside = (centres >= u_lo[..., None]) & (centres <= u_up[..., None])
        w_min = np.where(valid, np.minimum(at_lo, at_up), 0.0)  # a hat is unimodal: its min is at an end
        w_max = np.where(valid, np.where(inside, 1.0, np.maximum(at_lo, at_up)), 0.0)
        return centres, w_min, w_max
