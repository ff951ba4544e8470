"""Exact out-of-support distances over a growing set of executed state–action pairs (docs/design.md §8).

``δ_t = min_{i<t} d_SA((s_t, a_t), (s_i, a_i))`` with ``d_SA = ‖Δs‖₂ + ‖Δa‖₂``. That sum of two
Euclidean norms is not a norm a KD-tree indexes, but it is sandwiched by the Euclidean norm of the
concatenated vector ``z = (s, a)``: ``‖Δz‖₂ ≤ d_SA ≤ √2 ‖Δz‖₂``. So a KD-tree over ``z`` finds exact
answers: take the ``k`` Euclidean-nearest candidates, compute their ``d_SA``; once the ``k``-th
Euclidean distance reaches the best ``d_SA`` found, no farther point can beat it. Otherwise ``k`` doubles.

The set only grows (history is never evicted), so it is kept as a logarithmic set of static trees
(Bentley & Saxe 1980): points go to a brute-force tail; a full tail becomes a tree, and trees of equal
size merge, so each point is rebuilt ``O(log N)`` times and a query visits ``O(log N)`` trees.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


class SupportIndex:
    """Append-only exact nearest-neighbour search under ``d_SA``.

    :param state_dim: dimension of the (flattened, normalised) states.
    :param action_dim: dimension of the (scaled) actions.
    :param tail_size: points kept in the brute-force tail before a tree is built.
    """

    def __init__(self, state_dim: int, action_dim: int, tail_size: int = 512):
        if state_dim < 1 or action_dim < 0:
            raise ValueError(f"need state_dim >= 1 and action_dim >= 0, got {state_dim} and {action_dim}")
        if tail_size < 1:
            raise ValueError(f"tail_size must be >= 1, got {tail_size}")
        self.state_dim = int(state_dim)
        self.dim = int(state_dim) + int(action_dim)
        self.tail_size = int(tail_size)
        self._blocks: list[tuple[cKDTree, np.ndarray]] = []  # (tree, points), sizes decreasing
        self._tail = np.empty((0, self.dim))

    def __len__(self) -> int:
        return sum(len(points) for _, points in self._blocks) + len(self._tail)

    def _pairs(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.float64)
        actions = np.asarray(actions, dtype=np.float64)
        if states.ndim != 2 or actions.ndim != 2 or len(states) != len(actions):
            raise ValueError(
                f"states and actions must be (N, d) arrays of equal N, got {states.shape} and {actions.shape}"
            )
        pairs = np.concatenate([states, actions], axis=1)
        if pairs.shape[1] != self.dim:
            raise ValueError(f"state_dim + action_dim is {self.dim}, got pairs of width {pairs.shape[1]}")
        return pairs

    def _d_sa(self, queries: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``d_SA`` between each query ``(B, dim)`` and candidate points ``(B, k, dim)``."""
        gap = points - queries[:, None, :]
        split = self.state_dim
        return np.linalg.norm(gap[..., :split], axis=-1) + np.linalg.norm(gap[..., split:], axis=-1)

    def add(self, states: np.ndarray, actions: np.ndarray) -> None:
        """Insert executed pairs, shapes ``(N, state_dim)`` and ``(N, action_dim)``."""
        self._tail = np.concatenate([self._tail, self._pairs(states, actions)])
        while len(self._tail) >= self.tail_size:
            block, self._tail = self._tail[: self.tail_size], self._tail[self.tail_size :]
            # Binary-counter merge: a new block absorbs every block not larger than it.
            while self._blocks and len(self._blocks[-1][1]) <= len(block):
                block = np.concatenate([self._blocks.pop()[1], block])
            self._blocks.append((cKDTree(block), block))

    def nearest_distance(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Exact ``min_i d_SA`` from each query pair to the stored pairs (``inf`` when empty)."""
        queries = self._pairs(states, actions)
        best = np.full(len(queries), np.inf)
        if len(self._tail):
            best = self._d_sa(queries, np.broadcast_to(self._tail, (len(queries), *self._tail.shape))).min(axis=1)
        for tree, points in self._blocks:
            self._search_tree(tree, points, queries, best)
        return best

    def _search_tree(self, tree: cKDTree, points: np.ndarray, queries: np.ndarray, best: np.ndarray) -> None:
        """Lower ``best`` in place with the exact ``d_SA`` minimum over one tree's points."""
        pending = np.arange(len(queries))
        k = 4
        while len(pending):
            k_eff = min(k, len(points))
            euclidean, index = tree.query(queries[pending], k=k_eff)
            euclidean, index = euclidean.reshape(len(pending), k_eff), index.reshape(len(pending), k_eff)
            candidate = self._d_sa(queries[pending], points[index]).min(axis=1)
            best[pending] = np.minimum(best[pending], candidate)
            if k_eff == len(points):
                return
            # Exact once the k-th Euclidean distance reaches the best d_SA (d_SA ≥ Euclidean).
            pending = pending[euclidean[:, -1] < best[pending]]
            k *= 4
