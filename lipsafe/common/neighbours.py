"""Exact k-nearest-neighbour search over the live slots of a ring buffer (the index behind
:class:`~lipsafe.common.buffers.NeighbourReplayBuffer`).

Design (measured in ``benchmarks/knn.py``; results in ``benchmarks/results/knn.md``): replay data are
trajectories, on which KD-trees prune well, while brute force is linear in the fill and HNSW graphs lose
recall under time-ordered streaming inserts. A ring also overwrites its oldest rows, which no static
tree supports. So the index is a small *forest* over insertion time:

- a **big tree** over every row written when it was built, rebuilt every ``big_rebuild`` inserts; rows
  overwritten since are masked out of its queries (pykdtree's ``mask=``) — they are exactly the
  oldest rows, so the mask is maintained in ``O(1)`` per insert;
- a **small tree** over the rows written since the big build, rebuilt every ``small_rebuild`` inserts;
- a **tail** of the newest rows, searched by brute force;

and each query merges the three candidate lists. Every row is in exactly one live component, so the
result is exact (recall 1.0). The trees are pykdtree's, built on the key array itself without a copy
(the index costs a permutation array and the tree nodes); pykdtree reads the key rows at query time,
and a row that changes under a tree is always masked in it.

Optionally (``cache=True``) the big tree's answer for a *stored* row is cached until the next big
rebuild: within one build the big tree's unmasked set only shrinks and its unmasked keys never
change, so the ``k`` nearest unmasked rows are the first ``k`` still unmasked in the cached (longer)
list — exact as long as ``k`` of them remain (else the row is queried again). This trades
``capacity × (k + margin)`` int32 of memory for skipping the big tree on rows sampled again.

Keys may live in a different metric than the one asked for (``VecNormalize`` statistics drift after
the build). Given the per-dimension ratio ``r`` between the query metric and the key metric,
``min r · d_key ≤ d_query ≤ max r · d_key``, so candidates are fetched in the key metric and re-ranked
in the query metric, fetching more until the bound proves no other row can enter the top ``k``.
The same loop serves keys that are only a *lower bound* of the wanted distance (down-sampled image
frames, :func:`lipsafe.common.observations.image_key`): the caller passes the true distance as ``exact``, and
may cap the fetch (``max_fetch``): the answer is then the ``k`` truly nearest among the candidates,
with their true distances; :attr:`RingNeighbourIndex.last_proven` says for which share of the queries
the bound proved it the exact answer.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from pykdtree.kdtree import KDTree

_LEAF_SIZE = 16


def _smallest(distances: np.ndarray, slots: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` smallest entries of each row, sorted (a partition first when rows are long)."""
    if distances.shape[1] > 2 * k:
        part = np.argpartition(distances, k - 1, axis=1)[:, :k]
        distances, slots = np.take_along_axis(distances, part, 1), np.take_along_axis(slots, part, 1)
    order = np.argsort(distances, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(distances, order, 1), np.take_along_axis(slots, order, 1)


class RingNeighbourIndex:
    """Exact kNN over the rows of ``keys`` that currently hold data.

    :param keys: ``(capacity, dim)`` float32, C-contiguous, the ring's distance keys. The owner writes
        rows and then calls :meth:`insert` with their slot ids; the index never copies the array.
    :param big_rebuild: inserts between rebuilds of the big tree (capped at half the capacity).
    :param small_rebuild: inserts between rebuilds of the small tree.
    :param cache: cache each stored row's big-tree candidates until the next big rebuild (see the
        module docstring); used by queries that pass ``exclude`` with ``queries == keys[exclude]``.
    """

    def __init__(self, keys: np.ndarray, big_rebuild: int = 16_384, small_rebuild: int = 256, cache: bool = False):
        if keys.dtype != np.float32 or keys.ndim != 2 or not keys.flags.c_contiguous:
            raise ValueError(
                f"keys must be a C-contiguous (capacity, dim) float32 array, got {keys.dtype} {keys.shape}"
            )
        if big_rebuild < 1 or small_rebuild < 1:
            raise ValueError(f"rebuild periods must be >= 1, got {big_rebuild} and {small_rebuild}")
        self.keys = keys
        self.capacity, self.dim = keys.shape
        self.big_rebuild = int(max(1, min(big_rebuild, self.capacity // 2)))
        self.small_rebuild = int(max(1, min(small_rebuild, self.big_rebuild)))
        self.live = np.zeros(self.capacity, dtype=bool)  # rows holding data that may be returned
        self._big: KDTree | None = None
        self._big_size = 0  # the big tree covers slots [0, _big_size)
        self._big_mask = np.zeros(0, dtype=bool)  # True: changed or dead since the big build
        self._small: KDTree | None = None
        self._small_slots = np.zeros(0, dtype=np.int64)
        self._small_mask = np.zeros(0, dtype=bool)
        self._since_big: list[int] = []  # slots written since the big build, in order (may repeat)
        self._tail: list[int] = []  # slots written since the small build
        self._inserts_since_big = 0
        self._inserts_since_small = 0
        self.cache = bool(cache)
        self._epoch = 0  # big builds so far: a cached list is valid only within its build
        self.last_proven = 1.0  # share of the last query's answers proven exact (see ``max_fetch``)
        self._cache_rows: np.ndarray | None = None  # (capacity, width) int32 slots, -1 past the end
        self._cache_epoch: np.ndarray | None = None  # (capacity,) int32 build the row's list is from
        self.cache_hits = self.cache_queries = 0

    # ------------------------------------------------------------------ updates
    def _changed(self, slots: np.ndarray) -> None:
        """Mask rows whose key changed (or died) out of the trees built before the change."""
        in_big = slots[slots < self._big_size]
        self._big_mask[in_big] = True
        if len(self._small_slots):  # sorted (np.unique): a binary search, not np.isin's sort per insert
            at = np.minimum(np.searchsorted(self._small_slots, slots), len(self._small_slots) - 1)
            self._small_mask[at[self._small_slots[at] == slots]] = True

    def insert(self, slots: np.ndarray) -> None:
        """Declare that ``keys[slots]`` were (over)written with live data."""
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        self._changed(slots)
        self._forget(slots)
        self.live[slots] = True
        if self._inserts_since_big + len(slots) >= self.big_rebuild:
            self.rebuild()  # a bulk insert (or the periodic rebuild): no need to track the rows one by one
            return
        self._since_big.extend(slots.tolist())
        self._tail.extend(slots.tolist())
        self._inserts_since_big += len(slots)
        self._inserts_since_small += len(slots)
        if self._inserts_since_small >= self.small_rebuild:
            self._rebuild_small()

    def remove(self, slots: np.ndarray) -> None:
        """Declare that rows no longer hold a valid item (they are never returned until re-inserted)."""
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        self._changed(slots)
        self._forget(slots)
        self.live[slots] = False

    def _forget(self, slots: np.ndarray) -> None:
        """A row whose key changed has no valid cached list."""
        if self._cache_epoch is not None:
            self._cache_epoch[slots] = -1

    def rebuild(self) -> None:
        """Rebuild the big tree over every live row (also after the keys were recomputed)."""
        written = np.flatnonzero(self.live)
        self._big_size = int(written.max()) + 1 if len(written) else 0
        self._big = KDTree(self.keys[: self._big_size], leafsize=_LEAF_SIZE) if self._big_size else None
        self._big_mask = ~self.live[: self._big_size].copy()
        self._epoch += 1
        self._small, self._small_slots, self._small_mask = None, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool)
        self._since_big, self._tail = [], []
        self._inserts_since_big = self._inserts_since_small = 0

    def _rebuild_small(self) -> None:
        slots = np.unique(np.asarray(self._since_big, dtype=np.int64))
        slots = slots[self.live[slots]]
        self._small_slots = slots
        self._small = KDTree(np.ascontiguousarray(self.keys[slots]), leafsize=_LEAF_SIZE) if len(slots) else None
        self._small_mask = np.zeros(len(slots), dtype=bool)
        # The small tree holds a copy of its keys, and rows of the big tree it covers stay masked there.
        self._tail = []
        self._inserts_since_small = 0

    # ------------------------------------------------------------------ saving
    def structure(self) -> dict[str, np.ndarray | int]:
        """Which rows each component holds (not the trees): enough for :meth:`restore` to rebuild the same
        forest, so that a loaded buffer answers as the saved one would (which tree a row is in decides the
        order of equal distances), not as a freshly built one."""
        return {
            "live": self.live.copy(),
            "big_size": self._big_size,
            "big_mask": self._big_mask.copy(),
            "small_slots": self._small_slots.copy(),
            "small_mask": self._small_mask.copy(),
            "since_big": np.asarray(self._since_big, dtype=np.int64),
            "tail": np.asarray(self._tail, dtype=np.int64),
            "inserts_since_big": self._inserts_since_big,
            "inserts_since_small": self._inserts_since_small,
        }

    def restore(self, structure: dict[str, np.ndarray | int]) -> None:
        """The forest of :meth:`structure`, its trees built again over the current keys (the same keys for
        every row a tree may return: a row that changed since a build is masked in that tree)."""
        self.live = np.asarray(structure["live"], dtype=bool).copy()
        self._big_size = int(structure["big_size"])
        self._big = KDTree(self.keys[: self._big_size], leafsize=_LEAF_SIZE) if self._big_size else None
        self._big_mask = np.asarray(structure["big_mask"], dtype=bool).copy()
        self._small_slots = np.asarray(structure["small_slots"], dtype=np.int64).copy()
        self._small_mask = np.asarray(structure["small_mask"], dtype=bool).copy()
        small_keys = np.ascontiguousarray(self.keys[self._small_slots])
        self._small = KDTree(small_keys, leafsize=_LEAF_SIZE) if len(self._small_slots) else None
        self._since_big = np.asarray(structure["since_big"]).tolist()
        self._tail = np.asarray(structure["tail"]).tolist()
        self._inserts_since_big = int(structure["inserts_since_big"])
        self._inserts_since_small = int(structure["inserts_since_small"])
        self._epoch += 1

    # ------------------------------------------------------------------ queries
    @staticmethod
    def _query_tree(
        tree: KDTree, n_points: int, queries: np.ndarray, k: int, mask: np.ndarray, bound: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``min(k, n_points)`` nearest unmasked points of one tree: squared distances and tree indices
        (``inf`` and ``-1`` where fewer exist; pykdtree reports those as index ``n_points``). With a
        finite ``bound``, only points within that distance are searched for (the others are missing)."""
        kk = min(k, n_points)
        if bound is None or not np.isfinite(bound):
            d, i = tree.query(queries, k=kk, sqr_dists=True, mask=mask)
        else:  # pykdtree's bound is a strict distance (not squared): widen it a hair to keep ties
            d, i = tree.query(queries, k=kk, sqr_dists=True, mask=mask, distance_upper_bound=bound * (1 + 1e-6) + 1e-12)
        d, i = d.reshape(len(queries), kk).astype(np.float64), i.reshape(len(queries), kk).astype(np.int64)
        missing = i >= n_points
        d[missing], i[missing] = np.inf, -1
        return d, i

    @classmethod
    def _query_tree_within(
        cls, tree: KDTree, n_points: int, queries: np.ndarray, k: int, mask: np.ndarray, bounds: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """As :meth:`_query_tree`, but only points closer than each query's ``bounds`` (a distance
        some other component already reaches ``k`` times) are needed: the queries are searched in
        groups of similar bound, with pykdtree's ``distance_upper_bound`` pruning the far branches.
        A query far from every point of a small tree then costs little instead of a deep search."""
        out_d = np.full((len(queries), min(k, n_points)), np.inf)
        out_i = np.full(out_d.shape, -1, dtype=np.int64)
        order = np.argsort(bounds, kind="stable")
        for group in np.array_split(order, min(4, len(order))):
            if len(group):
                bound = float(bounds[group].max())
                out_d[group], out_i[group] = cls._query_tree(tree, n_points, queries[group], k, mask, bound)
        return out_d, out_i

    def _squared_to(self, queries: np.ndarray, rows: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Squared key distances from each query to its own candidate rows ``(B, n)`` (``inf`` where not valid)."""
        gap = self.keys[np.maximum(rows, 0)].astype(np.float64) - queries[:, None, :].astype(np.float64)
        return np.where(valid, np.einsum("bnd,bnd->bn", gap, gap), np.inf)

    def _cached_big(self, queries: np.ndarray, slots: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """The big tree's ``k`` nearest unmasked rows of the stored rows ``slots`` (``queries`` are
        their keys), from the cache where it still proves the answer, else from the tree (cached)."""
        if self._cache_rows is not None and self._cache_rows.shape[1] < k:
            # Wider than the cache (the re-ranking loop fetching more): ask the tree.
            return self._query_tree(self._big, self._big_size, queries, k, self._big_mask)
        width = k + max(4, k // 2)
        if self._cache_rows is None:
            self._cache_rows = np.full((self.capacity, width), -1, dtype=np.int32)
            self._cache_epoch = np.full(self.capacity, -1, dtype=np.int32)
        width = self._cache_rows.shape[1]
        rows = self._cache_rows[slots].astype(np.int64)
        ok = self._cache_epoch[slots] == self._epoch
        usable = (rows >= 0) & ~self._big_mask[np.maximum(rows, 0)]
        # Enough unmasked candidates left, or the list held every unmasked row of the build.
        ok &= (usable.sum(axis=1) >= k) | (rows[:, -1] < 0)
        self.cache_queries += len(slots)
        self.cache_hits += int(ok.sum())
        out_d = np.full((len(slots), k), np.inf)
        out_i = np.full((len(slots), k), -1, dtype=np.int64)
        if ok.any():
            d, cand = _smallest(self._squared_to(queries[ok], rows[ok], usable[ok]), rows[ok], k)
            out_d[ok], out_i[ok] = d, np.where(np.isfinite(d), cand, -1)
        miss = np.flatnonzero(~ok)
        if len(miss):
            # A stale list (earlier build, or a row since moved) still names live rows: the distance to
            # the last of them bounds the answer, which prunes the big tree's search. The whole list's
            # reach (not just the k-th) is used so that the answer usually fills the list and is cached.
            old = rows[miss]
            alive = (old >= 0) & self.live[np.maximum(old, 0)] & (old != slots[miss, None])
            stale = np.sort(self._squared_to(queries[miss], old, alive), axis=1)
            if stale.shape[1] < k:
                bounds = np.full(len(miss), np.inf)
            else:  # the farthest alive entry of the list, or the k-th where fewer are alive (inf if < k)
                last = np.maximum(np.isfinite(stale).sum(axis=1) - 1, k - 1)
                bounds = np.sqrt(stale[np.arange(len(miss)), last])
            d, i = self._query_tree_within(self._big, self._big_size, queries[miss], width, self._big_mask, bounds)
            stored = np.full((len(miss), width), -1, dtype=np.int32)
            stored[:, : i.shape[1]] = i
            self._cache_rows[slots[miss]] = stored
            # A list cut short by the bound is not the big tree's full answer: cached only when full
            # (or when the tree holds fewer rows than the list is long).
            full = np.isfinite(d[:, -1]) if i.shape[1] == width else np.zeros(len(miss), dtype=bool)
            self._cache_epoch[slots[miss]] = np.where(full | ~np.isfinite(bounds), self._epoch, -1)
            kk = min(k, d.shape[1])
            out_d[miss, :kk], out_i[miss, :kk] = d[:, :kk], i[:, :kk]
        return out_d, out_i

    def _candidates(
        self, queries: np.ndarray, k: int, slots: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Up to ``k`` nearest live rows per query in the key metric: squared distances and slots.
        ``slots``: the stored row each query is, when it is one (enables the cache)."""
        parts_d, parts_i = [], []
        bounds = np.full(len(queries), np.inf)  # the k-th distance found so far: nothing farther is needed
        if self._big is not None:
            if self.cache and slots is not None:
                d, i = self._cached_big(queries, slots, k)
            else:
                d, i = self._query_tree(self._big, self._big_size, queries, k, self._big_mask)
            parts_d.append(d)
            parts_i.append(i)
            if d.shape[1] == k:
                bounds = np.sqrt(d[:, -1])
        if self._small is not None:
            d, i = self._query_tree_within(self._small, len(self._small_slots), queries, k, self._small_mask, bounds)
            parts_d.append(d)
            parts_i.append(np.where(i >= 0, self._small_slots[np.maximum(i, 0)], -1))
        if self._tail:
            tail = np.unique(np.asarray(self._tail, dtype=np.int64))
            tail = tail[self.live[tail]]
            if len(tail):
                # ‖q‖² − 2 q·t + ‖t‖² in float64: one matmul instead of a (B, tail, dim) difference array.
                q, t = queries.astype(np.float64), self.keys[tail].astype(np.float64)
                squared = (q * q).sum(1)[:, None] - 2.0 * (q @ t.T) + (t * t).sum(1)[None]
                parts_d.append(np.maximum(squared, 0.0))
                parts_i.append(np.broadcast_to(tail, (len(queries), len(tail))))
        if not parts_d:
            return np.full((len(queries), 0), np.inf), np.full((len(queries), 0), -1, dtype=np.int64)
        distances, slots = np.concatenate(parts_d, axis=1), np.concatenate(parts_i, axis=1)
        distances, slots = _smallest(distances, slots, k)
        return self._canonical(queries, slots)

    def _canonical(self, queries: np.ndarray, slots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The chosen rows' squared distances recomputed one way (float64 differences) and the rows ordered
        by (distance, slot), whichever part of the index found them: an index built at once (a loaded
        buffer) answers exactly as one grown row by row, so a resumed run repeats the straight one."""
        valid = slots >= 0
        diff = self.keys[np.maximum(slots, 0)].astype(np.float64) - queries.astype(np.float64)[:, None, :]
        squared = np.where(valid, np.einsum("bkd,bkd->bk", diff, diff), np.inf)
        order = np.lexsort((np.where(valid, slots, np.iinfo(np.int64).max), squared), axis=-1)
        return np.take_along_axis(squared, order, 1), np.take_along_axis(slots, order, 1)

    def query(
        self,
        queries: np.ndarray,
        k: int,
        exclude: np.ndarray | None = None,
        ratio: np.ndarray | None = None,
        exact: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
        max_fetch: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact ``k`` nearest live rows of each query.

        :param queries: ``(B, dim)`` points in the key metric.
        :param k: neighbours per query.
        :param exclude: optional ``(B,)`` slot per query that must not be returned (the query itself).
        :param ratio: optional ``(dim,)`` positive per-dimension factor from the key metric to the
            metric distances are wanted in (``d = ‖r ⊙ (x − y)‖``); ``None`` means 1.
        :param exact: optional ``exact(queries_index, slots) -> distances``, the wanted distance of the
            queries ``queries_index`` ``(P,)`` to the rows ``slots`` ``(P, F)`` (``-1``: none, any value);
            the key distance must never exceed it (with ``ratio``: ``min ratio`` times it).
        :param max_fetch: with ``exact``, fetch at most this many candidates per query (``None``: as many
            as the proof of exactness needs, up to every live row).
        :return: ``(distances, slots)``, each ``(B, k)``, sorted; missing neighbours are ``inf`` and ``-1``.
        """
        queries = np.ascontiguousarray(queries, dtype=np.float32)
        batch = len(queries)
        extra = 0 if exclude is None else 1
        stored = None  # the stored row each query is, when the cache may answer for it
        if self.cache and exclude is not None:
            exclude = np.asarray(exclude, dtype=np.int64)
            if np.array_equal(queries, self.keys[exclude]):
                stored = exclude
        if exact is None and (ratio is None or np.all(ratio == 1.0)):
            squared, slots = self._candidates(queries, k + extra, stored)
            distances = np.sqrt(squared)
            self.last_proven = 1.0
            return self._finish(distances, slots, exclude, k)
        if exact is None:
            ratio = np.asarray(ratio, dtype=np.float64)
            exact = self._scaled(queries, ratio)
        low = 1.0 if ratio is None else ratio.min()  # unfetched rows are >= low · (largest fetched key distance)
        out_d = np.full((batch, k), np.inf)
        out_i = np.full((batch, k), -1, dtype=np.int64)
        pending = np.arange(batch)
        fetch = k + extra
        n_live = int(self.live.sum())
        cap = max(n_live, 1) if max_fetch is None else max(fetch, min(int(max_fetch), max(n_live, 1)))
        if max_fetch is not None:  # a capped fetch rarely proves itself early: fetch the cap at once
            fetch = cap
        proven = 0
        while len(pending):
            squared, slots = self._candidates(queries[pending], fetch, None if stored is None else stored[pending])
            true = np.where(slots >= 0, exact(pending, slots), np.inf)
            order = np.argsort(true, axis=1, kind="stable")
            true, slots = np.take_along_axis(true, order, 1), np.take_along_axis(slots, order, 1)
            d, i = self._finish(true, slots, None if exclude is None else exclude[pending], k)
            bound = low * np.sqrt(squared[:, -1]) if squared.shape[1] else np.full(len(pending), np.inf)
            if squared.shape[1]:  # every live row fetched, or fewer rows than asked for: nothing left out
                exhausted = (fetch >= n_live) | ~np.isfinite(squared[:, -1])
            else:
                exhausted = np.ones(len(d), dtype=bool)
            proof = (bound >= d[:, -1]) | exhausted
            done = proof | (fetch >= cap)
            proven += int(proof.sum())
            out_d[pending[done]], out_i[pending[done]] = d[done], i[done]
            pending = pending[~done]
            fetch = min(2 * fetch, cap)
        self.last_proven = proven / max(batch, 1)
        return out_d, out_i

    def _scaled(self, queries: np.ndarray, ratio: np.ndarray) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
        """``exact`` for keys in a metric ``ratio`` away from the wanted one."""

        def distances(pending: np.ndarray, slots: np.ndarray) -> np.ndarray:
            gap = (queries[pending][:, None, :] - self.keys[np.maximum(slots, 0)]).astype(np.float64) * ratio
            return np.linalg.norm(gap, axis=-1)

        return distances

    @staticmethod
    def _finish(
        distances: np.ndarray, slots: np.ndarray, exclude: np.ndarray | None, k: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Drop the excluded slot and pad to ``k`` columns."""
        if exclude is not None:
            keep = slots != np.asarray(exclude, dtype=np.int64)[:, None]
            # Move the excluded entry (if present) to the end, keeping the order of the others.
            order = np.argsort(~keep, axis=1, kind="stable")
            distances = np.where(keep, distances, np.inf)
            distances, slots = np.take_along_axis(distances, order, 1), np.take_along_axis(slots, order, 1)
            slots = np.where(np.isfinite(distances), slots, -1)
        distances, slots = distances[:, :k], slots[:, :k]
        if distances.shape[1] < k:
            pad = k - distances.shape[1]
            distances = np.pad(distances, ((0, 0), (0, pad)), constant_values=np.inf)
            slots = np.pad(slots, ((0, 0), (0, pad)), constant_values=-1)
        return distances, slots
