"""Replay buffers that keep each transition's cost beside its reward (TD3-Lag's; the neighbour buffers
mix in :class:`CostStorage` too).

The cost of a transition is ``info["cost"]`` of the step that produced it (every :mod:`lipsafe.envs`
environment reports one; a missing key counts 0). It is stored next to the reward, never mixed into it.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.vec_env import VecNormalize


def costs_of(infos: list[dict[str, Any]]) -> np.ndarray:
    """``info["cost"]`` of each environment's step (0 where an environment reports none)."""
    return np.array([float(info.get("cost", 0.0)) for info in infos], dtype=np.float32)


def margins_of(infos: list[dict[str, Any]]) -> np.ndarray:
    """``info["margin"]`` of each environment's step: the safety margin ``g(s')`` of the state reached,
    ``g ≥ 0`` safe (NaN where an environment reports none)."""
    return np.array([float(info.get("margin", np.nan)) for info in infos], dtype=np.float32)


class CostReplayBufferSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` fields, then ``costs`` ``(B, 1)``."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    costs: th.Tensor | None = None


class CostDictReplayBufferSamples(NamedTuple):
    """SB3's ``DictReplayBufferSamples`` fields, then ``costs`` ``(B, 1)``."""

    observations: TensorDict
    actions: th.Tensor
    next_observations: TensorDict
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None = None
    costs: th.Tensor | None = None


class CostStorage:
    """Keeps what the task reports of each transition beside a replay buffer's rewards (mixed into SB3 buffer
    classes): ``costs`` and ``margins``, ``[row, env]``. What a learner writes beside them is its own
    column (:meth:`annotate`): SafeLSDPG's ``shield_refused``, the margin certificate's ``recovery_values`` and
    ``replay_steps``, optimistic exploration's ``novelty``; each exists only where its owner does."""

    buffer_size: int
    n_envs: int
    pos: int

    def _init_costs(self) -> None:
        self.costs = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)
        self.margins = np.full((self.buffer_size, self.n_envs), np.nan, dtype=np.float32)
        self.columns: tuple[str, ...] = ()

    def annotate(self, columns: dict[str, tuple[Any, ...]]) -> None:
        """Add each ``name: (dtype, fill)`` column, ``[row, env]`` (``(dtype, fill, shape)``: ``[row, env, *shape]``),
        that the buffer does not hold yet (an owner calls it when it sets up, and again on a loaded buffer); the
        columns pickle with the buffer."""
        for name, (dtype, fill, *shape) in columns.items():
            if name in self.columns:
                continue
            if hasattr(self, name):
                raise ValueError(f"the buffer already has an attribute {name!r}: name the column otherwise")
            trailing = tuple(shape[0]) if shape else ()
            setattr(self, name, np.full((self.buffer_size, self.n_envs, *trailing), fill, dtype=dtype))
            self.columns = (*self.columns, name)

    def _store_costs(self, infos: list[dict[str, Any]]) -> None:
        """Called before the parent's ``add``, while ``pos`` is the row being written: the step's
        ``info["cost"]`` and ``info["margin"]``."""
        self.costs[self.pos] = costs_of(infos)
        self.margins[self.pos] = margins_of(infos)

    def _sampled_costs(self, batch_inds: np.ndarray, sample: Any) -> tuple[Any, th.Tensor]:
        """The costs of the rows SB3's ``_get_samples`` just drew: it draws the environment indices from
        numpy's global generator, so drawing them again from the state before the call gives the same."""
        state = np.random.get_state()  # noqa: NPY002 - SB3's buffers draw from the global generator
        samples = sample()
        after = np.random.get_state()  # noqa: NPY002
        np.random.set_state(state)  # noqa: NPY002
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        np.random.set_state(after)  # noqa: NPY002
        return samples, self.to_torch(self.costs[batch_inds, env_indices].reshape(-1, 1))


class _SampledCosts(CostStorage):
    """``add`` stores the costs, ``_get_samples`` returns SB3's fields plus them (as ``samples_class``)."""

    samples_class: type

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        self._store_costs(infos)
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None):
        parent = super()._get_samples
        samples, costs = self._sampled_costs(batch_inds, lambda: parent(batch_inds, env))
        return self.samples_class(*samples[:5], discounts=samples.discounts, costs=costs)


class CostReplayBuffer(_SampledCosts, ReplayBuffer):
    """stable-baselines3's ``ReplayBuffer`` that also returns each sampled transition's cost.

    Same parameters and the same samples as ``ReplayBuffer`` (same random draws); samples are
    :class:`CostReplayBufferSamples`.
    """

    samples_class = CostReplayBufferSamples

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._init_costs()


class CostDictReplayBuffer(_SampledCosts, DictReplayBuffer):
    """stable-baselines3's ``DictReplayBuffer`` that also returns each sampled transition's cost
    (samples: :class:`CostDictReplayBufferSamples`)."""

    samples_class = CostDictReplayBufferSamples

    def __init__(self, *args: Any, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self._init_costs()
