"""What cost-aware learners share: replay buffers that keep each transition's cost, the Lagrange
multiplier, the cost critics' loss and the mean cost of recent training episodes.

The cost of a transition is ``info["cost"]`` of the step that produced it (every :mod:`lipsafe.envs`
environment reports one; a missing key counts 0). It is stored next to the reward, never mixed into it.
"""

from __future__ import annotations

from collections import deque
from typing import Any, NamedTuple

import numpy as np
import torch as th
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn
from torch.nn import functional as F

from lipsafe.validation import check_number


def costs_of(infos: list[dict[str, Any]]) -> np.ndarray:
    """``info["cost"]`` of each environment's step (0 where an environment reports none)."""
    return np.array([float(info.get("cost", 0.0)) for info in infos], dtype=np.float32)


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
    """Keeps ``costs[row, env]`` beside a replay buffer's rewards (mixed into SB3 buffer classes)."""

    buffer_size: int
    n_envs: int
    pos: int

    def _init_costs(self) -> None:
        self.costs = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if "costs" not in state:  # a buffer pickled before costs were stored: they count 0
            self._init_costs()

    def _store_costs(self, infos: list[dict[str, Any]]) -> None:
        """Called before the parent's ``add``, while ``pos`` is the row being written."""
        self.costs[self.pos] = costs_of(infos)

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


class Lagrange(nn.Module):
    """A Lagrange multiplier ``λ ≥ 0`` with OmniSafe's update (``omnisafe.common.lagrange.Lagrange``).

    One update is one step of ``optimizer`` (Adam by default) on ``−λ (J_c − cost_limit)``, then
    ``λ`` is clamped to ``[0, upper_bound]``: ``λ`` rises while the mean episode cost ``J_c`` exceeds
    the limit and falls toward 0 while it stays below.

    :param cost_limit: the per-episode cost budget ``d``.
    :param initial_value: ``λ`` at the start (OmniSafe: ``lagrangian_multiplier_init``, at least 1e-5).
    :param learning_rate: the step size of λ's optimizer (OmniSafe: ``lambda_lr``).
    :param optimizer_class: a ``torch.optim`` optimizer class (OmniSafe: ``lambda_optimizer``).
    :param upper_bound: largest allowed ``λ`` (``None``: unbounded).
    """

    def __init__(
        self,
        cost_limit: float,
        initial_value: float = 0.001,
        learning_rate: float = 0.0035,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        upper_bound: float | None = None,
    ):
        super().__init__()
        check_number("cost_limit", cost_limit)
        check_number("initial_value", initial_value)
        check_number("lambda_lr", learning_rate, strict=True)
        check_number("lagrangian_upper_bound", upper_bound, strict=True, allow_none=True)
        self.cost_limit = float(cost_limit)
        self.upper_bound = upper_bound
        self.multiplier = nn.Parameter(th.tensor(max(float(initial_value), 1e-5)))
        self.optimizer = optimizer_class([self.multiplier], lr=learning_rate)

    @property
    def value(self) -> float:
        return float(self.multiplier.detach().clamp(min=0.0))

    def update(self, mean_episode_cost: float) -> float:
        """One step on ``−λ (J_c − cost_limit)``; returns the new ``λ``."""
        self.optimizer.zero_grad()
        loss = -self.multiplier * (float(mean_episode_cost) - self.cost_limit)
        loss.backward()
        self.optimizer.step()
        with th.no_grad():
            self.multiplier.clamp_(0.0, self.upper_bound)
        return self.value


class EpisodeCosts:
    """Sums ``info["cost"]`` per environment and keeps the totals of the last ``window`` episodes."""

    def __init__(self, n_envs: int, window: int = 100):
        self.running = np.zeros(n_envs)
        self.finished: deque[float] = deque(maxlen=window)

    def add(self, infos: list[dict[str, Any]], dones: np.ndarray) -> None:
        self.running += costs_of(infos)
        for index in np.flatnonzero(dones):
            self.finished.append(float(self.running[index]))
            self.running[index] = 0.0

    def mean(self) -> float | None:
        """Mean cost of the recent finished episodes (``None`` before the first one ends)."""
        return float(np.mean(self.finished)) if self.finished else None


def build_cost_critics(policy: Any, lr_schedule: Any) -> None:
    """Give a TD3-style ``policy`` twin cost critics: ``cost_critic`` (with its own optimizer, as the
    reward critics') and ``cost_critic_target``, from the policy's own ``make_critic`` and never sharing a
    features extractor (the cost and reward signals should not fight over one representation)."""
    policy.cost_critic = policy.make_critic(features_extractor=None)
    policy.cost_critic_target = policy.make_critic(features_extractor=None)
    policy.cost_critic_target.load_state_dict(policy.cost_critic.state_dict())
    policy.cost_critic.optimizer = policy.optimizer_class(
        policy.cost_critic.parameters(), lr=lr_schedule(1), **policy.optimizer_kwargs
    )
    policy.cost_critic_target.set_training_mode(False)


def cost_critic_loss(
    current_costs: tuple[th.Tensor, ...],
    costs: th.Tensor,
    dones: th.Tensor,
    next_cost_values: tuple[th.Tensor, ...],
    cost_gamma: float,
) -> th.Tensor:
    """Twin cost critics regressed on the pessimistic target ``c + γ_c (1 − d) max_k Q'_c,k(s', ã')``.

    The cost side takes the *larger* target critic (TD3's min, mirrored: over-estimating a cost is the
    safe error). ``next_cost_values`` are the target critics at the smoothed next action.
    """
    with th.no_grad():
        next_cost = th.max(th.cat(next_cost_values, dim=1), dim=1, keepdim=True).values
        target = costs + (1.0 - dones) * cost_gamma * next_cost
    return sum(F.mse_loss(current, target) for current in current_costs)
