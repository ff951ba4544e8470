"""Backup rollouts through the data: the controller simulated through the stored transitions' Lipschitz
model until its tube enters a measured safe region (docs/design.md §5c, "Backup rollouts").

The one-step certificate (:mod:`lipsafe.safe_lsdpg.margin`) proves a way back only where the controller's
safety value ``V₀`` was *measured* near the successor. A rollout proves more: from a ball ``B(c₁, r₁)`` that
holds the successor, the controller's next state ``x₂ = f(x₁, π₀(x₁))`` lies in a ball around a stored
transition's successor, and so on — model-predictive shielding's backup (Bastani 2021) and SafeMPC's tube
(Koller et al. 2018), with the model the data's Lipschitz interpolation (Calliess et al. 2020). For a stored
transition ``i = (s_i, a_i, s'_i, g_i)`` near the centre ``c_t``, with ``u_t = π₀(c_t)`` and
``‖π₀(x) − π₀(y)‖ ≤ L_π ‖x − y‖``:

    ``‖x_{t+1} − s'_i‖ ≤ L_s (r_t + ‖c_t − s_i‖) + L_a (L_π r_t + ‖u_t − a_i‖) = α r_t + e_t(i)``,
    ``α = L_s + L_a L_π``

(or, with the closed loop's own constant ``‖F(x) − F(y)‖ ≤ L_cl ‖x − y‖``, ``F(x) = f(x, π₀(x))``: the same bound
with ``α = L_cl``, since ``‖F(x_t) − s'_i‖ ≤ ‖F(x_t) − F(c_t)‖ + ‖f(c_t, u_t) − f(s_i, a_i)‖``),

so ``x_{t+1} ∈ B(c_{t+1} = s'_i, r_{t+1} = α r_t + e_t(i))`` with ``i`` the transition of least ``e_t``, and its
margin ``g(x_{t+1}) ≥ g_i − L_g r_{t+1}``. Every radius is affine in ``r₁`` (``r_t = A_t r₁ + B_t``), so one
rollout from a centre gives the largest ``r₁`` it proves, ``ρ``: the rollout keeps every margin ``≥ 0`` and,
at some step ``T ≤ H + 1``, its ball lies inside a measured ``V₀`` ball,
``r_T ≤ max_x [(V₀(x) − c_V) / L_V − ‖c_T − x‖]``, or inside a safe set the user declares invariant under the
controller, ``S = {x : h(x) ≥ 0}`` with ``h`` ``L_h``-Lipschitz: ``r_T ≤ h(c_T) / L_h``. A candidate action is
then proven recoverable when the ball ``B(s'_j, B_j)`` of some neighbour ``j`` that holds its successor
(:func:`~lipsafe.safe_lsdpg.margin.successor_radius`) has ``B_j ≤ ρ_j``.

Sound under the one-step certificate's premises (deterministic dynamics, true constants, ``V₀`` measured to
an episode's end) and one more: ``L_π`` bounds the controller's slope in the certificate's features.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from lipsafe.safe_lsdpg.margin import CertificateBuffer, MarginConstants, _at

Controller = Callable[[Any], np.ndarray]


def inside_radius(centres: np.ndarray, safe_set: Callable[[np.ndarray], np.ndarray], lipschitz: float) -> np.ndarray:
    """The largest ``r`` with ``B(c, r)`` inside ``{h ≥ 0}`` that ``h`` being ``L_h``-Lipschitz proves, ``h(c) / L_h``,
    for ``(n, d)`` centres in the certificate's features (``−∞`` where ``h`` is not finite)."""
    inside = np.asarray(safe_set(centres), dtype=np.float64).reshape(len(centres)) / lipschitz
    return np.where(np.isfinite(inside), inside, -np.inf)


