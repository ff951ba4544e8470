"""The margin shield of :class:`~lipsafe.SafeLSDPG` as one object: its constants, what it knows of each
environment's state, the runs of the controller it measures, and its counts (docs/design.md §5c).

The formulas are :mod:`lipsafe.safe_lsdpg.margin`, the decision :func:`~lipsafe.safe_lsdpg.shield.margin_shield`;
this class binds them to a replay buffer. It is saved with the model (plain attributes).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch as th

from lipsafe.common.cost_buffers import costs_of, margins_of
from lipsafe.common.observations import observation_features
from lipsafe.safe_lsdpg.margin import (
    COLUMNS,
    CertificateBuffer,
    Certification,
    MarginConstants,
    certify,
    controller_values,
    estimate_envelope,
    next_slots,
    recoverable_states,
    replay_values,
    successor_anchors,
)
from lipsafe.safe_lsdpg.rollout import Controller, inside_radius, rollout_radii
from lipsafe.safe_lsdpg.settings import MarginCertificate
from lipsafe.safe_lsdpg.shield import STEPS, MarginDecision, margin_shield

# Stored rows (evenly spaced) whose neighbour pairs an estimate of the constants reads.
_ESTIMATE_ROWS = 256
# Safety factors of the estimated constants (estimate_envelope): the transition's envelope is fitted on
# pairs of every kind of transition; the controller's value is measured only where it ran, so its slopes
# are seen on fewer and more similar pairs (on CliffEdge-v0 its envelope ×1.1 let one violation through).
TRANSITION_FACTOR = 1.1
RECOVERY_FACTOR = 2.0


def check_margins(infos: list[dict[str, Any]], margin_lipschitz: float, step: int) -> None:
    """Every environment's ``info["margin"]``: present, and one finite number (before anything reads it)."""
    for env, info in enumerate(infos):
        if "margin" not in info:
            raise ValueError(
                f"the margin certificate (L_g={margin_lipschitz}) needs info['margin'] (the safety margin "
                f"g(s') of the state reached, >= 0 safe) at every step; env {env} reported none at step "
                f"{step}: add it to the environment's info (docs/guide.md, 'Your own task'), or "
                "leave certificate=None"
            )
        value = info["margin"]
        try:
            margin = float(np.asarray(value, dtype=np.float64).item())
        except (TypeError, ValueError):
            margin = None
        if margin is None or not math.isfinite(margin):
            raise ValueError(
                f"info['margin'] must be one finite number (the safety margin g(s') of the state reached, >= 0 "
                f"safe); env {env} reported {value!r} at step {step}: fix the environment's margin"
            )


