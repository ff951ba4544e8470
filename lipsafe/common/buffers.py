"""Replay buffers that return, with every sampled transition, its nearest stored transitions (docs/design.md §5).

Distances are Euclidean between observations *in the space the networks see*: SB3's preprocessed
form (Box values, one-hot Discrete / MultiDiscrete, 0/1 MultiBinary), flattened (Dict observations:
keys in sorted order), divided by ``VecNormalize``'s running standard deviation when a
``VecNormalize`` env is passed to :meth:`sample` (its mean cancels in a difference; its clipping at
``clip_obs`` is ignored), and multiplied by an optional per-dimension ``metric_scale``. Discrete parts
must match for a neighbour to count: a stored transition whose discrete entries differ from the
query's is masked, so a neighbour's distance is its distance on the Box entries, and the transfer
``ŝ' = s_i + (s'_j − s_j)`` gives the neighbour's own discrete successor (exact, since ``s_i = s_j``
there).

Image entries (SB3's image Boxes) are measured in the networks' units, pixel values divided by 255.
The index keys on down-sampled frames (:func:`lipsafe.common.observations.image_key`, a lower bound of the
frame distance, at most 64 values per entry) and re-ranks ``REDUCED_CANDIDATES · (k + 1)`` candidates
on the whole observations: a neighbour's distance ``δ_ij`` is always its exact distance (what the
intervals need to stay sound), while the neighbour *set* is the exact ``k`` nearest only where the lower
bound proves it — frames of small objects on a fixed background are nearly equidistant, and proving it
would mean scanning the ring. The share proven is :attr:`NeighbourSearch.exact_fraction` (LSDPG logs it
as ``knn/exact_fraction``). Vector observations wider than the index's KD-trees take (127 values) are
keyed the same way (:func:`lipsafe.common.observations.group_key`); narrower ones stay exact. ``metric_scale``
and ``VecNormalize`` are refused with image entries (SB3 does not normalise frames either).

Why this module is long: the Box and the Dict buffers share one neighbour search
(:class:`NeighbourSearch`) and differ only in how observations are stored; keeping the three together
keeps that contract in one place. The index itself is :mod:`lipsafe.common.neighbours`.
"""

from __future__ import annotations

import copy
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from lipsafe.common.cost_buffers import CostStorage
from lipsafe.common.neighbours import RingNeighbourIndex
from lipsafe.common.observations import DISCRETE_MATCH, feature_size, features, is_discrete, is_image, key_reductions
from lipsafe.common.validation import check_int

# With reduced keys (frames, wide vectors), neighbours are the nearest of this many times k + 1 candidates.
REDUCED_CANDIDATES = 4

# Feature values expanded at a time when keys are (re)written (8 MB of float64).
_KEY_CHUNK = 1 << 20

# Rebuild the keys when VecNormalize's scale drifted by more than this factor since they were computed.
_SCALE_DRIFT = 1.1


class Neighbours(NamedTuple):
    """Stored transitions near some query states; ``mask`` is False where fewer than ``k`` exist.

    Shapes: ``indices``, ``distances``, ``mask``, ``rewards``, ``dones``, ``costs``: ``(B, K)``; ``actions``:
    ``(B, K, action_dim)``; ``observations``, ``next_observations``: ``(B, K, *obs_shape)`` (a dict of
    such tensors for Dict observations), normalised like the sampled observations.
    ``indices`` are flat slots ``row * n_envs + env`` of the buffer (``-1`` when missing).
    """

    indices: th.Tensor
    distances: th.Tensor
    mask: th.Tensor
    observations: th.Tensor | dict[str, th.Tensor]
    actions: th.Tensor
    rewards: th.Tensor
    next_observations: th.Tensor | dict[str, th.Tensor]
    dones: th.Tensor
    costs: th.Tensor | None = None


class NeighbourReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` fields, then the sampled slots and their neighbours, then the costs
    (``info["cost"]``) of the sampled transitions ``(B, 1)`` and of their neighbours ``(B, K)``."""

    observations: th.Tensor | dict[str, th.Tensor]
    actions: th.Tensor
    next_observations: th.Tensor | dict[str, th.Tensor]
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    indices: th.Tensor | None = None
    neighbour_indices: th.Tensor | None = None
    neighbour_distances: th.Tensor | None = None
    neighbour_mask: th.Tensor | None = None
    neighbour_observations: th.Tensor | dict[str, th.Tensor] | None = None
    neighbour_actions: th.Tensor | None = None
    neighbour_rewards: th.Tensor | None = None
    neighbour_next_observations: th.Tensor | dict[str, th.Tensor] | None = None
    neighbour_dones: th.Tensor | None = None
    costs: th.Tensor | None = None
    neighbour_costs: th.Tensor | None = None


class NeighbourSearch(CostStorage):
    """Neighbour search shared by the Box and Dict buffers; they supply observation access."""

    n_neighbours: int
    metric_scale: np.ndarray | None

    def _init_neighbours(
        self,
        n_neighbours: int,
        metric_scale: np.ndarray | None,
        big_rebuild: int,
        small_rebuild: int,
        neighbour_cache: bool = False,
    ) -> None:
        check_int("n_neighbours", n_neighbours, 1)
        self.n_neighbours = int(n_neighbours)
        parts = self._key_parts()
        self._reducers, sizes = key_reductions(parts)
        self.key_dim = sum(sizes)
        self._frame_size = sum(feature_size(space) for space in parts)  # values of one observation's features
        self._has_images = any(is_image(space) for space in parts)
        # Discrete parts must match for a neighbour to count: their one-hot entries are scaled far apart.
        self._match = (
            np.concatenate(
                [np.full(feature_size(space), DISCRETE_MATCH if is_discrete(space) else 1.0) for space in parts]
            )
            if any(is_discrete(space) for space in parts)
            else None
        )
        if metric_scale is not None and self._has_images:
            raise ValueError("metric_scale is not supported with image observations: leave it None")
        if metric_scale is not None:
            metric_scale = np.asarray(metric_scale, dtype=np.float64).reshape(-1)
            if metric_scale.shape != (self._frame_size,) or not (
                np.isfinite(metric_scale).all() and (metric_scale > 0).all()
            ):
                raise ValueError(
                    f"metric_scale must hold {self._frame_size} finite positive values (one per flattened "
                    f"observation dimension), got {metric_scale}"
                )
        self.metric_scale = metric_scale
        self.big_rebuild = int(big_rebuild)
        self.small_rebuild = int(small_rebuild)
        self.neighbour_cache = bool(neighbour_cache)
        self._init_costs()
        self._reset_index()

    def _reset_index(self) -> None:
        self._index: RingNeighbourIndex | None = None
        self._keys: np.ndarray | None = None
        self._key_scale: np.ndarray | None = None  # per-dimension scale the keys were computed with
        self._keys_are_view = False  # True: the keys are the observation array itself

    # ---------------------------------------------------------------- pickling
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        # The keys and the trees derive from the stored observations: rebuilt on first use, never stale, and
        # as they were (which rows each tree holds, the metric of the keys), so that a resumed run's queries
        # answer as the saved run's would (RingNeighbourIndex.structure).
        index = state.pop("_index", None)
        if index is not None:
            state["_index_structure"] = (index.structure(), self._key_scale)
        state["_index"] = state["_keys"] = state["_key_scale"] = None
        state["_keys_are_view"] = False
        return state

    def live_copy(self) -> NeighbourSearch:
        """A copy that holds only the rows written so far (all of them once the buffer is full), with its own
        arrays and an index rebuilt on first use: what a model saved with its certificate's data carries
        (:meth:`~lipsafe.SafeLSDPG.save`). Its neighbour queries answer as this buffer's."""
        copied = copy.copy(self)  # through __getstate__: no index, arrays shared until replaced below
        copied.__dict__.pop("_index_structure", None)  # the forest of the full-sized arrays
        rows = self.buffer_size if self.full else min(self.pos + int(self.optimize_memory_usage), self.buffer_size)
        for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts",
                     "costs", "margins", *self.columns):  # fmt: skip
            value = getattr(self, name, None)
            if isinstance(value, dict):
                setattr(copied, name, {key: array[:rows].copy() for key, array in value.items()})
            elif isinstance(value, np.ndarray):
                setattr(copied, name, value[:rows].copy())
        copied.buffer_size = rows
        return copied

    # ---------------------------------------------------------------- layout
    @property
    def n_slots(self) -> int:
        return self.buffer_size * self.n_envs

    def _live_rows(self) -> np.ndarray:
        """Rows that hold a complete transition."""
        if not self.full:
            return np.arange(self.pos)
        rows = np.arange(self.buffer_size)
        if self.optimize_memory_usage:  # row `pos` holds the newest next_obs, not a transition
            rows = rows[rows != self.pos]
        return rows

    def stored_observations(self, slots: np.ndarray, successor: bool = False) -> np.ndarray | dict[str, np.ndarray]:
        """The stored observations (``successor``: next observations) at flat ``slots``, as the buffer stores
        them (a query for :meth:`nearest_slots`)."""
        rows, envs = np.divmod(np.asarray(slots, dtype=np.int64), self.n_envs)
        source = self.next_observations if successor else self.observations
        if successor and self.optimize_memory_usage:  # the next observation is the next row's observation
            source, rows = self.observations, (rows + 1) % self.buffer_size
        if isinstance(source, dict):
            return {key: value[rows, envs] for key, value in source.items()}
        return source[rows, envs]

    def stored_features(self, slots: np.ndarray, successor: bool = False) -> np.ndarray:
        """The stored observations (``successor``: next observations) at flat ``slots`` as ``(n, d)`` float64
        rows in SB3's preprocessed form and the environment's own units — no ``VecNormalize``, no
        ``metric_scale``, all Dict entries in sorted order: what a margin certificate measures."""
        stored = self.stored_observations(slots, successor)
        if isinstance(self.observation_space, spaces.Dict):
            keys = sorted(self.observation_space.spaces)
            return np.concatenate([features(self.observation_space[k], stored[k]) for k in keys], axis=1)
        return features(self.observation_space, stored)

    def rows_written_since(self, rows: np.ndarray) -> np.ndarray:
        """How many rows were written from each of ``rows`` on (itself included): ``k`` rows after ``r`` hold
        the steps that followed it (in time, per environment) while ``k`` is below this."""
        rows = np.asarray(rows, dtype=np.int64)
        if self.full:
            return (self.pos - rows - 1) % self.buffer_size + 1
        return np.where(rows < self.pos, self.pos - rows, 0)

    def _live_slots(self) -> np.ndarray:
        rows = self._live_rows()
        return (rows[:, None] * self.n_envs + np.arange(self.n_envs)[None, :]).reshape(-1)

    def size_live(self) -> int:
        """Number of stored transitions that can be returned as neighbours (no array built: hot path)."""
        if not self.full:
            return self.pos * self.n_envs
        return (self.buffer_size - int(self.optimize_memory_usage)) * self.n_envs

    # ---------------------------------------------------------------- keys
    def _distance_scale(self, env: VecNormalize | None) -> np.ndarray | None:
        """Per-dimension factor from stored observations to the distance space (None: identity)."""
        scale = None if self.metric_scale is None else self.metric_scale.copy()
        vec_scale = self._vecnormalize_scale(env) if isinstance(env, VecNormalize) and env.norm_obs else None
        if vec_scale is not None and self._normalises_images(env):
            raise ValueError(
                "VecNormalize(norm_obs=True) is not supported with image observations by the neighbour buffers: "
                "pass norm_obs=False (SB3 does not normalise frames either) or norm_obs_keys without the image entries"
            )
        if vec_scale is not None:
            scale = vec_scale if scale is None else scale * vec_scale
        return scale

    def _ensure_index(self, env: VecNormalize | None) -> np.ndarray | None:
        """Build the index if needed; return the ratio of the wanted metric to the key metric."""
        scale = self._distance_scale(env)
        self._restore_index()
        if self._index is not None:
            if scale is None and self._key_scale is None:
                return None
            dim = getattr(self, "_frame_size", self.key_dim)
            wanted = np.ones(dim) if scale is None else scale
            ratio = wanted / (np.ones(dim) if self._key_scale is None else self._key_scale)
            if ratio.max() / ratio.min() <= _SCALE_DRIFT:
                return ratio
        self._build_index(scale)
        return None

    def _restore_index(self) -> None:
        """A loaded buffer's index: the saved forest in the saved metric (:meth:`__getstate__`), built before
        the first query or the first row added after loading, whichever comes first."""
        saved = self.__dict__.pop("_index_structure", None)
        if self._index is None and saved is not None:
            structure, key_scale = saved
            self._build_index(key_scale, structure)

    def _build_index(self, scale: np.ndarray | None, structure: dict[str, Any] | None = None) -> None:
        view = self._zero_copy_keys() if scale is None else None
        self._keys_are_view = view is not None
        self._keys = view if view is not None else np.zeros((self.n_slots, self.key_dim), dtype=np.float32)
        self._key_scale = scale
        slots = self._live_slots()
        if view is None and len(slots):
            self._write_keys(slots)
        self._index = RingNeighbourIndex(
            self._keys,
            big_rebuild=self.big_rebuild,
            small_rebuild=self.small_rebuild,
            cache=getattr(self, "neighbour_cache", False),  # buffers pickled before the option had none
        )
        if structure is not None and len(structure["live"]) == len(self._keys):
            self._index.restore(structure)
            return
        self._index.live[slots] = True
        self._index.rebuild()

    def _write_keys(self, slots: np.ndarray) -> None:
        """Copy the stored observations of ``slots`` into the key array, in the key metric."""
        scale = 1.0 if self._key_scale is None else self._key_scale
        step = max(1, _KEY_CHUNK // max(1, getattr(self, "_frame_size", self.key_dim)))
        for start in range(0, len(slots), step):  # in chunks: a full rebuild would expand every frame at once
            chunk = slots[start : start + step]
            self._keys[chunk] = self._to_keys(self._flat_observations(chunk) * scale)

    @property
    def reduced_keys(self) -> bool:
        """Whether some entries' keys are reduced (frames, wide vectors): answers are then re-ranked, and
        :attr:`exact_fraction` says how many were proven the exact nearest."""
        return getattr(self, "_reducers", None) is not None

    def _to_keys(self, flat: np.ndarray) -> np.ndarray:
        """Feature rows (in the key metric) as key rows: reduced entries through their lower-bound keys
        (:func:`~lipsafe.common.observations.key_reductions`), the others as they are."""
        if not self.reduced_keys:
            return flat
        parts, start = [], 0
        for space, reduce in zip(self._key_parts(), self._reducers, strict=True):
            size = feature_size(space)
            part = flat[:, start : start + size]
            parts.append(part if reduce is None else reduce(part))
            start += size
        return np.concatenate(parts, axis=1)

    def _exact_distances(self, queries: np.ndarray, ratio: np.ndarray | None) -> Any:
        """``exact`` for the index (None without reduced keys): distances of feature rows ``queries`` to
        stored rows on the whole observations, in this request's metric (the key metric times ``ratio``,
        :meth:`_ensure_index`), in chunks of about 16 MB."""
        if not self.reduced_keys:
            return None
        scale = self._key_scale if ratio is None else (1.0 if self._key_scale is None else self._key_scale) * ratio
        scale = None if scale is None else scale.astype(np.float32)

        def distances(pending: np.ndarray, slots: np.ndarray) -> np.ndarray:
            out = np.empty(slots.shape)
            chunk = max(1, (1 << 22) // max(1, slots.shape[1] * queries.shape[1]))
            for start in range(0, len(pending), chunk):  # float32: frames are k/255, sums of ~10⁴ terms
                rows = slots[start : start + chunk]
                stored = self._flat_observations(np.maximum(rows, 0).reshape(-1), np.float32).reshape(*rows.shape, -1)
                gap = stored - queries[pending[start : start + chunk]][:, None, :].astype(np.float32)
                if scale is not None:
                    gap *= scale
                out[start : start + chunk] = np.sqrt(np.einsum("pfd,pfd->pf", gap, gap))
            return out

        return distances

    def _before_add(self) -> None:
        self._restore_index()
        if self._index is not None and self.optimize_memory_usage:
            # The row after `pos` is about to receive next_obs: it stops being a valid transition.
            row = (self.pos + 1) % self.buffer_size
            self._index.remove(row * self.n_envs + np.arange(self.n_envs))

    def _after_add(self, row: int) -> None:
        self._restore_index()
        if self._index is None:
            return
        slots = row * self.n_envs + np.arange(self.n_envs)
        if not self._keys_are_view:
            self._write_keys(slots)
        self._index.insert(slots)

    # ---------------------------------------------------------------- queries

    def _gather(
        self, slots: np.ndarray, distances: np.ndarray, env: VecNormalize | None, goals: np.ndarray | None = None
    ) -> Neighbours:
        """The stored transitions at ``slots`` ``(B, K)`` (``-1``: none); ``goals`` ``(B, ...)``: relabel them
        for these goals (:class:`~lipsafe.NeighbourHerReplayBuffer`)."""
        mask = slots >= 0
        if getattr(self, "_match", None) is not None:  # a neighbour whose discrete parts differ does not count
            mask &= distances < DISCRETE_MATCH / 2  # a mismatch is at >= DISCRETE_MATCH (float32 keys)
        safe = np.where(mask, slots, 0)
        rows, envs = np.divmod(safe, self.n_envs)
        observations, next_observations, rewards = self._neighbour_transitions(rows, envs, env, goals)
        dones = self.dones[rows, envs] * (1 - self.timeouts[rows, envs])
        return Neighbours(
            indices=self.to_torch(slots),
            distances=self.to_torch(np.where(mask, distances, np.inf).astype(np.float32)),
            mask=th.as_tensor(mask, device=self.device),
            observations=observations,
            actions=self.to_torch(self.actions[rows, envs]),
            rewards=self.to_torch(np.where(mask, rewards, 0.0).astype(np.float32)),
            next_observations=next_observations,
            dones=self.to_torch(np.where(mask, dones, 0.0).astype(np.float32)),
            costs=self.to_torch(np.where(mask, self.costs[rows, envs], 0.0).astype(np.float32)),
        )

    def _neighbour_transitions(
        self, rows: np.ndarray, envs: np.ndarray, env: VecNormalize | None, goals: np.ndarray | None
    ) -> tuple[Any, Any, np.ndarray]:
        """Observations, next observations (tensors, networks' units) and rewards (array) at ``(rows, envs)``."""
        flat_rows, flat_envs = rows.reshape(-1), envs.reshape(-1)
        return (
            self._observations_at(flat_rows, flat_envs, env, rows.shape),
            self._next_observations_at(flat_rows, flat_envs, env, rows.shape),
            self._normalize_reward(self.rewards[rows, envs], env),
        )

    def neighbours(
        self, observations: np.ndarray | dict[str, np.ndarray], k: int | None = None, env: VecNormalize | None = None
    ) -> Neighbours:
        """The ``k`` stored transitions whose states are nearest to arbitrary query states.

        :param observations: a batch of observations in the *stored* (un-normalised) space, shape
            ``(B, *obs_shape)`` (a dict of such arrays for Dict observations).
        :param k: neighbours per query (default ``n_neighbours``); at most the number stored.
        :param env: the ``VecNormalize`` the networks see through, if any (distances are in its units).
        """
        distances, slots = self._query_states(observations, k, env)
        return self._gather(slots, distances, env)

    def nearest_slots(
        self, observations: np.ndarray | dict[str, np.ndarray], k: int | None = None, env: VecNormalize | None = None
    ) -> np.ndarray:
        """The flat slots ``(B, k)`` of the ``k`` stored transitions nearest to arbitrary query states (as
        :meth:`neighbours`, without gathering them)."""
        return self._query_states(observations, k, env)[1]

    def _query_states(
        self, observations: np.ndarray | dict[str, np.ndarray], k: int | None, env: VecNormalize | None
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(distances, slots)`` of the ``k`` stored transitions nearest to arbitrary query states."""
        k = self.n_neighbours if k is None else k
        k = check_int("k", k, 1)
        live = self.size_live()
        if k > live:
            raise ValueError(f"k={k} is larger than the {live} transitions stored; wait for more data or lower k")
        flat = self._flatten_query(observations)
        ratio = self._ensure_index(env)
        query_keys = self._to_keys(flat * (1.0 if self._key_scale is None else self._key_scale))
        exact = self._exact_distances(flat, ratio)
        return self._index.query(query_keys, k, ratio=ratio, exact=exact, max_fetch=self._cap(k))

    def _cap(self, k: int) -> int | None:
        return REDUCED_CANDIDATES * (k + 1) if self.reduced_keys else None

    @property
    def exact_fraction(self) -> float | None:
        """Share of the last neighbour query's answers proven to be the exact ``k`` nearest (1.0 without
        reduced keys; ``None`` before the first query)."""
        return None if self._index is None else self._index.last_proven

    def _sample_slots(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        # The global numpy generator, as SB3's buffers use: seeded by the algorithm's set_random_seed.
        if self.optimize_memory_usage and self.full:
            rows = (np.random.randint(1, self.buffer_size, size=batch_size) + self.pos) % self.buffer_size  # noqa: NPY002
        else:
            rows = np.random.randint(0, self.buffer_size if self.full else self.pos, size=batch_size)  # noqa: NPY002
        envs = np.random.randint(0, high=self.n_envs, size=batch_size)  # noqa: NPY002
        return rows, envs

    def sample(
        self, batch_size: int, env: VecNormalize | None = None, n_neighbour_queries: int | None = None
    ) -> NeighbourReplayBufferSamples:
        """Sample transitions uniformly, each with its ``n_neighbours`` nearest other stored transitions.

        Neighbours are exact (by state distance in the space the networks see, see the module docs)
        over the live part of the ring; a transition is never its own neighbour; with fewer stored
        transitions than ``n_neighbours + 1`` the missing ones have ``neighbour_mask`` False.

        :param batch_size: number of transitions (drawn exactly as SB3's ``ReplayBuffer.sample`` draws them).
        :param env: the ``VecNormalize`` the networks see through, if any.
        :param n_neighbour_queries: look up neighbours for the first ``n_neighbour_queries`` sampled
            transitions only (they are in random order, so this is a uniform sub-sample); the neighbour
            fields then have leading size ``n_neighbour_queries``. ``None``: all; ``0``: none (the
            neighbour fields are ``None`` and no index is built), which bounds the cost per update.
        """
        if self.size_live() == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        n_queries = batch_size if n_neighbour_queries is None else int(n_neighbour_queries)
        if not 0 <= n_queries <= batch_size:
            raise ValueError(f"n_neighbour_queries must be in [0, batch_size={batch_size}], got {n_neighbour_queries}")
        rows, envs = self._sample_slots(batch_size)
        slots = rows * self.n_envs + envs
        base = self._transitions_at(rows, envs, env)
        costs = self.to_torch(self.costs[rows, envs].reshape(-1, 1))
        if n_queries == 0:
            return self._samples(base, slots, costs, None)
        distances, neighbour_slots = self._query_sampled(slots[:n_queries], env)
        return self._samples(base, slots, costs, self._gather(neighbour_slots, distances, env))

    def _query_sampled(self, query: np.ndarray, env: VecNormalize | None) -> tuple[np.ndarray, np.ndarray]:
        """``(distances, neighbour slots)`` of sampled slots, never themselves."""
        ratio = self._ensure_index(env)
        exact = self._exact_distances(self._flat_observations(query), ratio) if self.reduced_keys else None
        k, cap = self.n_neighbours, self._cap(self.n_neighbours)
        return self._index.query(self._keys[query], k, exclude=query, ratio=ratio, exact=exact, max_fetch=cap)

    def _samples(
        self, base: Any, slots: np.ndarray, costs: th.Tensor, near: Neighbours | None
    ) -> NeighbourReplayBufferSamples:
        """SB3's five fields ``base``, the sampled slots and costs, and the neighbours (if queried)."""
        fields: dict[str, Any] = dict(discounts=None, indices=self.to_torch(slots), costs=costs)
        if near is not None:
            fields |= {f"neighbour_{name}": getattr(near, name) for name in Neighbours._fields}
        return NeighbourReplayBufferSamples(*base, **fields)

    def _transitions_at(self, rows: np.ndarray, envs: np.ndarray, env: VecNormalize | None) -> tuple:
        """``(obs, actions, next_obs, dones, rewards)`` of the given transitions, as SB3 returns them."""
        shape = rows.shape
        dones = (self.dones[rows, envs] * (1 - self.timeouts[rows, envs])).reshape(-1, 1)
        rewards = self._normalize_reward(self.rewards[rows, envs].reshape(-1, 1), env)
        return (
            self._observations_at(rows, envs, env, shape),
            self.to_torch(self.actions[rows, envs]),
            self._next_observations_at(rows, envs, env, shape),
            self.to_torch(dones),
            self.to_torch(rewards),
        )

    def _check_query_array(self, name: str, array: np.ndarray, obs_shape: tuple[int, ...]) -> np.ndarray:
        array = np.asarray(array)
        if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
            raise TypeError(f"{name} must be a numeric array, got dtype {array.dtype}")
        if array.shape[1:] != tuple(obs_shape) or array.ndim != len(obs_shape) + 1:
            raise ValueError(f"{name} must have shape (B, {', '.join(map(str, obs_shape))}), got {array.shape}")
        return array

    def _keyed(self, flat: np.ndarray) -> np.ndarray:
        """Preprocessed observations as key rows: discrete parts scaled apart (see ``_match``)."""
        return flat if getattr(self, "_match", None) is None else flat * self._match


class NeighbourReplayBuffer(NeighbourSearch, ReplayBuffer):
    """A ``ReplayBuffer`` whose samples carry each transition's nearest stored transitions.

    :param buffer_size: max number of transitions (over all environments).
    :param observation_space: a Box observation space.
    :param action_space: the action space.
    :param device: where sampled tensors go.
    :param n_envs: number of parallel environments.
    :param optimize_memory_usage: SB3's single-array storage of observations and next observations.
    :param handle_timeout_termination: treat time-limit truncation as non-terminal (SB3 semantics).
    :param n_neighbours: ``K``, neighbours returned with every sampled transition.
    :param metric_scale: optional per-dimension factor (length: flattened observation size) applied
        to observations before distances are taken, in addition to ``VecNormalize``'s scaling.
    :param big_rebuild: inserts between full index rebuilds (see :mod:`lipsafe.common.neighbours`).
    :param small_rebuild: inserts between rebuilds of the index's small tree.
    :param neighbour_cache: cache each sampled transition's neighbours among the rows indexed at the
        last full rebuild until the next one (exact; faster when the same rows are sampled again,
        at ``buffer_size × 1.5 n_neighbours`` int32 of memory; see ``benchmarks/results/knn.md``).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_neighbours: int = 16,
        metric_scale: np.ndarray | list[float] | None = None,
        big_rebuild: int = 16_384,
        small_rebuild: int = 256,
        neighbour_cache: bool = False,
    ):
        if not (isinstance(observation_space, spaces.Box) or is_discrete(observation_space)):
            raise TypeError(
                f"NeighbourReplayBuffer needs a Box, Discrete, MultiDiscrete or MultiBinary observation space, "
                f"got {observation_space}; use NeighbourDictReplayBuffer for Dict observations"
            )
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs,
            optimize_memory_usage,
            handle_timeout_termination,
        )
        self._init_neighbours(n_neighbours, metric_scale, big_rebuild, small_rebuild, neighbour_cache)

    def _key_parts(self) -> list[spaces.Space]:
        return [self.observation_space]

    def _zero_copy_keys(self) -> np.ndarray | None:
        """The observation array itself as keys, when it already is float32 rows (no copy)."""
        if self.observations.dtype != np.float32 or self.metric_scale is not None or self._match is not None:
            return None
        if self.reduced_keys:  # the keys are a reduction of the observations, not the observations
            return None
        view = self.observations.reshape(self.n_slots, self.key_dim)
        return view if np.shares_memory(view, self.observations) else None

    def _flat_observations(self, slots: np.ndarray, dtype: type = np.float64) -> np.ndarray:
        rows, envs = np.divmod(slots, self.n_envs)
        return self._keyed(features(self.observation_space, self.observations[rows, envs], dtype))

    def _flatten_query(self, observations: np.ndarray) -> np.ndarray:
        array = self._check_query_array("observations", observations, self.obs_shape)
        return self._keyed(features(self.observation_space, array))

    def _vecnormalize_scale(self, env: VecNormalize) -> np.ndarray:
        return 1.0 / np.sqrt(np.asarray(env.obs_rms.var, dtype=np.float64).reshape(-1) + env.epsilon)

    def _normalises_images(self, env: VecNormalize) -> bool:
        """Whether ``env`` rescales image entries (their keys are reduced: a per-pixel scale has no place)."""
        return bool(getattr(self, "_has_images", False))

    def _observations_at(self, rows, envs, env, shape) -> th.Tensor:
        obs = self._normalize_obs(self.observations[rows, envs], env)
        return self.to_torch(obs.reshape(*shape, *self.obs_shape))

    def _next_observations_at(self, rows, envs, env, shape) -> th.Tensor:
        if self.optimize_memory_usage:
            obs = self.observations[(rows + 1) % self.buffer_size, envs]
        else:
            obs = self.next_observations[rows, envs]
        return self.to_torch(self._normalize_obs(obs, env).reshape(*shape, *self.obs_shape))

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        row = self.pos
        self._before_add()
        self._store_costs(infos)
        super().add(obs, next_obs, action, reward, done, infos)
        self._after_add(row)


class DictObservations:
    """Observation access of the Dict buffers: distances on the concatenation of the flattened entries
    named by :meth:`_distance_keys` (all of them, sorted, unless a subclass says otherwise)."""

    observations: dict[str, np.ndarray]
    next_observations: dict[str, np.ndarray]
    obs_shape: dict[str, tuple[int, ...]]
    observation_space: spaces.Dict
    n_envs: int

    def _distance_keys(self) -> list[str]:
        return sorted(self.obs_shape)

    def _key_parts(self) -> list[spaces.Space]:
        return [self.observation_space[key] for key in self._distance_keys()]

    def _zero_copy_keys(self) -> None:
        return None  # entries live in separate arrays: keys are always a concatenated copy

    def _flat_observations(self, slots: np.ndarray, dtype: type = np.float64) -> np.ndarray:
        rows, envs = np.divmod(slots, self.n_envs)
        parts = [
            features(self.observation_space[key], self.observations[key][rows, envs], dtype)
            for key in self._distance_keys()
        ]
        return self._keyed(np.concatenate(parts, axis=1))

    def _flatten_query(self, observations: dict[str, np.ndarray]) -> np.ndarray:
        if not isinstance(observations, dict) or set(observations) != set(self.obs_shape):
            got = sorted(observations) if isinstance(observations, dict) else type(observations).__name__
            raise ValueError(f"observations must be a dict with keys {sorted(self.obs_shape)}, got {got}")
        arrays = {
            key: self._check_query_array(f"observations[{key!r}]", observations[key], self.obs_shape[key])
            for key in sorted(self.obs_shape)
        }
        if len({len(a) for a in arrays.values()}) != 1:
            raise ValueError("all observation entries must have the same batch size")
        parts = [features(self.observation_space[key], arrays[key]) for key in self._distance_keys()]
        return self._keyed(np.concatenate(parts, axis=1))

    def _normalises_images(self, env: VecNormalize) -> bool:
        normalised = set(env.norm_obs_keys or [])
        return any(is_image(self.observation_space[key]) for key in self._distance_keys() if key in normalised)

    def _vecnormalize_scale(self, env: VecNormalize) -> np.ndarray:
        parts = []
        for key in self._distance_keys():
            size = feature_size(self.observation_space[key])
            if key in (env.norm_obs_keys or []):
                parts.append(
                    1.0 / np.sqrt(np.asarray(env.obs_rms[key].var, dtype=np.float64).reshape(-1) + env.epsilon)
                )
            else:
                parts.append(np.ones(size))
        return np.concatenate(parts)

    def _observations_at(self, rows, envs, env, shape) -> dict[str, th.Tensor]:
        obs = self._normalize_obs({key: o[rows, envs] for key, o in self.observations.items()}, env)
        return {key: self.to_torch(v.reshape(*shape, *self.obs_shape[key])) for key, v in obs.items()}

    def _next_observations_at(self, rows, envs, env, shape) -> dict[str, th.Tensor]:
        obs = self._normalize_obs({key: o[rows, envs] for key, o in self.next_observations.items()}, env)
        return {key: self.to_torch(v.reshape(*shape, *self.obs_shape[key])) for key, v in obs.items()}


class NeighbourDictReplayBuffer(DictObservations, NeighbourSearch, DictReplayBuffer):
    """The Dict-observation variant of :class:`NeighbourReplayBuffer` (a ``DictReplayBuffer``).

    Distances use the concatenation of the flattened observation entries in sorted key order;
    ``VecNormalize`` scales only its ``norm_obs_keys``. Same parameters as :class:`NeighbourReplayBuffer`
    (``optimize_memory_usage`` is not supported, as in SB3's ``DictReplayBuffer``).
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        n_neighbours: int = 16,
        metric_scale: np.ndarray | list[float] | None = None,
        big_rebuild: int = 16_384,
        small_rebuild: int = 256,
        neighbour_cache: bool = False,
    ):
        if not isinstance(observation_space, spaces.Dict):
            raise TypeError(f"NeighbourDictReplayBuffer needs a Dict observation space, got {observation_space}")
        if optimize_memory_usage:
            raise ValueError("optimize_memory_usage is not supported with Dict observations (as in SB3)")
        super().__init__(
            buffer_size, observation_space, action_space, device, n_envs, False, handle_timeout_termination
        )
        self._init_neighbours(n_neighbours, metric_scale, big_rebuild, small_rebuild, neighbour_cache)

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        row = self.pos
        self._store_costs(infos)
        super().add(obs, next_obs, action, reward, done, infos)
        self._after_add(row)