def rollout_radii(
    buffer: CertificateBuffer,
    starts: np.ndarray,
    controller: Controller,
    constants: MarginConstants,
    controller_lipschitz: float | None,
    horizon: int,
    neighbours: int,
    action_scale: np.ndarray,
    dims: np.ndarray | None = None,
    radius_limit: float = float("inf"),
    vec_env: Any = None,
    closed_loop_lipschitz: float | None = None,
    safe_set: Callable[[np.ndarray], np.ndarray] | None = None,
    safe_set_lipschitz: float | None = None,
) -> np.ndarray:
    """``ρ`` of each start: the largest radius ``r₁`` of a ball around the successor ``s'_j`` of the stored
    transition ``j`` whose every state the controller is proven to bring back — ``≥ 0`` margins along its
    simulated run, then a measured ``V₀`` ball (or the declared ``safe_set``) within ``horizon`` steps (``−∞``:
    none).

    :param starts: ``(n,)`` flat slots of stored transitions (``-1``: none).
    :param controller: observations as the buffer stores them → actions scaled to ``[-1, 1]`` as the buffer
        stores them (``(n, A)``).
    :param controller_lipschitz: ``L_π`` in the certificate's features and the env's action units.
    :param horizon: the controller's steps simulated after the first ball (``0``: the first ball's own test).
    :param neighbours: stored transitions near each centre that a step may follow.
    :param action_scale: ``(A,)`` half-widths of the action Box (scaled → env units).
    :param closed_loop_lipschitz: ``L_cl`` with ``‖f(x, π₀(x)) − f(y, π₀(y))‖ ≤ L_cl ‖x − y‖``, where known: the
        tube then grows by ``min(α, L_cl)`` per step (``None``: ``α = L_s + L_a L_π``).
    :param safe_set: ``h`` of a set ``{h ≥ 0}`` the controller never leaves, on the certificate's features
        (:class:`~lipsafe.MarginCertificate`'s ``safe_set``), with ``safe_set_lipschitz`` ``L_h``.
    """
    starts = np.asarray(starts, dtype=np.int64).reshape(-1)
    n = len(starts)
    select = (lambda x: x) if dims is None else (lambda x: x[..., dims])
    k = min(neighbours, buffer.size_live())
    alpha = math.inf if controller_lipschitz is None else constants.state + constants.action * controller_lipschitz
    alpha = min(alpha, math.inf if closed_loop_lipschitz is None else closed_loop_lipschitz)
    scale, offset = np.ones(n), np.zeros(n)  # r_t = scale · r₁ + offset
    proven = np.full(n, np.inf)  # the largest r₁ the margin (and radius) tests so far allow
    best = np.full(n, -np.inf)
    slots = np.maximum(starts, 0)
    alive = starts >= 0
    stored_actions = buffer.actions.reshape(buffer.buffer_size * buffer.n_envs, -1)
    for step in range(horizon + 1):
        query = buffer.stored_observations(slots, successor=True)
        centre = select(buffer.stored_features(slots, successor=True))
        near = buffer.nearest_slots(query, k=k, env=vec_env)
        usable = near >= 0
        flat = np.maximum(near, 0).reshape(-1)
        states = select(buffer.stored_features(flat)).reshape(n, k, -1)
        gaps = np.linalg.norm(states - centre[:, None, :], axis=-1)
        # The terminal test: the ball inside a measured V₀ ball around one of the neighbours' states.
        values = np.where(usable, _at(buffer.recovery_values, flat, buffer.n_envs).reshape(n, k), np.nan)
        reach = (values - constants.recovery_slack) / constants.recovery - gaps
        reach = np.where(np.isfinite(reach), reach, -np.inf).max(axis=1)
        if safe_set is not None:  # or the ball inside the declared safe set
            reach = np.maximum(reach, inside_radius(centre, safe_set, safe_set_lipschitz))
        best = np.maximum(best, np.minimum(proven, (reach - offset) / scale))
        if step == horizon:
            break
        # One step of the controller, from the centre, through the stored transition that bounds it best.
        actions = np.asarray(controller(query), dtype=np.float64).reshape(n, 1, -1)
        neighbour_actions = stored_actions[flat].reshape(n, k, -1)
        errors = constants.state * gaps + constants.action * np.linalg.norm(
            (actions - neighbour_actions) * action_scale, axis=-1
        )  # e_t(i), the action gap in the env's units
        errors = np.where(usable & (gaps <= radius_limit), errors, np.inf)
        chosen = np.argmin(errors, axis=1)
        error = errors[np.arange(n), chosen]
        alive &= np.isfinite(error)
        proven = np.minimum(proven, (radius_limit - gaps[np.arange(n), chosen] - offset) / scale)
        scale, offset = alpha * scale, alpha * offset + np.where(alive, error, 0.0)
        slots = near[np.arange(n), chosen].clip(min=0)
        margins = _at(buffer.margins, slots, buffer.n_envs)
        margins = np.where(np.isfinite(margins), margins, -np.inf)
        proven = np.minimum(proven, (margins / constants.margin - offset) / scale)
        proven = np.where(alive, proven, -np.inf)
    return np.where(starts >= 0, best, -np.inf)
