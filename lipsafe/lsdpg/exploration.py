"""Optimistic exploration without a random draw (docs/design.md §5d).

The executed action maximises an *upper* bound on its value over a deterministic set of candidates: the
actor's action ``μ(s)``, the step along the gradient of the critics' optimistic estimate (Optimistic
Actor-Critic's shift, Ciosek et al. 2019, without its Gaussian draw), steps of ``±δ`` along each action
axis, and the controller's action where there is one. The bound is the optimistic end of the
Lipschitz interval around the critics' estimate, which widens with the distance to what was executed:

    U(s, a) = Q̄(s, a) + β (|Q₁ − Q₂|(s, a) / 2 + L_Q · min_j d_SA((s, a), (s_j, a_j)))

over the executed neighbours ``j`` of ``s`` — the zooming / Lipschitz-UCB bonus (an action far from every
executed one in this region is worth trying) plus OAC's disagreement term. ``β`` decays to 0 over
training. Every quantity is a function of the data: two runs with one seed execute the same actions.
Pure functions; :class:`~lipsafe.LSDPG` supplies the networks and the data.
"""

from __future__ import annotations

import torch as th


def candidate_actions(
    actor_actions: th.Tensor, shift_direction: th.Tensor | None, step: float, controller: th.Tensor | None = None
) -> th.Tensor:
    """``(n, M, A)`` candidates, scaled to ``[-1, 1]``: ``μ(s)``, ``μ(s) + δ ĝ`` (``ĝ`` the unit direction
    of the optimistic estimate's gradient), ``μ(s) ± δ e_i`` for every action axis, then the controller's
    action (if any), each clipped to ``[-1, 1]``. The actor's action is always first.

    :param actor_actions: ``(n, A)`` ``μ(s)``.
    :param shift_direction: ``(n, A)`` ``∇_a U`` at ``μ(s)`` (``None``: no shifted candidate).
    """
    a = actor_actions.shape[1]
    parts = [actor_actions.unsqueeze(1)]
    if shift_direction is not None:
        unit = shift_direction / th.linalg.vector_norm(shift_direction, dim=1, keepdim=True).clamp(min=1e-12)
        parts.append((actor_actions + step * unit).unsqueeze(1))
    axes = th.eye(a, dtype=actor_actions.dtype, device=actor_actions.device)
    probes = th.cat([axes, -axes]).unsqueeze(0) * step  # (1, 2A, A)
    parts.append(actor_actions.unsqueeze(1) + probes)
    if controller is not None:
        parts.append(controller.unsqueeze(1))
    return th.cat(parts, dim=1).clamp(-1.0, 1.0)


def pair_distances(
    candidates: th.Tensor, neighbour_actions: th.Tensor, state_gaps: th.Tensor, mask: th.Tensor
) -> th.Tensor:
    """``d_SA((s, a), (s_j, a_j)) = ‖s − s_j‖ + ‖a − a_j‖`` from each candidate to each neighbour, ``(n, M, K)``
    (``+∞`` where a neighbour is missing).

    :param candidates: ``(n, M, A)``; ``neighbour_actions``: ``(n, K, A)``; ``state_gaps``, ``mask``: ``(n, K)``.
    """
    action_gaps = th.linalg.vector_norm(candidates.unsqueeze(2) - neighbour_actions.unsqueeze(1), dim=-1)
    d_sa = state_gaps.unsqueeze(1) + action_gaps
    return th.where(mask.unsqueeze(1), d_sa, th.full_like(d_sa, float("inf")))


def novelty(candidates: th.Tensor, neighbour_actions: th.Tensor, state_gaps: th.Tensor, mask: th.Tensor) -> th.Tensor:
    """``min_j d_SA((s, a), (s_j, a_j))`` over the existing neighbours of each state, ``(n, M)`` (``+∞`` where
    there is none: nothing was executed near it); arguments as :func:`pair_distances`."""
    return pair_distances(candidates, neighbour_actions, state_gaps, mask).min(dim=-1).values


def optimistic_values(
    q1: th.Tensor, q2: th.Tensor, distance: th.Tensor, optimism: float, lipschitz_q: float
) -> th.Tensor:
    """``U = (Q₁ + Q₂)/2 + β (|Q₁ − Q₂|/2 + L_Q d)``, ``(n, M)``; ``d = ∞`` (no data near) counts as the
    largest finite distance among the candidates plus one, so that ``U`` stays finite and comparable."""
    finite = th.isfinite(distance)
    ceiling = (th.where(finite, distance, th.zeros_like(distance)).max() + 1.0) if bool(finite.any()) else 1.0
    distance = th.where(finite, distance, th.full_like(distance, float(ceiling)))
    return (q1 + q2) / 2 + optimism * ((q1 - q2).abs() / 2 + lipschitz_q * distance)


# Novelty beyond this d_SA earns no more bonus (an action gap alone can reach 2 √A; the first transitions,
# far from everything, would otherwise dominate the critic's targets).
MAX_NOVELTY = 2.0


def novelty_bonus(novelty: th.Tensor, optimism: float) -> th.Tensor:
    """The critic's optimistic reward bonus ``β · min(d, 2)``, ``d`` the stored novelty of each transition —
    its ``d_SA`` to the nearest pair stored before it (NaN, nothing stored yet: no bonus). Added to the
    reward in the targets, the optimism propagates through bootstrapping, as UCB-style planners add their
    bonuses to the rewards (Kernel-UCBVI)."""
    return optimism * th.nan_to_num(novelty, nan=0.0).clamp(max=MAX_NOVELTY)


def optimism_at(scale: float, decay: float, progress_remaining: float) -> float:
    """``β`` now: ``scale`` at the start of ``learn``, falling linearly to 0 over the first ``decay`` of it
    (``decay=1``: over all of it; ``progress_remaining`` runs from 1 to 0 as SB3 counts it)."""
    if decay <= 0:
        return scale
    elapsed = 1.0 - progress_remaining
    return scale * max(0.0, 1.0 - elapsed / decay)
