"""LSDPG's groups of settings as typed objects, as stable-baselines3 groups ``policy_kwargs``: each checked
at construction and accepted as a dict of its fields too, so that a YAML entry nests them
(``neighbours: {k: 8}``, ``lipschitz: {delta: 1.0}``, ``exploration: {optimism: 0.5}``,
``initial_policy: {policy: module:controller, fit_steps: 500}``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, Literal

import numpy as np
from stable_baselines3.common.policies import BasePolicy

from lipsafe.common.controllers import check_controller, check_controller_bounds
from lipsafe.common.settings import DefaultsWhenNone, from_dict
from lipsafe.common.validation import check_int, check_number
from lipsafe.lsdpg.constants import check_constant
from lipsafe.lsdpg.intervals import IntervalMode

ControllerLike = Callable[[np.ndarray | dict[str, np.ndarray]], np.ndarray] | BasePolicy


@dataclass(frozen=True)
class NeighbourSettings(DefaultsWhenNone):
    """Which stored transitions an update reads near each sampled one, and how (docs/design.md §5).

    :param k: ``K``, neighbours looked up per queried transition.
    :param virtual_batch_size: virtual transitions per update: neighbours are looked up for
        ``ceil(virtual_batch_size / k)`` sampled transitions, bounding the extra cost (``0``: no lookups).
    :param update_freq: the neighbour terms (virtual transitions, proximal pull) enter every ``update_freq``-th
        gradient step (a multiple of ``policy_delay`` lets them ride on the actor's updates); the default pays
        their cost on a quarter of the steps (measured against 2 in docs/results.md).
    :param radius: virtual transitions and neighbour actions farther than this (``δ_ij``, normalised units)
        are not used.
    :param virtual_loss: ``"interval"``: penalise the critic only where ``Q(s_i, a_j)`` leaves the interval
        between the pessimistic and optimistic targets; ``"target"``: regress it on the ``interval_mode`` end
        (docs/design.md's literal form).
    :param interval_mode: ``"pessimistic"`` (lower-bound targets, safe choice of neighbour action) or
        ``"optimistic"`` (upper bounds: directed exploration).
    """

    group: ClassVar[str] = "neighbours"
    k: int = 4
    virtual_batch_size: int = 64
    update_freq: int = 4
    radius: float = math.inf
    virtual_loss: Literal["interval", "target"] = "interval"
    interval_mode: IntervalMode = "pessimistic"

    def __post_init__(self) -> None:
        check_int("neighbours.k", self.k, 1)
        check_int("neighbours.virtual_batch_size", self.virtual_batch_size, 0)
        check_int("neighbours.update_freq", self.update_freq, 1)
        radius = check_number("neighbours.radius", self.radius, strict=True, allow_inf=True)
        object.__setattr__(self, "radius", float(radius))
        if self.virtual_loss not in ("interval", "target"):
            raise ValueError(f"neighbours.virtual_loss must be 'interval' or 'target', got {self.virtual_loss!r}")
        if self.interval_mode not in ("pessimistic", "optimistic"):
            raise ValueError(
                f"neighbours.interval_mode must be 'pessimistic' or 'optimistic', got {self.interval_mode!r}"
            )


@dataclass(frozen=True)
class LipschitzSettings(DefaultsWhenNone):
    """The Lipschitz constants, per unit of ``d_SA``: each a number, or ``"auto"``: ``L_Q`` is then the
    critic's certified bound when it is spectrally normalised, and otherwise every constant is an
    exponential moving average (rate ``ema``) of a high ``quantile`` of the ratios observed between
    neighbour pairs — an estimate, not a proof (:class:`~lipsafe.lsdpg.constants.LipschitzConstants`).

    :param reward: ``L_R``, reward per unit of ``d_SA``.
    :param delta: ``L_Δs``, state change ``s' − s`` per unit of ``d_SA``.
    :param q: ``L_Q`` of the critic.
    :param cost_q: ``L_Qc`` of the cost critic (:class:`~lipsafe.SafeLSDPG`'s shield certifies nothing until
        there is one).
    :param quantile: quantile of the observed ratios an online estimate tracks, in ``(0, 1]``.
    :param ema: rate of the moving average of the online estimates, in ``(0, 1]``.
    """

    group: ClassVar[str] = "lipschitz"
    reward: float | Literal["auto"] = "auto"
    delta: float | Literal["auto"] = "auto"
    q: float | Literal["auto"] = "auto"
    cost_q: float | Literal["auto"] = "auto"
    quantile: float = 0.95
    ema: float = 0.01

    def __post_init__(self) -> None:
        for name in ("reward", "delta", "q", "cost_q"):
            object.__setattr__(self, name, check_constant(f"lipschitz.{name}", getattr(self, name)))
        for name in ("quantile", "ema"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value <= 1):
                raise ValueError(f"lipschitz.{name} must be in (0, 1], got {value!r}")
            object.__setattr__(self, name, float(value))


@dataclass(frozen=True)
class OptimisticExploration:
    """Optimistic exploration without a random draw (:mod:`lipsafe.lsdpg.exploration`, docs/design.md §5d):
    the executed action maximises ``Q̄ + β (|Q₁ − Q₂|/2 + L_Q · d_SA to the nearest executed pair)`` over
    ``μ(s)``, the step along the optimistic estimate's gradient (Optimistic Actor-Critic's shift, without its
    Gaussian draw), steps of ``±step`` along each action axis and the controller's action; the critics'
    targets add the novelty bonus ``β · min(d_i, 2)`` to the reward, so that the optimism propagates through
    bootstrapping. ``predict`` stays ``μ(s)``.

    :param optimism: ``β`` at the start of ``learn``.
    :param decay: the fraction of ``learn``'s steps over which ``β`` falls linearly to 0 (``0``: it stays).
    :param step: size of the shifted and axis candidates, in scaled action units.
    """

    optimism: float = 1.0
    decay: float = 1.0
    step: float = 0.3

    def __post_init__(self) -> None:
        object.__setattr__(self, "optimism", float(check_number("exploration.optimism", self.optimism)))
        object.__setattr__(self, "decay", float(check_number("exploration.decay", self.decay)))
        object.__setattr__(self, "step", float(check_number("exploration.step", self.step, strict=True)))

    @classmethod
    def coerce(cls, value: OptimisticExploration | dict[str, Any] | str | None) -> OptimisticExploration | None:
        """``value`` as settings: ``None`` or ``"actor"`` (``μ(s)`` is executed: deterministic policy gradient's
        own), ``"optimistic"`` (the defaults), itself, or a dict of its fields."""
        if value is None or value == "actor" or isinstance(value, cls):
            return None if value == "actor" else value
        if value == "optimistic":
            return cls()
        if not isinstance(value, dict):
            raise ValueError(
                f"exploration must be 'actor', 'optimistic', an OptimisticExploration or a dict of its fields, "
                f"got {value!r}"
            )
        return from_dict(cls, "exploration", value)


@dataclass(frozen=True)
class InitialPolicy:
    """A safe controller executed until ``learning_starts``, the actor then fitted to it by regression on the
    collected data before the first update.

    :param policy: a callable from a batch of observations (the env's own units, also under ``VecNormalize``)
        to actions in the env's units, or an SB3 policy/model with ``predict``.
    :param fit_steps: regression steps that fit the actor to it.
    :param bounds: what an action outside the action space gets: ``"clip"`` (clipped, with one warning) or
        ``"raise"`` (refused). Its shape and finiteness are always checked, on the first observation before
        anything is executed (:mod:`lipsafe.common.controllers`).
    """

    policy: ControllerLike
    fit_steps: int = 1000
    bounds: Literal["clip", "raise"] = "clip"

    def __post_init__(self) -> None:
        check_controller(self.policy)
        check_int("initial_policy.fit_steps", self.fit_steps, 0)
        check_controller_bounds(self.bounds)

    @classmethod
    def coerce(cls, value: InitialPolicy | dict[str, Any] | ControllerLike | None) -> InitialPolicy | None:
        """``value`` as settings: ``None`` (no controller), itself, a dict of its fields, or the controller
        itself (the defaults)."""
        if value is None or isinstance(value, cls):
            return value
        if isinstance(value, dict):
            return from_dict(cls, "initial_policy", value)
        return cls(value)
