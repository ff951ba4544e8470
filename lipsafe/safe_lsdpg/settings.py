"""The margin certificate's settings as one typed object (:class:`MarginCertificate`), as stable-baselines3
groups ``policy_kwargs`` and OmniSafe ``lagrange_cfgs``: checked at construction, accepted as a dict too, so
that a YAML entry nests them (``certificate: {margin: env, replay: true}``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any, Literal

import numpy as np

from lipsafe.common.settings import from_dict
from lipsafe.common.validation import check_int, check_number

# The settings a task can document (``env.unwrapped.lipschitz_constants`` and, for its documented
# controller, ``lipsafe.envs.CONTROLLER_CONSTANTS``), under the names they are documented with.
_DOCUMENTED = {
    "dims": "certificate_dims",
    "radius": "certificate_radius",
    "controller_lipschitz": "controller_lipschitz",
    "closed_loop_lipschitz": "closed_loop_lipschitz",
}


@dataclass(frozen=True)
class MarginCertificate:
    """The settings of :class:`~lipsafe.SafeLSDPG`'s margin certificate (docs/design.md §5c): an action is
    executed only where the data prove its successor's margin ``g(s') ≥ 0`` and a way back to the safe
    controller. The constants are in the observation's and the action's own units.

    :param margin: ``L_g``, the Lipschitz constant of the task's ``info["margin"]``; ``"env"``: the task's
        documented constants (``env.unwrapped.lipschitz_constants`` and, for its documented controller,
        ``lipsafe.envs.CONTROLLER_CONSTANTS``) for every field left at its default (:meth:`for_env`).
    :param transition: ``(L_s, L_a)`` with ``‖f(s, a) − f(s', a')‖ ≤ L_s ‖s − s'‖ + L_a ‖a − a'‖``; ``"auto"``:
        estimated from the data (the smallest envelope of observed pairs, ×1.1, re-estimated every
        ``estimate_every`` steps): an estimate, not a proof.
    :param recovery: ``L_V``, the slope of the controller's safety value ``V₀`` (the least margin along its
        run from a state), or ``"auto"``: estimated from the measured values (×2; an estimate, not a proof).
    :param recovery_slack: ``c_V`` with ``|V₀(x) − V₀(y)| ≤ c_V + L_V ‖x − y‖`` (margin units; 0: ``V₀`` is
        ``L_V``-Lipschitz). A closed loop amplifies small differences in its transients, so the slope between
        very near states can be several times the slope beyond a few hundredths of margin.
    :param dims: the flattened observation features the margin and the constants refer to (``None``: all),
        e.g. the coordinates that form a Markov state when others are not Lipschitz.
    :param neighbours: stored transitions near each state that the certificate reads.
    :param radius: stored states farther than this (certificate features) certify nothing: for constants
        that hold only between nearby states.
    :param persistence: once the shield falls back to the controller, it keeps control until the episode
        ends, so that its run measures ``V₀`` from where it took over (``False``: the actor is asked again).
    :param replay: the learner's own runs that the controller ended are ways back too: replay their executed
        actions up to where the controller took over, then the controller
        (:func:`~lipsafe.safe_lsdpg.margin.replay_values`). Needs given constants and ``persistence``.
    :param estimate_every: steps between estimates of ``"auto"`` constants.
    :param horizon: backup rollouts: the controller's steps simulated through the stored transitions from a
        candidate's successor until its tube enters a measured safe region (:mod:`lipsafe.safe_lsdpg.rollout`;
        ``0``: only the one-step way back). Needs given constants and ``controller_lipschitz``.
    :param controller_lipschitz: ``L_π``, ``‖π₀(x) − π₀(y)‖ ≤ L_π ‖x − y‖`` of the controller, in the
        certificate's features and the env's action units (the documented controllers' in
        ``lipsafe.envs.CONTROLLER_CONSTANTS`` where they are Lipschitz).
    :param closed_loop_lipschitz: ``L_cl``, ``‖f(x, π₀(x)) − f(y, π₀(y))‖ ≤ L_cl ‖x − y‖``, where known (at most
        ``L_s + L_a L_π``, often much less: a stabilising controller damps what the open loop amplifies).
    :param safe_set: a set the user declares for the controller, ``S = {x : h(x) ≥ 0}``: ``h`` a function of the
        certificate's features (``(n, d) → (n,)``) such that the controller never leaves ``S`` (invariant) and
        every state of ``S`` has margin ``≥ 0``. A successor ball, or a backup rollout's ball,
        inside ``S`` (``h(c) ≥ L_h r``) has a way back without a measured ``V₀``. ``"env"``: the task's documented
        set (``lipsafe.envs.CONTROLLER_CONSTANTS``). Nothing checks the declaration: it is a premise, as the
        constants are.
    :param safe_set_lipschitz: ``L_h``, the Lipschitz constant of ``h``.
    """

    margin: float | Literal["env"] = "env"
    transition: tuple[float, float] | Literal["auto"] = "auto"
    recovery: float | Literal["auto"] = "auto"
    recovery_slack: float = 0.0
    dims: tuple[int, ...] | None = None
    neighbours: int = 16
    radius: float = math.inf
    persistence: bool = True
    replay: bool = False
    estimate_every: int = 1000
    horizon: int = 0
    controller_lipschitz: float | None = None
    closed_loop_lipschitz: float | None = None
    safe_set: Callable[[np.ndarray], np.ndarray] | Literal["env"] | None = None
    safe_set_lipschitz: float | None = None

    def __post_init__(self) -> None:
        if self.margin != "env":
            object.__setattr__(self, "margin", check_number("certificate.margin", self.margin, strict=True))
        if self.transition != "auto":
            pair = self.transition
            if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
                raise ValueError(f"certificate.transition must be (L_s, L_a) or 'auto', got {pair!r}")
            object.__setattr__(self, "transition", (
                check_number("certificate.transition[0] (L_s)", pair[0]),
                check_number("certificate.transition[1] (L_a)", pair[1]),
            ))  # fmt: skip
        if self.recovery != "auto":
            object.__setattr__(self, "recovery", check_number("certificate.recovery", self.recovery))
        object.__setattr__(self, "recovery_slack", check_number("certificate.recovery_slack", self.recovery_slack))
        if self.dims is not None:
            dims = self.dims
            if not (isinstance(dims, (list, tuple)) and dims and all(
                isinstance(d, (int, np.integer)) and not isinstance(d, bool) and d >= 0 for d in dims
            )):  # fmt: skip
                raise ValueError(f"certificate.dims must be a non-empty list of feature indices, got {dims!r}")
            object.__setattr__(self, "dims", tuple(int(d) for d in dims))
        check_int("certificate.neighbours", self.neighbours, 1)
        radius = check_number("certificate.radius", self.radius, strict=True, allow_inf=True)
        object.__setattr__(self, "radius", radius)
        check_int("certificate.estimate_every", self.estimate_every, 1)
        check_int("certificate.horizon", self.horizon, 0)
        lipschitz = check_number("certificate.controller_lipschitz", self.controller_lipschitz, allow_none=True)
        object.__setattr__(self, "controller_lipschitz", lipschitz)
        closed = check_number("certificate.closed_loop_lipschitz", self.closed_loop_lipschitz, allow_none=True)
        object.__setattr__(self, "closed_loop_lipschitz", closed)
        estimated = "auto" in (self.transition, self.recovery)
        if self.horizon > 0 and self.margin != "env" and ((lipschitz is None and closed is None) or estimated):
            raise ValueError(
                "certificate.horizon > 0 rolls the controller forward through the data: give transition, recovery "
                "and controller_lipschitz (L_π of the controller), or margin: env on a task that documents them"
            )
        if not (self.safe_set is None or self.safe_set == "env" or callable(self.safe_set)):
            raise ValueError(f"certificate.safe_set must be a function h(features) -> (n,), 'env' or None, got "
                             f"{self.safe_set!r}")  # fmt: skip
        if callable(self.safe_set):
            lipschitz_h = check_number("certificate.safe_set_lipschitz", self.safe_set_lipschitz, strict=True)
            object.__setattr__(self, "safe_set_lipschitz", float(lipschitz_h))
        for name in ("persistence", "replay"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f"certificate.{name} must be true or false, got {getattr(self, name)!r}")
        if self.replay and ((estimated and self.margin != "env") or not self.persistence):
            raise ValueError(
                "certificate.replay writes replayed ways back with the constants they were proven with: give "
                "transition and recovery (or margin: env on a documented task) and keep persistence: true"
            )

    @classmethod
    def coerce(cls, value: MarginCertificate | dict[str, Any] | str | None) -> MarginCertificate | None:
        """``value`` as settings: itself, ``None`` (no margin certificate), ``"env"`` (the task's documented
        constants) or a dict of fields (an unknown one named, with the closest)."""
        if value is None or isinstance(value, cls):
            return value
        if value == "env":
            return cls()
        if not isinstance(value, dict):
            raise TypeError(
                f"certificate must be a MarginCertificate, a dict of its fields, 'env' or None, got {value!r}"
            )
        return from_dict(cls, "certificate", value)

    @classmethod
    def for_env(cls, env: Any, controller: Callable | None = None, **given: Any) -> MarginCertificate:
        """A task's documented certificate: its constants, and its documented controller's where
        ``controller`` is that controller (``None``: it is), with the fields in ``given`` as given.

        :param env: an environment id, an environment or a VecEnv.
        """
        return cls(**given).resolved(env, controller)

    def resolved(self, env: Any, controller: Callable | None = None) -> MarginCertificate:
        """These settings with ``margin="env"`` replaced by the task's documented constants, for every field
        left at its default (itself when ``margin`` is a number)."""
        if self.margin != "env":
            if self.safe_set == "env":
                raise ValueError(
                    "certificate safe_set 'env' reads the task's documented safe set, with margin 'env': give "
                    "margin: env, or safe_set as a function h(features) with safe_set_lipschitz"
                )
            return self
        constants = _documented(env, controller)
        if "margin" not in constants:
            raise ValueError(
                "certificate margin 'env' reads env.unwrapped.lipschitz_constants['margin'] (and the other "
                "certificate constants), which this environment does not document: give certificate="
                "{'margin': L_g, 'transition': (L_s, L_a)} yourself"
            )
        defaults = {f.name: f.default for f in fields(self)}
        update: dict[str, Any] = {"margin": float(constants["margin"])}
        if self.transition == "auto" and "transition" in constants:
            update["transition"] = (
                float(constants.get("certificate_transition", constants["transition"])),
                float(constants.get("certificate_action", constants.get("action"))),
            )
        if self.recovery == "auto" and "recovery" in constants:  # the envelope's two numbers are measured together
            update["recovery"] = float(constants["recovery"])
            if self.recovery_slack == 0.0:
                update["recovery_slack"] = float(constants.get("recovery_slack", 0.0))
        for name, key in _DOCUMENTED.items():
            if getattr(self, name) == defaults[name] and key in constants:
                update[name] = constants[key]
        if self.safe_set == "env":
            if "safe_set" not in constants:
                raise ValueError(
                    "certificate safe_set 'env': this task (or its controller) documents no safe set "
                    "(lipsafe.envs.CONTROLLER_CONSTANTS); give safe_set as a function h(features) with "
                    "safe_set_lipschitz"
                )
            update.update(safe_set=constants["safe_set"], safe_set_lipschitz=float(constants["safe_set_lipschitz"]))
        return replace(self, **update)


def _documented(env: Any, controller: Callable | None) -> dict[str, Any]:
    """The task's ``lipschitz_constants``, with its documented controller's where ``controller`` is it."""
    from lipsafe.envs import CONTROLLER_CONSTANTS, SAFE_CONTROLLERS

    if isinstance(env, str):
        import gymnasium as gym

        made = gym.make(env)
        try:
            constants, spec = getattr(made.unwrapped, "lipschitz_constants", None), made.spec
        finally:
            made.close()
    elif hasattr(env, "get_attr"):  # a VecEnv
        try:
            constants = env.get_attr("lipschitz_constants")[0]
        except AttributeError:  # an environment that documents none
            constants = None
        spec = env.get_attr("spec")[0]
    else:
        constants, spec = getattr(env.unwrapped, "lipschitz_constants", None), env.spec
    if not isinstance(constants, dict):
        return {}
    if spec is not None and (controller is None or SAFE_CONTROLLERS.get(spec.id) is controller):
        constants = {**constants, **CONTROLLER_CONSTANTS.get(spec.id, {})}
    return constants


@dataclass(frozen=True)
class ShieldSettings:
    """The settings of :class:`~lipsafe.SafeLSDPG`'s shield on every executed action after the warm-up.

    :param radius: executed neighbours farther than this (``d_SA``, normalised units) certify nothing; a state
        without one within it has bound ``+∞`` (only the fallback is executed). The cost critic's bound only.
    :param tolerance: how much more certified cost-to-go than the fallback's own bound a step may have where
        the episode's budget is spent. The cost critic's bound only.
    :param coef: weight of the actor's pull toward the executed action on rows where the shield refused ``μ(s)``
        (``0``: off).
    :param pull: which rows the pull (and the exclusion from the policy objective) applies to under the margin
        certificate: ``"refused"``, every row where ``μ(s)`` was not executed (the warm-up's and the controller's
        runs after a fallback included); ``"uncertified"``, rows where the actor's *current* action is not
        certified at the stored state, asked of the certificate at every update
        (:meth:`~lipsafe.safe_lsdpg.certificate.MarginShield.certified`): a trust region that grows with the
        controller's measured runs.
    :param target: the next action of the critics' targets: ``"actor"``, TD3's smoothed ``μ'(s')``; ``"executed"``,
        where the shield had handed control over, the action the shielded system executed next (the
        controller's, or a replay's), so that the critics learn the value of what is executed (SOOPER's
        objective: the learner's segment ends where the controller takes over, at the controller's value);
        ``"proposed"``, that, and the critics' action on each row is what the actor *proposed* there where it was
        asked (the shield's input, stored beside the executed action): the critics learn the value of the
        shielded system as a function of the proposal, so that a refused proposal is worth what the shield
        executed instead, not what the critic extrapolates. Both need the margin certificate with persistence.
    :param steps: under the margin certificate, the candidates from the actor's action toward the controller's:
        ``None``, the halvings ``1, ½, ¼, ⅛`` of the way, then the controller's; ``N``, the fractions ``k / N``
        (``k = N, …, 0``): the largest certified one is executed, the certified set's frontier along that
        segment found to ``1 / N``.
    """

    radius: float = 0.5
    tolerance: float = 0.0
    coef: float = 1.0
    pull: Literal["refused", "uncertified"] = "refused"
    target: Literal["actor", "executed", "proposed"] = "actor"
    steps: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "radius", float(check_number("shield.radius", self.radius, strict=True)))
        object.__setattr__(self, "tolerance", float(check_number("shield.tolerance", self.tolerance)))
        object.__setattr__(self, "coef", float(check_number("shield.coef", self.coef)))
        if self.pull == "unsafe":
            raise ValueError(
                "shield.pull 'unsafe' was removed, measured no better: its deployed actors left the certified set "
                "and paid 2.4-5.65 cost per episode (docs/design.md); use 'refused' or 'uncertified'"
            )
        if self.pull not in ("refused", "uncertified"):
            raise ValueError(f"shield.pull must be 'refused' or 'uncertified', got {self.pull!r}")
        if self.target not in ("actor", "executed", "proposed"):
            raise ValueError(f"shield.target must be 'actor', 'executed' or 'proposed', got {self.target!r}")
        if self.steps is not None:
            object.__setattr__(self, "steps", check_int("shield.steps", self.steps, 1))

    @classmethod
    def coerce(cls, value: ShieldSettings | dict[str, Any] | None) -> ShieldSettings:
        """``value`` as settings: the defaults for ``None`` (or ``True``), itself, or a dict of its fields."""
        if value is False:
            raise ValueError(
                "SafeLSDPG always shields (shield=False is the ablation SafeLSDPGAblation(ablation='no_shield') in "
                "benchmarks/ablations.py); for a Lagrangian learner without a shield use lipsafe.TD3Lag"
            )
        if value is True or value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if not isinstance(value, dict):
            raise TypeError(f"shield must be a ShieldSettings or a dict of its fields, got {value!r}")
        if "bound" in value:
            raise ValueError(
                "shield.bound was removed from SafeLSDPG: the Lipschitz bound is the shield; the plain cost-critic "
                "threshold is the ablation SafeLSDPGAblation(ablation='critic_threshold') in benchmarks/ablations.py"
            )
        return from_dict(cls, "shield", value)
