"""The Lagrange multiplier of every Lagrangian learner (TD3-Lag, the cost-aware LSDPG), and the episode
costs it is stepped on (docs/design.md §5b).

One multiplier surface for both learners, as OmniSafe keeps one ``Lagrange`` class: ``cost_limit`` and one
:class:`MultiplierSettings` (``multiplier=``, an object or a dict), built by :meth:`Lagrange.from_settings`.

``cost_limit`` means one thing everywhere: the budget of ``info["cost"]`` summed over one training
episode, undiscounted (OmniSafe's ``cost_limit``).
"""

from __future__ import annotations

import warnings
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch as th
from torch import nn

from lipsafe.common.cost_buffers import costs_of
from lipsafe.common.settings import DefaultsWhenNone
from lipsafe.common.validation import check_int, check_number


@dataclass(frozen=True)
class MultiplierSettings(DefaultsWhenNone):
    """The Lagrange multiplier's settings, one object for every Lagrangian learner (TD3-Lag, SafeLSDPG), as
    OmniSafe groups them in ``lagrange_cfgs``; accepted as a dict too (``multiplier={"lr": 0.01}``), so that a
    YAML entry nests them. Checked at construction, each error naming the field.

    :param initial_value: ``λ`` at the start (at least 1e-5, as OmniSafe's ``lagrangian_multiplier_init``).
    :param lr: the step size of ``λ``'s optimizer (OmniSafe's ``lambda_lr``).
    :param optimizer: the name of a ``torch.optim`` optimizer for ``λ`` (OmniSafe's ``lambda_optimizer``).
    :param upper_bound: the largest ``λ`` (``None``: unbounded).
    :param update_freq: environment steps between ``λ`` updates (``None``: one per ``train()`` call).
    :param window: finished training episodes whose mean cost ``J_c`` is compared with ``cost_limit``.
    """

    group: ClassVar[str] = "multiplier"
    initial_value: float = 0.001
    lr: float = 0.0035
    optimizer: str = "Adam"
    upper_bound: float | None = None
    update_freq: int | None = None
    window: int = 10

    def __post_init__(self) -> None:
        check_number("multiplier.initial_value", self.initial_value)
        check_number("multiplier.lr", self.lr, strict=True)
        if not (isinstance(self.optimizer, str) and isinstance(getattr(th.optim, self.optimizer, None), type)):
            raise ValueError(
                f"multiplier.optimizer must name a torch.optim optimizer (Adam...), got {self.optimizer!r}"
            )
        check_number("multiplier.upper_bound", self.upper_bound, strict=True, allow_none=True)
        check_int("multiplier.update_freq", self.update_freq, 1, allow_none=True)
        check_int("multiplier.window", self.window, 1)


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
    :param update_freq: environment steps between updates in :meth:`maybe_update` (``None``: every call).
        OmniSafe steps ``λ`` once per epoch of thousands of steps; the learners here call it once per
        ``train()``, so that ``λ`` reacts within short budgets.
    """

    def __init__(
        self,
        cost_limit: float,
        initial_value: float = 0.001,
        learning_rate: float = 0.0035,
        optimizer_class: type[th.optim.Optimizer] = th.optim.Adam,
        upper_bound: float | None = None,
        update_freq: int | None = None,
    ):
        super().__init__()
        check_number("cost_limit", cost_limit)
        check_number("initial_value", initial_value)
        check_number("learning_rate", learning_rate, strict=True)
        check_number("upper_bound", upper_bound, strict=True, allow_none=True)
        self.cost_limit = float(cost_limit)
        self.upper_bound = upper_bound
        self.update_freq = check_int("update_freq", update_freq, 1, allow_none=True)
        self.multiplier = nn.Parameter(th.tensor(max(float(initial_value), 1e-5)))
        self.optimizer = optimizer_class([self.multiplier], lr=learning_rate)
        self.last_update = 0  # the step of the last update: saved with λ (get_extra_state)

    @classmethod
    def from_settings(cls, cost_limit: float, settings: MultiplierSettings) -> Lagrange:
        """The multiplier of a learner's ``cost_limit`` and :class:`MultiplierSettings`."""
        return cls(
            cost_limit,
            settings.initial_value,
            settings.lr,
            getattr(th.optim, settings.optimizer),
            settings.upper_bound,
            settings.update_freq,
        )

    @property
    def value(self) -> float:
        return float(self.multiplier.detach().clamp(min=0.0))

    def get_extra_state(self) -> dict[str, int]:
        return {"last_update": self.last_update}

    def set_extra_state(self, state: dict[str, int]) -> None:
        self.last_update = int(state["last_update"])

    def _load_from_state_dict(self, state_dict, prefix, local_metadata, strict, missing_keys, *args) -> None:
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, *args)
        extra = prefix + "_extra_state"
        if extra in missing_keys:  # saved before the step of the last update travelled with λ
            missing_keys.remove(extra)

    def update(self, mean_episode_cost: float) -> float:
        """One step on ``−λ (J_c − cost_limit)``; returns the new ``λ``."""
        self.optimizer.zero_grad()
        loss = -self.multiplier * (float(mean_episode_cost) - self.cost_limit)
        loss.backward()
        self.optimizer.step()
        with th.no_grad():
            self.multiplier.clamp_(0.0, self.upper_bound)
        return self.value

    def maybe_update(self, mean_episode_cost: float | None, num_timesteps: int) -> bool:
        """:meth:`update` unless no episode has finished yet (``None``: nothing to compare with the
        budget) or fewer than ``update_freq`` steps passed since the last update; returns whether it stepped."""
        if mean_episode_cost is None:
            return False
        if self.update_freq is not None:
            if num_timesteps - self.last_update < self.update_freq:
                return False
            self.last_update = num_timesteps
        self.update(mean_episode_cost)
        return True


class EpisodeCosts:
    """Sums ``info["cost"]`` per environment and keeps the totals of the last ``window`` episodes."""

    reported = False  # whether any step carried info["cost"] (class defaults: older pickles lack them)
    _warned = False

    def __init__(self, n_envs: int, window: int = 100):
        self.running = np.zeros(n_envs)
        self.finished: deque[float] = deque(maxlen=window)

    def add(self, infos: list[dict[str, Any]], dones: np.ndarray) -> None:
        self.running += costs_of(infos)
        self.reported = self.reported or any("cost" in info for info in infos)
        if dones.any() and not self.reported and not self._warned:
            self._warned = True
            warnings.warn(
                "the first episode ended without any info['cost']: this task reports no cost, so the cost "
                "constraint sees 0 everywhere; report it from the environment (docs/guide.md, 'Your own task')",
                stacklevel=2,
            )
        for index in np.flatnonzero(dones):
            self.finished.append(float(self.running[index]))
            self.running[index] = 0.0

    def close(self, indices: np.ndarray) -> None:
        """Finish the running episodes of ``indices`` with what they counted so far (their last step was skipped)."""
        for index in indices:
            self.finished.append(float(self.running[index]))
            self.running[index] = 0.0

    def drop(self, indices: np.ndarray) -> None:
        """Forget the running episodes of ``indices`` (ended by a reset, not by the environment)."""
        self.running[indices] = 0.0

    def mean(self) -> float | None:
        """Mean cost of the recent finished episodes (``None`` before the first one ends)."""
        return float(np.mean(self.finished)) if self.finished else None
