"""The Lipschitz constants LSDPG uses: given by the user, certified from a network, or estimated online."""

from __future__ import annotations

from collections.abc import Callable
from functools import cached_property
from typing import Any, Literal

import torch as th

from lipsafe.common.validation import check_number

# Certified bounds need exact spectral norms (an SVD per layer): refreshed every this many updates.
CERTIFY_EVERY = 256
NAMES = ("reward", "delta", "q", "cost_q")


def check_constant(name: str, value: float | str, allow_auto: bool = True) -> float | str:
    """A finite number ``>= 0`` (or ``"auto"`` where allowed), with an error naming the argument."""
    if allow_auto and value == "auto":
        return value
    try:
        return check_number(name, value)
    except ValueError:
        hint = " or 'auto' (estimated online)" if allow_auto else ""
        raise ValueError(f"{name} must be a finite number >= 0{hint}, got {value!r}") from None


class LipschitzConstants:
    """``L_R`` (reward), ``L_Δs`` (displacement ``s' − s``), ``L_Q`` (critic) — and, for the cost-aware
    LSDPG, ``L_Qc`` (cost critic) — per unit of ``d_SA``.

    Each is given (a number) or ``"auto"``: then ``L_Q`` is the critic's certified bound when the
    critic is spectrally normalised, and otherwise the constant is an exponential moving average
    (rate ``ema``) of a high ``quantile`` of the ratios observed between neighbour pairs — an estimate,
    logged as such, ``0`` until the first pairs are seen. Certified network bounds are cached for
    :data:`CERTIFY_EVERY` updates.

    :param reward: ``L_R`` or ``"auto"``.
    :param delta: ``L_Δs`` or ``"auto"``.
    :param q: ``L_Q`` or ``"auto"``.
    :param cost_q: ``L_Qc`` of the cost critic or ``"auto"`` (the cost-aware LSDPG's shield).
    :param quantile: quantile of the observed ratios an online estimate tracks, in ``(0, 1]``.
    :param ema: rate of the moving average, in ``(0, 1]``.
    """

    def __init__(
        self,
        reward: float | Literal["auto"] = "auto",
        delta: float | Literal["auto"] = "auto",
        q: float | Literal["auto"] = "auto",
        quantile: float = 0.95,
        ema: float = 0.01,
        cost_q: float | Literal["auto"] = "auto",
    ):
        if not 0 < quantile <= 1 or not 0 < ema <= 1:
            raise ValueError(f"lipschitz.quantile and lipschitz.ema must be in (0, 1], got {quantile} and {ema}")
        values = zip(NAMES, (reward, delta, q, cost_q), strict=True)
        self.given = {name: check_constant(f"lipschitz.{name}", value) for name, value in values}
        self.quantile = float(quantile)
        self.ema = float(ema)
        self.estimates: dict[str, float | None] = dict.fromkeys(NAMES)
        self._certified: dict[str, tuple[int, float]] = {}  # network name -> (update computed at, bound)

    def __setstate__(self, state: dict[str, Any]) -> None:
        # The cached bounds travel with the model (a resumed run uses the bound the straight run used, until
        # it is stale), valid for the saved weights only: the first set_parameters after unpickling is
        # stable-baselines3's load of those weights; any later one forgets them (forget_certificates).
        self.__dict__.update(state)
        self._certified_for_saved_weights = True

    def forget_certificates(self, loading: bool = False) -> None:
        """New weights: recompute every certified bound at its next use. ``loading``: the weights are the
        saved ones that the unpickled cache belongs to, the first time only."""
        if loading and self.__dict__.pop("_certified_for_saved_weights", False):
            return
        self.__dict__.pop("_certified_for_saved_weights", None)
        self._certified = {}

    def give(self, name: str, value: float | Literal["auto"]) -> None:
        """Set constant ``name`` (``lipschitz_<name>``): a number, or ``"auto"``."""
        self.given[name] = check_constant(f"lipschitz.{name}", value)

    def update(self, name: str, ratios: th.Tensor) -> None:
        """Fold the observed ratios of constant ``name`` into its estimate."""
        if ratios.numel() == 0:
            return
        value = float(th.quantile(ratios.double(), self.quantile))
        old = self.estimates[name]
        self.estimates[name] = value if old is None else (1 - self.ema) * old + self.ema * value

    def certified(self, name: str, bound: Callable[[], float | None], n_updates: int) -> float | None:
        """The cached certified bound of network ``name`` (``bound()`` recomputes it when stale)."""
        stamp, value = self._certified.get(name, (None, 0.0))
        if stamp is None or n_updates - stamp >= CERTIFY_EVERY:
            value = bound()
            self._certified[name] = (n_updates, value)
        return value

    def value(self, name: str, certified: Callable[[], float | None] | None = None) -> float:
        """The constant in use: given, else ``certified()`` when there is a certificate, else the estimate."""
        given = self.given[name]
        if given != "auto":
            return float(given)
        value = None if certified is None else certified()
        if value is not None:  # None: the network has no certificate (an uncertifiable extractor)
            return value
        estimate = self.estimates[name]
        return 0.0 if estimate is None else estimate


class ConstantsSnapshot:
    """The Lipschitz constants of one update, passed as one object into the losses and interval functions.

    Each constant is resolved once, when first read (:class:`LipschitzConstants`' online estimates move
    only between updates; a certified bound is a cached SVD): ``resolve(name)`` gives ``L_R``, ``L_Δs``,
    ``L_Q``, ``L_C``, ``L_Qc`` by their names in :data:`NAMES`, ``policy_lipschitz()`` gives ``L_π``.
    """

    def __init__(self, resolve: Callable[[str], float], policy_lipschitz: Callable[[], float]) -> None:
        self._resolve = resolve
        self._policy_lipschitz = policy_lipschitz

    @cached_property
    def reward(self) -> float:
        """``L_R``."""
        return self._resolve("reward")

    @cached_property
    def delta(self) -> float:
        """``L_Δs`` of the displacement ``s' − s``."""
        return self._resolve("delta")

    @cached_property
    def q(self) -> float:
        """``L_Q`` of the critic."""
        return self._resolve("q")

    @cached_property
    def policy(self) -> float:
        """``L_π`` of the actor."""
        return self._policy_lipschitz()

    @property
    def value(self) -> float:
        """``L_V = L_Q (1 + L_π)``."""
        return self.q * (1.0 + self.policy)

    @cached_property
    def cost_q(self) -> float:
        """``L_Qc`` of the cost critic (the cost-aware LSDPG)."""
        return self._resolve("cost_q")
