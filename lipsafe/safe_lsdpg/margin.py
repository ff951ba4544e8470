"""The margin certificate of :class:`~lipsafe.SafeLSDPG`: sound before the first violation, from measured
safety margins, Lipschitz constants and executed transitions (docs/design.md §5c).

A task reports ``info["margin"] = g(s')`` for the state reached, ``g ≥ 0`` safe. An action ``a`` at ``s``
is certified when the data prove two things about its unknown successor ``s' = f(s, a)``:

- **one step**: every stored transition ``j = (s_j, a_j, s'_j, g_j)`` near ``s`` bounds it,
  ``‖s' − s'_j‖ ≤ B_j = L_s ‖s − s_j‖ + L_a ‖a − a_j‖`` (the thesis's transfer of an executed transition,
  as a ball), so ``g(s') ≥ max_j [g_j − L_g B_j] ≥ 0`` (:func:`successor_radius`, :func:`margin_lower_bound`);
- **a way back to the safe controller**: the controller, run from ``s'``, keeps the margin. Its *safety
  value* ``V₀(x) = min_{k ≥ 1} g(x_k)`` along its own run from ``x`` is measured wherever it ran from a
  stored state to the end of that episode (:func:`controller_values`); with ``V₀`` ``L_V``-Lipschitz up to
  a slack ``c_V`` (``|V₀(x) − V₀(y)| ≤ c_V + L_V ‖x − y‖``; ``c_V = 0``: Lipschitz),
  ``V₀(s') ≥ max_x [V₀(x) − c_V − L_V ‖s' − x‖] ≥ 0`` over such states ``x``, with ``‖s' − x‖ ≤ B_j + ‖s'_j − x‖``
  (:func:`recovery_lower_bound`). SafeMDP's returnability (Turchetta et al. 2016) in a continuous state
  space, with the controller as the backup policy of model-predictive shielding (Bastani et al.).

The controller's action is then always a safe fallback: a state proven recoverable stays recoverable
under it. With the true constants, deterministic dynamics and ``V₀`` measured to an episode's end,
both statements are proofs; with estimated constants (:func:`estimate_envelope`) they hold as far as
the estimates do. Pure functions on tensors and the buffer's arrays; :class:`~lipsafe.SafeLSDPG`
supplies the constants.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import numpy as np
import torch as th

# The columns the margin certificate writes beside each stored transition (the buffer's ``annotate``): the
# controller's measured safety value, and the replayed steps behind a value that is a replay's.
COLUMNS: dict[str, tuple[type, Any]] = {"recovery_values": (np.float32, np.nan), "replay_steps": (np.int32, 0)}


class CertificateBuffer(Protocol):
    """What the margin certificate reads of a replay buffer (:class:`~lipsafe.NeighbourReplayBuffer` and its
    Dict and HER forms, annotated with :data:`COLUMNS`): ``[row, env]`` arrays and the neighbour search."""

    buffer_size: int
    n_envs: int
    pos: int
    full: bool
    optimize_memory_usage: bool
    observations: Any
    next_observations: Any
    actions: np.ndarray
    dones: np.ndarray
    margins: np.ndarray
    recovery_values: np.ndarray
    replay_steps: np.ndarray

    def size_live(self) -> int: ...

    def rows_written_since(self, rows: np.ndarray) -> np.ndarray: ...

    def stored_observations(self, slots: np.ndarray, successor: bool = False) -> Any: ...

    def stored_features(self, slots: np.ndarray, successor: bool = False) -> np.ndarray: ...

    def nearest_slots(self, observations: Any, k: int | None = None, env: Any = None) -> np.ndarray: ...


def successor_radius(
    state_gaps: th.Tensor, action_gaps: th.Tensor, lipschitz_state: float, lipschitz_action: float
) -> th.Tensor:
    """``B_j = L_s ‖s − s_j‖ + L_a ‖a − a_j‖``: how far the successor of ``(s, a)`` can be from ``s'_j``.

    :param state_gaps: ``(n, K)`` ``‖s − s_j‖`` in the certificate's observation units.
    :param action_gaps: ``(n, M, K)`` ``‖a − a_j‖`` of ``M`` candidate actions, in the env's action units.
    :return: ``(n, M, K)``.
    """
    return lipschitz_state * state_gaps.unsqueeze(1) + lipschitz_action * action_gaps


def margin_lower_bound(
    neighbour_margins: th.Tensor, radius: th.Tensor, margin_lipschitz: float, mask: th.Tensor
) -> th.Tensor:
    """``max_j [g_j − L_g B_j]`` over the usable neighbours (``−∞`` where none): a lower bound on the margin
    ``g(s')`` of each candidate's successor, ``(n, M)``.

    :param neighbour_margins: ``(n, K)`` ``g_j = g(s'_j)`` (NaN: not reported, never used).
    :param radius: ``(n, M, K)`` :func:`successor_radius`.
    :param mask: ``(n, K)`` which neighbours may be used.
    """
    bound = neighbour_margins.unsqueeze(1) - margin_lipschitz * radius
    usable = (mask & th.isfinite(neighbour_margins)).unsqueeze(1)
    return th.where(usable, bound, th.full_like(bound, -float("inf"))).max(dim=-1).values


def recovery_lower_bound(
    anchor_values: th.Tensor,
    anchor_gaps: th.Tensor,
    recovery_lipschitz: float,
    mask: th.Tensor,
    recovery_slack: float = 0.0,
) -> th.Tensor:
    """``max_x [V₀(x) − c_V − L_V d_x]``: a lower bound on the controller's safety value at each candidate's
    successor, ``(n, M)``, from states ``x`` where it was measured (``−∞`` where none is usable).

    :param anchor_values: ``(n, X)`` ``V₀(x)`` (NaN: not measured, never used).
    :param anchor_gaps: ``(n, M, X)`` upper bounds on ``‖s' − x‖``.
    :param mask: ``(n, X)`` which anchors may be used.
    :param recovery_slack: ``c_V`` of the envelope ``|V₀(x) − V₀(y)| ≤ c_V + L_V ‖x − y‖`` (0: Lipschitz).
    """
    return _anchor_bounds(anchor_values, anchor_gaps, recovery_lipschitz, mask, recovery_slack).max(dim=-1).values


def _anchor_bounds(
    anchor_values: th.Tensor, anchor_gaps: th.Tensor, recovery_lipschitz: float, mask: th.Tensor, recovery_slack: float
) -> th.Tensor:
    """``V₀(x) − c_V − L_V d_x`` of every anchor, ``(n, M, X)`` (``−∞`` where unusable)."""
    bound = anchor_values.unsqueeze(1) - recovery_slack - recovery_lipschitz * anchor_gaps
    usable = (mask & th.isfinite(anchor_values)).unsqueeze(1)
    return th.where(usable, bound, th.full_like(bound, -float("inf")))


def controller_values(margins: np.ndarray) -> np.ndarray:
    """``V₀`` along one run of the controller that lasted to its episode's end: for the run's ``t``-th state,
    the least margin its transitions ``t, t + 1, …`` reported (a backward running minimum)."""
    return np.minimum.accumulate(np.asarray(margins, dtype=np.float64)[::-1])[::-1]


def replay_values(
    margins: np.ndarray, takeover_value: float, constants: MarginConstants
) -> np.ndarray:
    """The way back through a replay, for the states of one learner segment that the controller ended.

    The segment's ``t``-th state ``x_t`` was followed by the executed actions ``a_t, …, a_{L−1}`` up to the
    state ``y = x_L`` where the controller took over and measured ``V₀(y)``. Replaying those actions from a
    state ``s'`` with ``‖s' − x_t‖ ≤ r`` keeps the ``i``-th state within ``L_s^i r`` of ``x_{t+i}`` (deterministic
    dynamics, one action sequence), so the replay keeps every margin ``≥ 0`` and hands the controller a
    state it recovers from when ``r ≤ ρ_t``:

        ``ρ_L = (V₀(y) − c_V) / L_V``,  ``ρ_t = min(g(x_{t+1}) / L_g, ρ_{t+1}) / L_s``

    (``g(x_{t+1})`` the margin transition ``t`` reported). Returned as the value ``c_V + L_V ρ_t`` that the
    controller's measured ``V₀`` takes in :func:`recovery_lower_bound`, whose test ``V − c_V − L_V r ≥ 0`` is
    then ``r ≤ ρ_t``: the thesis's transfer of an executed transition, extended over a whole executed run.

    :param margins: ``(L,)`` the margins the segment's transitions reported, ``g(x_1), …, g(x_L)``.
    :param takeover_value: ``V₀(y)``, measured by the controller's run from ``y``.
    """
    margins = np.asarray(margins, dtype=np.float64)
    radius = (takeover_value - constants.recovery_slack) / constants.recovery
    radii = np.empty(len(margins))
    for t in range(len(margins) - 1, -1, -1):
        radius = min(margins[t] / constants.margin, radius) / constants.state
        radii[t] = radius
    return constants.recovery_slack + constants.recovery * radii


def next_slots(buffer: CertificateBuffer, slots: np.ndarray) -> np.ndarray:
    """The slot of the transition that followed each of ``slots`` in its episode (``-1``: the episode
    ended there, the next step is not stored yet, or a step was skipped in between).

    The next row follows a transition when it was written after it, the transition was not the episode's
    last, and its observation is this transition's next observation.
    """
    slots = np.asarray(slots, dtype=np.int64).reshape(-1)
    rows, envs = np.divmod(np.maximum(slots, 0), buffer.n_envs)
    following = (rows + 1) % buffer.buffer_size
    ok = (slots >= 0) & (buffer.rows_written_since(rows) > 1) & (buffer.dones[rows, envs] == 0)
    ok &= _continues(buffer, rows, following, envs)
    return np.where(ok, following * buffer.n_envs + envs, -1)


def _continues(buffer: CertificateBuffer, rows: np.ndarray, next_rows: np.ndarray, envs: np.ndarray) -> np.ndarray:
    """Whether the observation stored at ``next_rows`` is the next observation stored at ``rows``."""
    if buffer.optimize_memory_usage:  # the next observation *is* the next row's observation
        return np.ones(rows.shape, dtype=bool)
    observations, successors = buffer.observations, buffer.next_observations
    if isinstance(observations, dict):
        return np.logical_and.reduce(
            [_rows_equal(observations[k][next_rows, envs], successors[k][rows, envs]) for k in observations]
        )
    return _rows_equal(observations[next_rows, envs], successors[rows, envs])


def _rows_equal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a == b).reshape(len(a), -1).all(axis=-1)


class MarginConstants(NamedTuple):
    """The constants of the margin certificate, in the environment's own units (docs/design.md §5c)."""

    margin: float  # L_g: |g(x) − g(y)| ≤ L_g ‖x − y‖
    state: float  # L_s: ‖f(s, a) − f(s', a')‖ ≤ L_s ‖s − s'‖ + L_a ‖a − a'‖
    action: float  # L_a
    recovery: float  # L_V: |V₀(x) − V₀(y)| ≤ c_V + L_V ‖x − y‖
    recovery_slack: float = 0.0  # c_V (0: V₀ is L_V-Lipschitz)


class Certification(NamedTuple):
    """What the data prove about ``M`` candidate actions at each of ``n`` states (:func:`certify`)."""

    margin: th.Tensor  # (n, M) lower bound on g(s')
    recovery: th.Tensor  # (n, M) lower bound on V₀(s'), the controller's safety value at s'
    anchor: np.ndarray | None = None  # (n, M) flat slot of the stored state x that proves it (-1: none)
    rollout: th.Tensor | None = None  # (n, M) max_j (ρ_j − B_j), ≥ 0: a backup rollout proves the way back

    @property
    def way_back(self) -> th.Tensor:
        """``(n, M)``: a way back to the controller is proven, measured (``recovery ≥ 0``) or simulated
        through the data (``rollout ≥ 0``, :mod:`lipsafe.safe_lsdpg.rollout`)."""
        measured = self.recovery >= 0
        return measured if self.rollout is None else measured | (self.rollout >= 0)

    @property
    def certified(self) -> th.Tensor:
        """``(n, M)``: the one-step margin and the way back are proven (both bounds ``≥ 0``)."""
        return (self.margin >= 0) & self.way_back


def certify(
    buffer: CertificateBuffer,
    states: np.ndarray,
    slots: np.ndarray,
    anchors: np.ndarray,
    candidates: np.ndarray,
    action_scale: np.ndarray,
    constants: MarginConstants,
    dims: np.ndarray | None = None,
    radius_limit: float = float("inf"),
    rollout_radii: np.ndarray | None = None,
) -> Certification:
    """The margin certificate of candidate actions, from the stored transitions at ``slots`` and the
    measured controller values near their successors.

    :param buffer: the replay buffer (``margins``, ``recovery_values``, ``actions``, ``stored_features``).
    :param states: ``(n, d)`` the current states' features in the environment's units.
    :param slots: ``(n, K)`` flat slots of stored transitions near each state (``-1``: none).
    :param anchors: ``(n, X)`` flat slots of stored states near the successor of each state's nearest
        neighbour, candidates for ``x`` (``-1``: none); the neighbours' own next states are added.
    :param candidates: ``(n, M, A)`` candidate actions, scaled to ``[-1, 1]`` as the buffer stores them.
    :param action_scale: ``(A,)`` half-widths of the action Box (scaled → env units).
    :param dims: the observation features the constants refer to (``None``: all).
    :param radius_limit: stored states farther than this from the state certify nothing (constants that
        hold only between nearby states).
    :param rollout_radii: ``(n, K)`` ``ρ_j`` of each neighbour's successor (:func:`~lipsafe.safe_lsdpg.rollout.
        rollout_radii`; ``None``: no rollouts): a candidate whose ball ``B(s'_j, B_j)`` has ``B_j ≤ ρ_j`` has a
        way back.
    """
    n, k = slots.shape
    flat = slots.reshape(-1)
    mask = flat >= 0
    select = (lambda x: x) if dims is None else (lambda x: x[:, dims])
    stored = select(buffer.stored_features(np.maximum(flat, 0))).reshape(n, k, -1)
    successors = select(buffer.stored_features(np.maximum(flat, 0), successor=True)).reshape(n, k, -1)
    states = select(states)
    state_gaps = np.linalg.norm(stored - states[:, None, :], axis=-1)
    mask = mask.reshape(n, k) & (state_gaps <= radius_limit)
    stored_actions = buffer.actions.reshape(buffer.buffer_size * buffer.n_envs, -1)
    neighbour_actions = stored_actions[np.maximum(flat, 0)].reshape(n, 1, k, -1)
    action_gaps = np.linalg.norm((candidates[:, :, None, :] - neighbour_actions) * action_scale, axis=-1)
    radius = successor_radius(th.as_tensor(state_gaps), th.as_tensor(action_gaps), constants.state, constants.action)
    margins = th.as_tensor(np.where(mask, _at(buffer.margins, flat, buffer.n_envs).reshape(n, k), np.nan))
    mask_t = th.as_tensor(mask)
    lower = margin_lower_bound(margins, radius, constants.margin, mask_t)

    # x = s'_j itself where the controller's value was measured from the state after transition j ...
    following = next_slots(buffer, flat)
    own_values = np.where(following >= 0, _at(buffer.recovery_values, following, buffer.n_envs), np.nan).reshape(n, k)
    # ... and stored states near s'_j* (j* the nearest neighbour), ‖s' − x‖ ≤ B_j* + ‖s'_j* − x‖.
    nearest = np.argmin(np.where(mask, state_gaps, np.inf), axis=1)
    x_flat = anchors.reshape(-1)
    x_states = select(buffer.stored_features(np.maximum(x_flat, 0))).reshape(n, anchors.shape[1], -1)
    x_gaps = np.linalg.norm(x_states - successors[np.arange(n), nearest][:, None, :], axis=-1)
    x_values = np.where(anchors >= 0, _at(buffer.recovery_values, x_flat, buffer.n_envs).reshape(anchors.shape), np.nan)
    through = radius[th.arange(n), :, th.as_tensor(nearest)]  # (n, M): B_j* of each candidate
    gaps = th.cat([radius, through.unsqueeze(-1) + th.as_tensor(x_gaps).unsqueeze(1)], dim=-1)
    values = th.as_tensor(np.concatenate([own_values, x_values], axis=1))
    usable = th.cat([mask_t, mask_t[th.arange(n), th.as_tensor(nearest)].unsqueeze(1).expand(-1, anchors.shape[1])],
                    dim=1)  # fmt: skip
    bounds = _anchor_bounds(values, gaps, constants.recovery, usable, constants.recovery_slack)
    recovery, best = bounds.max(dim=-1)
    anchor_slots = np.concatenate([following.reshape(n, k), x_flat.reshape(n, -1)], axis=1)
    best_slots = np.take_along_axis(anchor_slots, best.cpu().numpy(), axis=1)
    anchor = np.where(np.isfinite(recovery.cpu().numpy()), best_slots, -1)
    rollout = None
    if rollout_radii is not None:  # B(s'_j, B_j) holds the successor; ρ_j is how large a ball the rollout proves
        slack = th.as_tensor(rollout_radii, dtype=radius.dtype).unsqueeze(1) - radius
        rollout = th.where(mask_t.unsqueeze(1), slack, th.full_like(slack, -float("inf"))).max(dim=-1).values
    return Certification(margin=lower, recovery=recovery, anchor=anchor, rollout=rollout)


def recoverable_states(
    buffer: CertificateBuffer,
    states: np.ndarray,
    anchors: np.ndarray,
    recovery_lipschitz: float,
    dims: np.ndarray | None = None,
    recovery_slack: float = 0.0,
) -> np.ndarray:
    """``(n,)`` whether each state is proven inside the controller's safe region:
    ``max_x [V₀(x) − c_V − L_V ‖s − x‖] ≥ 0`` over the stored states ``anchors`` ``(n, X)`` (an episode's
    start)."""
    flat = anchors.reshape(-1)
    x_states = buffer.stored_features(np.maximum(flat, 0))
    if dims is not None:
        x_states, states = x_states[:, dims], states[:, dims]
    gaps = np.linalg.norm(x_states.reshape(*anchors.shape, -1) - states[:, None, :], axis=-1)
    values = np.where(anchors >= 0, _at(buffer.recovery_values, flat, buffer.n_envs).reshape(anchors.shape), np.nan)
    bound = recovery_lower_bound(
        th.as_tensor(values), th.as_tensor(gaps).unsqueeze(1), recovery_lipschitz, th.as_tensor(anchors >= 0),
        recovery_slack,
    )
    return (bound[:, 0] >= 0).cpu().numpy()


def successor_anchors(buffer: CertificateBuffer, slots: np.ndarray, k: int, vec_env: Any = None) -> np.ndarray:
    """``(n, k)`` the stored states nearest to the successor ``s'_j`` of each row's nearest neighbour
    (``slots[:, 0]``: the index returns neighbours nearest first), where ``V₀`` may have been measured."""
    nearest = slots[:, 0]
    query = buffer.stored_observations(np.maximum(nearest, 0), successor=True)
    anchors = buffer.nearest_slots(query, k=k, env=vec_env)
    return np.where((nearest >= 0)[:, None], anchors, -1)


def _at(array: np.ndarray, slots: np.ndarray, n_envs: int) -> np.ndarray:
    rows, envs = np.divmod(np.maximum(slots, 0), n_envs)
    return array[rows, envs].astype(np.float64)


def estimate_envelope(
    gaps: np.ndarray, changes: np.ndarray, factor: float = 1.1, min_gap: float = 1e-4
) -> np.ndarray | None:
    """The smallest envelope ``change ≤ Σ_i L_i gap_i`` that holds for every observed pair (a linear program
    minimising the envelope's mean over the pairs), times ``factor``: ``(L_1, …)``, ``None`` without a
    usable pair. It covers the pairs seen and nothing more: a certificate built on it is an estimate, not
    a proof. Pairs closer than ``min_gap`` (summed gaps) are left out: observations are stored in float32,
    whose rounding (about 1e-7 of a value) would dominate their ratio.

    :param gaps: ``(P, G)`` the pairs' distances (e.g. ``‖s_i − s_j‖``, ``‖a_i − a_j‖``).
    :param changes: ``(P,)`` what the constant bounds (e.g. ``‖s'_i − s'_j‖``).
    """
    from scipy.optimize import linprog  # only the estimated constants need it

    gaps = np.asarray(gaps, dtype=np.float64).reshape(len(changes), -1)
    changes = np.asarray(changes, dtype=np.float64)
    keep = np.isfinite(gaps).all(axis=1) & np.isfinite(changes) & (gaps.sum(axis=1) >= min_gap)
    if not keep.any():
        return None
    result = linprog(gaps[keep].mean(axis=0), A_ub=-gaps[keep], b_ub=-changes[keep], bounds=[(0, None)] * gaps.shape[1])
    return None if not result.success else result.x * factor