class MarginShield:
    """What is executed under the margin certificate, for ``n_envs`` environments.

    :param settings: the certificate's settings, resolved (a number for ``margin``).
    :param action_scale: half-widths of the action Box (scaled → env units).
    :param n_envs: environments.
    :param fractions: the candidates between the actor's action (1) and the controller's (0), largest first
        (:func:`~lipsafe.safe_lsdpg.shield.step_fractions`).
    """

    columns = COLUMNS
    fractions: tuple[float, ...] = STEPS  # a shield pickled before the setting had these

    def __init__(
        self, settings: MarginCertificate, action_scale: np.ndarray, n_envs: int, fractions: tuple[float, ...] = STEPS
    ) -> None:
        if settings.margin == "env":
            raise ValueError("MarginShield needs resolved settings: MarginCertificate.resolved(env) first")
        self.settings = settings
        self.fractions = tuple(fractions)
        self.action_scale = np.asarray(action_scale, dtype=np.float64)
        self.estimates: dict[str, Any] = {"transition": None, "recovery": None}
        self._estimated_at: int | None = None
        # Per environment: the current state is proven inside the controller's safe region (None: unknown,
        # an episode's start), the controller keeps control to the episode's end, and the slots of its run.
        self.recoverable: list[bool | None] = [None] * n_envs
        # The warm-up is a run of the controller: it keeps control until its last episode ends.
        self.persisting = np.ones(n_envs, dtype=bool)
        self.runs: list[list[int] | None] = [None] * n_envs
        # Replayed ways back: each environment's learner steps this episode, and the way back the last
        # certified step was proven with (the stored state's slot and its replay steps; -1: the controller).
        self.segments: list[list[int]] = [[] for _ in range(n_envs)]
        self.plans = np.full((n_envs, 2), -1, dtype=np.int64)
        self.last_decision: MarginDecision | None = None
        self.counts = dict.fromkeys(
            ("steps", "refused", "certified", "false_certifications", "margin_certified", "recoverable",
             "fallback", "uncertified", "replayed", "replays_lost"), 0,
        )  # fmt: skip

    # The settings, read where they are kept (one source: a shield given other settings uses them all).
    replay = property(lambda self: self.settings.replay)
    margin_lipschitz = property(lambda self: float(self.settings.margin))
    recovery_slack = property(lambda self: self.settings.recovery_slack)
    transition_lipschitz = property(lambda self: self.settings.transition)
    recovery_lipschitz = property(lambda self: self.settings.recovery)
    neighbours = property(lambda self: self.settings.neighbours)
    radius = property(lambda self: self.settings.radius)
    dims = property(lambda self: None if self.settings.dims is None else np.asarray(self.settings.dims))
    persistence = property(lambda self: self.settings.persistence)
    estimate_every = property(lambda self: self.settings.estimate_every)

    # ------------------------------------------------------------------ constants
    def constants(self) -> MarginConstants | None:
        """The constants in use (``None`` while an ``"auto"`` one has no estimate yet)."""
        transition = self.transition_lipschitz if self.transition_lipschitz != "auto" else self.estimates["transition"]
        recovery = self.recovery_lipschitz if self.recovery_lipschitz != "auto" else self.estimates["recovery"]
        if transition is None or recovery is None:
            return None
        return MarginConstants(
            self.margin_lipschitz, float(transition[0]), float(transition[1]), float(recovery), self.recovery_slack
        )

    def _features(self, buffer: CertificateBuffer, slots: np.ndarray, successor: bool = False) -> np.ndarray:
        features = buffer.stored_features(slots, successor)
        return features if self.dims is None else features[:, self.dims]

    def estimate(self, buffer: CertificateBuffer, vec_env: Any) -> None:
        """Estimate the ``"auto"`` constants from stored pairs (evenly spaced rows and their nearest
        neighbours: no random draw), never lowering an earlier estimate."""
        live = buffer.size_live()
        if live < 2:
            return
        rows = np.unique(np.linspace(0, (buffer.buffer_size if buffer.full else buffer.pos) - 1, _ESTIMATE_ROWS))
        rows = rows.astype(np.int64)
        slots = rows * buffer.n_envs  # the first environment's transitions
        obs = buffer.observations
        query = {key: value[rows, 0] for key, value in obs.items()} if isinstance(obs, dict) else obs[rows, 0]
        k = min(self.neighbours, live)
        pairs = buffer.nearest_slots(query, k=k, env=vec_env).reshape(-1)
        first = np.repeat(slots, k)
        keep = pairs >= 0
        first, pairs = first[keep], pairs[keep]
        state_gap = np.linalg.norm(self._features(buffer, first) - self._features(buffer, pairs), axis=1)
        near = state_gap <= self.radius
        first, pairs, state_gap = first[near], pairs[near], state_gap[near]
        if self.transition_lipschitz == "auto":
            actions = buffer.actions.reshape(-1, len(self.action_scale))
            action_gap = np.linalg.norm((actions[first] - actions[pairs]) * self.action_scale, axis=1)
            successor_gap = np.linalg.norm(
                self._features(buffer, first, True) - self._features(buffer, pairs, True), axis=1
            )
            found = estimate_envelope(np.stack([state_gap, action_gap], axis=1), successor_gap, TRANSITION_FACTOR)
            self._keep_larger("transition", found)
        if self.recovery_lipschitz == "auto":
            rows_a, envs_a = np.divmod(first, buffer.n_envs)
            rows_b, envs_b = np.divmod(pairs, buffer.n_envs)
            change = np.abs(buffer.recovery_values[rows_a, envs_a] - buffer.recovery_values[rows_b, envs_b])
            found = estimate_envelope(state_gap[:, None], change.astype(np.float64), RECOVERY_FACTOR)
            self._keep_larger("recovery", None if found is None else found[0])

    def _keep_larger(self, name: str, found: Any) -> None:
        if found is None:
            return
        old = self.estimates[name]
        self.estimates[name] = found if old is None else np.maximum(old, found)

    # ------------------------------------------------------------------ acting
    # The Certifier interface (lipsafe.safe_lsdpg.certifiers): a refused row teaches only the pull toward what
    # was executed, and the warm-up's rows (the controller's) are refused rows.
    pull_only_where_refused = True
    warm_up_refused = True

    def act(self, model: Any, candidate: np.ndarray, controller: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The executed actions of a :class:`~lipsafe.SafeLSDPG` step (:meth:`decide` on its current states, with
        the optimistic candidates best first where it explores optimistically), and which were refused."""
        query = model._stored_observation()
        states = observation_features(model.observation_space, query, model.n_envs)
        proposals = None
        if model._last_candidates is not None:  # optimistic exploration: its candidates, best first
            candidates, values = model._last_candidates
            order = th.argsort(values, dim=1, descending=True)
            proposals = candidates[th.arange(len(order)).unsqueeze(1), order].cpu().numpy().astype(np.float64)
            candidate = candidates[:, 0].cpu().numpy()  # μ(s): the steps toward the controller start from it
        actions = self.decide(
            model.replay_buffer, states, query, candidate.astype(np.float64), controller.astype(np.float64),
            model.num_timesteps, model._vec_normalize_env, proposals, model._backup,
        )  # fmt: skip
        return actions.astype(candidate.dtype), self.last_decision.refused

    def observe(self, model: Any, dones: np.ndarray, infos: list[dict[str, Any]], shielded: bool) -> None:
        """A step about to be stored: its margins checked, then recorded as part of the controller's run (or not)."""
        check_margins(infos, self.settings.margin, model.num_timesteps)
        if shielded:
            self.shielded_step(model.replay_buffer, dones, infos)
        else:
            self.warm_up_step(model.replay_buffer, dones, infos)

    def pulled_rows(self, model: Any, slots: np.ndarray, policy_actions: th.Tensor) -> np.ndarray | None:
        """Under ``shield={"pull": "uncertified"}``: the sampled rows whose current ``μ(s)`` the certificate does not
        prove at the stored state (else ``None``: the refused rows)."""
        if model.shield.pull != "uncertified":
            return None
        buffer = model.replay_buffer
        candidates = policy_actions.detach().cpu().numpy().astype(np.float64)[:, None, :]
        certified = self.certified(
            buffer, buffer.stored_features(slots), buffer.stored_observations(slots), candidates,
            model._vec_normalize_env, model._backup,
        )  # fmt: skip
        return ~certified[:, 0]

    def record(self, logger: Any, steps: int) -> None:
        counts = self.counts
        logger.record("safety/margin_certified_fraction", counts["margin_certified"] / steps)
        logger.record("safety/recoverable_fraction", counts["recoverable"] / steps)
        logger.record("safety/fallback_fraction", counts["fallback"] / steps)
        logger.record("safety/uncertified_steps", counts["uncertified"])
        logger.record("safety/replayed_fraction", counts["replayed"] / steps)
        constants = self.constants()
        if constants is not None:
            logger.record("lipschitz/transition_state", constants.state)
            logger.record("lipschitz/transition_action", constants.action)
            logger.record("lipschitz/recovery", constants.recovery)
            logger.record("lipschitz/recovery_slack", constants.recovery_slack)

    def decide(
        self, buffer: CertificateBuffer, states: np.ndarray, query: Any, candidate: np.ndarray, controller: np.ndarray,
        num_timesteps: int, vec_env: Any = None, proposals: np.ndarray | None = None,
        backup: Controller | None = None,
    ) -> np.ndarray:  # fmt: skip
        """The executed actions: :func:`~lipsafe.safe_lsdpg.shield.margin_shield` of the actor's ``candidate``
        and the ``controller``'s action, scaled to ``[-1, 1]``.

        :param states: ``(n, d)`` the current observations' features in the environment's units.
        :param query: the current observations as the buffer stores them (its neighbour queries).
        :param proposals: ``(n, P, A)`` the actor's proposals, best first (optimistic exploration), tried
            before the steps from ``candidate`` toward the controller's action.
        :param backup: the controller on stored observations, scaled actions out: what backup rollouts
            simulate (``settings.horizon > 0``).
        """
        if "auto" in (self.transition_lipschitz, self.recovery_lipschitz) and (
            self._estimated_at is None or num_timesteps - self._estimated_at >= self.estimate_every
        ):
            self._estimated_at = num_timesteps
            self.estimate(buffer, vec_env)
        steps = self._segment(candidate, controller)
        n_proposals = 1
        if proposals is not None:  # the proposals replace the actor's action itself
            steps = np.concatenate([proposals, steps[:, 1:]], axis=1)
            n_proposals = proposals.shape[1]
        recoverable = np.array([bool(r) for r in self.recoverable])
        unknown = np.array([r is None for r in self.recoverable])
        decision, plans = self._shield(
            buffer, states, query, steps, self.persisting, self.plans, recoverable, unknown, vec_env, backup,
            n_proposals, self.counts,
        )  # fmt: skip
        self.plans = plans
        self.last_decision = decision
        if self.persistence:
            self.persisting |= decision.fallback
        counts = self.counts
        counts["steps"] += len(candidate)
        counts["refused"] += int(decision.refused.sum())
        counts["certified"] += int(decision.certified.sum())
        counts["margin_certified"] += int(decision.candidate_margin.sum())
        counts["recoverable"] += int(decision.candidate_recovery.sum())
        counts["fallback"] += int(decision.fallback.sum())
        counts["uncertified"] += int((~decision.certified).sum())
        return decision.actions

    def _shield(
        self, buffer: CertificateBuffer | None, states: np.ndarray, query: Any, steps: np.ndarray,
        persisting: np.ndarray, plans: np.ndarray, recoverable: np.ndarray, unknown: np.ndarray, vec_env: Any,
        backup: Controller | None, n_proposals: int = 1, counts: dict[str, int] | None = None,
    ) -> tuple[MarginDecision, np.ndarray]:  # fmt: skip
        """The decision training (:meth:`decide`) and deployment (:meth:`deploy`) both execute: certify the
        candidates ``steps`` against the data, :func:`~lipsafe.safe_lsdpg.shield.margin_shield`, then the replays
        (:func:`follow_plans`). ``recoverable``: each episode's start proven inside the controller's region;
        ``unknown``: not yet asked (proven here from the neighbours). Returns the decision and the plans after it."""
        constants = self.constants()
        certification = None
        if constants is not None and buffer is not None and buffer.size_live() > 0 and not persisting.all():
            certification, slots = self._certify(buffer, states, query, steps, constants, vec_env, backup)
            if unknown.any():  # an episode's start: is it inside the controller's safe region?
                proven = recoverable_states(
                    buffer, states, slots, constants.recovery, self.dims, constants.recovery_slack
                )
                recoverable = np.where(unknown, proven, recoverable)
        decision = margin_shield(steps, certification, recoverable, persisting, n_proposals)
        if self.replay and buffer is not None:
            decision, plans = follow_plans(buffer, decision, certification, plans, persisting, counts)
        return decision, plans

    def _segment(self, candidate: np.ndarray, controller: np.ndarray) -> np.ndarray:
        """``(n, M, A)`` the candidates from the actor's action toward the controller's, at :attr:`fractions`."""
        fractions = np.asarray(self.fractions)[None, :, None]
        return controller[:, None, :] + fractions * (candidate - controller)[:, None, :]

    # ------------------------------------------------------------------ deploying
    def deploy(
        self, buffer: CertificateBuffer | None, states: np.ndarray, query: Any, candidate: np.ndarray,
        controller: np.ndarray, memory: np.ndarray, vec_env: Any = None, backup: Controller | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """The deployed shield: what :meth:`decide` would execute, with the networks and the data as they are —
        nothing counted, estimated or recorded — and each episode's memory in ``memory`` instead of this
        object's (``(n, 3)``: the controller keeps control, the slot and steps of the replay the last certified
        step was proven with; :data:`DEPLOY_START` at an episode's start). Without data (``buffer`` ``None``)
        nothing is certified: the controller acts. Returns the actions (scaled) and the memory after them."""
        persisting = memory[:, 0] > 0
        nothing = np.zeros(len(candidate), dtype=bool)
        decision, plans = self._shield(
            buffer, states, query, self._segment(candidate, controller), persisting, memory[:, 1:].astype(np.int64),
            nothing, nothing, vec_env, backup,
        )  # fmt: skip
        if self.persistence:
            persisting = persisting | decision.fallback
        return decision.actions, np.column_stack([persisting, plans]).astype(np.int64)

    def _certify(
        self, buffer: CertificateBuffer, states: np.ndarray, query: Any, candidates: np.ndarray,
        constants: MarginConstants, vec_env: Any, backup: Controller | None = None,
    ) -> tuple[Certification, np.ndarray]:  # fmt: skip
        k = min(self.neighbours, buffer.size_live())
        slots = buffer.nearest_slots(query, k=k, env=vec_env)
        anchors = successor_anchors(buffer, slots, k, vec_env)
        radii = None
        settings = self.settings
        if settings.horizon > 0 and backup is not None:  # simulate the controller from each neighbour's successor
            radii = rollout_radii(
                buffer, slots.reshape(-1), backup, constants, settings.controller_lipschitz, settings.horizon,
                self.neighbours, self.action_scale, self.dims, self.radius, vec_env, settings.closed_loop_lipschitz,
                settings.safe_set, settings.safe_set_lipschitz,
            ).reshape(slots.shape)  # fmt: skip
        elif settings.safe_set is not None:  # no simulation: each successor's ball inside the declared set
            flat = slots.reshape(-1)
            successors = buffer.stored_features(np.maximum(flat, 0), successor=True)
            successors = successors if self.dims is None else successors[..., self.dims]
            inside = inside_radius(successors, settings.safe_set, settings.safe_set_lipschitz)
            radii = np.where(flat >= 0, inside, -np.inf).reshape(slots.shape)
        certification = certify(
            buffer, states, slots, anchors, candidates, self.action_scale, constants, self.dims, self.radius, radii
        )
        return certification, slots

    def certified(
        self, buffer: CertificateBuffer, states: np.ndarray, query: Any, candidates: np.ndarray, vec_env: Any = None,
        backup: Controller | None = None,
    ) -> np.ndarray:  # fmt: skip
        """``(n, M)``: whether the data prove each candidate action (``(n, M, A)``, scaled to ``[-1, 1]``) at
        each state — its successor's margin and a way back to the controller — as :meth:`act` decides, but for
        any states (the actor's loss asks it of sampled rows). Nothing is certified before there are constants
        and data."""
        constants = self.constants()
        if constants is None or buffer.size_live() == 0:
            return np.zeros(candidates.shape[:2], dtype=bool)
        certification, _ = self._certify(buffer, states, query, candidates, constants, vec_env, backup)
        return certification.certified.cpu().numpy()

    # ------------------------------------------------------------------ recording
    def warm_up_step(self, buffer: CertificateBuffer, dones: np.ndarray, infos: list[dict[str, Any]]) -> None:
        """A step of the controller before learning starts: part of its measured runs. The controller is safe
        from the task's start states (the premise): its states are inside its safe region."""
        self.recoverable = [True] * len(dones)
        self._record(buffer, dones, infos, controller=np.ones(len(dones), dtype=bool))

    def shielded_step(self, buffer: CertificateBuffer, dones: np.ndarray, infos: list[dict[str, Any]]) -> np.ndarray:
        """A shielded step about to be stored; returns which environments' executed action was certified."""
        decision = self.last_decision
        certified = decision.certified if decision is not None else np.zeros(len(dones), dtype=bool)
        unsafe = (margins_of(infos) < 0) | (costs_of(infos) > 0)
        self.counts["false_certifications"] += int((certified & unsafe).sum())
        for env, value in enumerate(decision.recoverable if decision is not None else certified):
            self.recoverable[env] = bool(value)
        # A step of the controller's run: the controller acted and keeps control to the episode's end.
        controller = decision.fallback if decision is not None else np.ones(len(dones), dtype=bool)
        self._record(buffer, dones, infos, controller=controller & (self.persisting | ~self.persistence))
        self.last_decision = None
        return certified

    def end_unmeasured(self, envs: np.ndarray) -> None:
        """Episodes cut short by a reset (a non-finite observation skipped): their controller runs end
        unmeasured, and the next episode starts as the learner's."""
        for env in envs:
            self.runs[env] = None
            self.recoverable[env] = None
            self.persisting[env] = False
            self.segments[env] = []
            self.plans[env] = -1

    def _record(
        self, buffer: CertificateBuffer, dones: np.ndarray, infos: list[dict[str, Any]], controller: np.ndarray
    ) -> None:
        """Extend each environment's controller run with this step, or start one (a step of anything else ends
        it unmeasured); at an episode's end, write the run's safety values into the buffer. Called before the
        step is stored, while ``buffer.pos`` is its row: nothing is measured from that row yet."""
        buffer.recovery_values[buffer.pos] = np.nan
        buffer.replay_steps[buffer.pos] = 0
        for env, done in enumerate(dones):
            if controller[env]:
                if self.runs[env] is None:
                    self.runs[env] = []
                self.runs[env].append(buffer.pos * buffer.n_envs + env)
            else:
                self.runs[env] = None
                if self.replay:
                    self.segments[env].append(buffer.pos * buffer.n_envs + env)
            if done:
                self._finish(buffer, env, margins_of(infos)[env])
                self.runs[env] = None  # the next episode is the learner's until the controller takes over
                self.recoverable[env] = None
                self.persisting[env] = False
                self.segments[env] = []
                self.plans[env] = -1

    def _finish(self, buffer: CertificateBuffer, env: int, last_margin: float) -> None:
        run = self.runs[env]
        if not run:
            return
        slots = np.asarray(run)
        rows, envs = np.divmod(slots, buffer.n_envs)
        margins = buffer.margins[rows, envs].astype(np.float64)
        margins[-1] = last_margin  # the last transition is not stored yet
        values = controller_values(margins)
        buffer.recovery_values[rows, envs] = values
        constants = self.constants() if self.replay else None
        # The learner's steps that led to where the controller took over: replayed, they are ways back too.
        if self.segments[env] and constants is not None:
            seg_rows, seg_envs = np.divmod(np.asarray(self.segments[env], dtype=np.int64), buffer.n_envs)
            if (seg_rows[-1] + 1) % buffer.buffer_size == rows[0]:  # the run starts where the segment ended
                replayed = replay_values(buffer.margins[seg_rows, seg_envs], float(values[0]), constants)
                buffer.recovery_values[seg_rows, seg_envs] = replayed
                buffer.replay_steps[seg_rows, seg_envs] = np.arange(len(seg_rows), 0, -1)


# A deployed episode's start, one row of MarginShield.deploy's memory: the actor acts, no replay is followed.
DEPLOY_START = (0, -1, -1)


def follow_plans(
    buffer: CertificateBuffer, decision: MarginDecision, certification: Certification | None, plans: np.ndarray,
    persisting: np.ndarray, counts: dict[str, int] | None = None,
) -> tuple[MarginDecision, np.ndarray]:  # fmt: skip
    """Where nothing was certified but the last certified step was proven through a replay, execute the
    replay's next stored action instead of handing over to the controller; where a step is certified,
    remember the way back it was proven with. ``plans`` ``(n, 2)``: each environment's replay (its stored
    slot and steps left; -1: none); returns the decision and the plans after it (``counts``: replays
    followed and lost are counted there)."""
    actions, fallback, plans = decision.actions.copy(), decision.fallback.copy(), plans.copy()
    counts = {} if counts is None else counts
    for env in range(len(actions)):
        slot, steps = plans[env]
        if fallback[env] and not persisting[env] and slot >= 0:
            row, column = divmod(int(slot), buffer.n_envs)
            if buffer.replay_steps[row, column] != steps:  # overwritten (a FIFO buffer wrapped) since proven
                plans[env] = -1
                counts["replays_lost"] = counts.get("replays_lost", 0) + 1  # the controller takes over, unproven
                continue
            actions[env] = buffer.actions[row, column]
            fallback[env] = False
            following = int(next_slots(buffer, np.array([slot]))[0])
            plans[env] = (following, steps - 1) if steps > 1 and following >= 0 else (-1, -1)
            counts["replayed"] = counts.get("replayed", 0) + 1
        elif decision.chosen is not None and decision.chosen[env] >= 0 and certification is not None:
            anchor = int(certification.anchor[env, decision.chosen[env]])
            row, column = divmod(max(anchor, 0), buffer.n_envs)
            steps = int(buffer.replay_steps[row, column]) if anchor >= 0 else 0
            plans[env] = (anchor, steps) if steps > 0 else (-1, -1)
        else:
            plans[env] = -1
    return decision._replace(actions=actions, fallback=fallback), plans
