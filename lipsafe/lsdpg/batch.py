"""One update's rows, by name (docs/design.md §5).

An LSDPG update sees three kinds of rows: the **real** transitions sampled from the buffer, the
**queried** ones among them (the first rows of the sample, whose neighbours were looked up), and the
**virtual** transitions built from those neighbours. The critic sees real and virtual rows in one
forward pass. :class:`Batch` names each part, so that no caller slices rows by position.
"""

from __future__ import annotations

from functools import cached_property
from typing import NamedTuple

import numpy as np
import torch as th

from lipsafe.common.buffers import NeighbourReplayBufferSamples, Neighbours
from lipsafe.lsdpg.intervals import (
    Observation,
    QueriedRows,
    VirtualTransitions,
    cat_obs,
    map_obs,
    virtual_transitions,
)


class CriticRows(NamedTuple):
    """The rows one critic pass sees: the real transitions, then the virtual ones (if any)."""

    observations: Observation
    actions: th.Tensor
    next_observations: Observation


class Batch:
    """The real, queried and virtual rows of one update.

    :param samples: what the buffer returned (neighbour fields for the first ``n_queries`` rows).
    :param n_queries: how many of the sampled rows were queried (``0``: no neighbour term this update).
    :param neighbour_radius: neighbours farther than this make no virtual transition.
    :param virtual: build the virtual transitions (the critic's interval term is on).
    """

    def __init__(
        self, samples: NeighbourReplayBufferSamples, n_queries: int, neighbour_radius: float, virtual: bool
    ) -> None:
        self.samples = samples
        self.size = samples.rewards.shape[0]
        self.n_queries = n_queries
        self.queried: QueriedRows | None = None
        if n_queries:
            self.queried = QueriedRows(
                observations=map_obs(lambda o: o[:n_queries], samples.observations),
                actions=samples.actions[:n_queries],
                next_observations=map_obs(lambda o: o[:n_queries], samples.next_observations),
                rewards=samples.rewards[:n_queries],
                costs=None if samples.costs is None else samples.costs[:n_queries],
                neighbours=Neighbours(*(getattr(samples, f"neighbour_{name}") for name in Neighbours._fields)),
            )
        self.virtual: VirtualTransitions | None = (
            virtual_transitions(self.queried, neighbour_radius) if virtual and self.queried is not None else None
        )
        self.critic = self._critic_rows()
        # What the targets computed from these rows, once per update (the reward and the cost critics share it):
        # the target actor's μ'(s') on the critic rows, and the cost-aware learner's executed next actions.
        self.target_actions: th.Tensor | None = None
        self.executed_next: tuple[np.ndarray, np.ndarray] | None = None

    def _critic_rows(self) -> CriticRows:
        real = self.samples
        if self.virtual is None:
            return CriticRows(real.observations, real.actions, real.next_observations)
        return CriticRows(
            cat_obs(real.observations, self.virtual.observations),
            th.cat([real.actions, self.virtual.actions]),
            cat_obs(real.next_observations, self.virtual.next_observations),
        )

    @cached_property
    def slots(self) -> np.ndarray:
        """The sampled rows' flat buffer slots on the host, read once per update (every column lookup shares it)."""
        return self.samples.indices.long().cpu().numpy()

    def real_part(self, values: th.Tensor) -> th.Tensor:
        """The real rows of a tensor computed on :attr:`critic` (all rows of one computed on the sample)."""
        return values[: self.size]

    def virtual_part(self, values: th.Tensor) -> th.Tensor:
        """The virtual rows of a tensor computed on :attr:`critic`."""
        return values[self.size :]

    def queried_part(self, values: th.Tensor) -> th.Tensor:
        """The queried rows of a tensor computed on the sample (or on :attr:`critic`)."""
        return values[: self.n_queries]
