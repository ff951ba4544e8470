"""The shield of :class:`~lipsafe.SafeLSDPG`: what is executed is certified, or it is the fallback (docs/design.md §5b).

An action's cost-to-go at a state is bounded from above by the executed state–action pairs near it
(McShane–Whitney, upper side): ``U_c(s, a) = min_j [Q_c(s_j, a_j) + L_Qc · d_SA((s, a), (s_j, a_j))]``
over the stored neighbours ``j`` of ``s`` within ``radius`` (``+∞`` where none is): what the data cannot
vouch for counts as unsafe. The shield executes the policy's candidate only if its bound fits the
allowance, else the largest certified step from the fallback toward it, else the fallback. Pure torch
functions; :class:`~lipsafe.SafeLSDPG` supplies the networks and the constants.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import torch as th

# Steps from the fallback toward the candidate that the shield tries, largest first (1: the candidate).
FRACTIONS = (1.0, 0.5, 0.25, 0.125)


def remaining_budget(cost_limit: float, episode_costs: np.ndarray) -> np.ndarray:
    """What the running episode of each environment may still spend: ``max(cost_limit − C_episode, 0)``.

    ``cost_limit`` is an undiscounted episode budget (the multiplier's meaning); the shield compares
    it with a discounted cost-to-go bound, which for costs ``≥ 0`` never exceeds the undiscounted cost
    still to come — so the shield allows at most what the budget allows, never more.
    """
    return np.maximum(cost_limit - episode_costs, 0.0)


def certified_cost_bound(
    candidates: th.Tensor,
    neighbour_actions: th.Tensor,
    state_gaps: th.Tensor,
    neighbour_costs: th.Tensor,
    mask: th.Tensor,
    lipschitz: float,
    radius: float,
) -> th.Tensor:
    """``U_c`` of ``M`` candidate actions at each of ``n`` states, ``(n, M)``.

    :param candidates: ``(n, M, A)`` actions (scaled to ``[-1, 1]``).
    :param neighbour_actions: ``(n, K, A)`` actions executed at the ``K`` stored neighbours of each state.
    :param state_gaps: ``(n, K)`` state distances ``‖s − s_j‖``.
    :param neighbour_costs: ``(n, K)`` pessimistic cost-to-go ``max_k Q_c,k(s_j, a_j)`` of those pairs.
    :param mask: ``(n, K)`` which neighbours exist.
    :param lipschitz: ``L_Qc``, the cost critic's constant under ``d_SA``.
    :param radius: pairs farther than this in ``d_SA`` certify nothing.
    """
    action_gaps = th.linalg.vector_norm(candidates.unsqueeze(2) - neighbour_actions.unsqueeze(1), dim=-1)
    d_sa = state_gaps.unsqueeze(1) + action_gaps  # (n, M, K)
    bound = neighbour_costs.unsqueeze(1) + lipschitz * d_sa
    valid = mask.unsqueeze(1) & (d_sa <= radius)
    return th.where(valid, bound, th.full_like(bound, float("inf"))).min(dim=-1).values


class Shielded(NamedTuple):
    """What the shield decided for each of ``n`` states."""

    actions: th.Tensor  # (n, A): the action to execute
    refused: th.Tensor  # (n,): the candidate itself was not certified (the executed action differs)
    certified: th.Tensor  # (n,): the executed action's bound fits the allowance
    bounds: th.Tensor  # (n,): U_c of the executed action


def shield(
    candidate: th.Tensor,
    fallback: th.Tensor,
    bound_of: Callable[[th.Tensor], th.Tensor],
    budget: th.Tensor,
    tolerance: float,
) -> Shielded:
    """Execute ``candidate`` where certified, else the largest certified step toward it, else ``fallback``.

    The allowance of a state is its remaining episode ``budget`` or, where the fallback itself is
    certified, the fallback's own bound plus ``tolerance``, whichever is larger: a step may cost as
    much as the safe controller would, never more. Deterministic throughout.

    :param candidate: ``(n, A)`` the policy's actions.
    :param fallback: ``(n, A)`` the known-safe actions (the initial policy's).
    :param bound_of: ``(n, M, A) → (n, M)``, :func:`certified_cost_bound` at the current states.
    :param budget: ``(n,)`` remaining cost budget of each environment's episode.
    """
    fractions = th.tensor(FRACTIONS, dtype=candidate.dtype, device=candidate.device)
    steps = fallback.unsqueeze(1) + fractions.view(1, -1, 1) * (candidate - fallback).unsqueeze(1)
    bounds = bound_of(th.cat([steps, fallback.unsqueeze(1)], dim=1))  # (n, F + 1)
    step_bounds, fallback_bound = bounds[:, :-1], bounds[:, -1]
    allowance = th.where(th.isfinite(fallback_bound), th.maximum(budget, fallback_bound + tolerance), budget)
    ok = step_bounds <= allowance.unsqueeze(1)
    any_ok = ok.any(dim=1)
    first = th.argmax(ok.to(th.int8), dim=1)  # the largest certified step (FRACTIONS is decreasing)
    rows = th.arange(len(candidate), device=candidate.device)
    actions = th.where(any_ok.unsqueeze(1), steps[rows, first], fallback)
    executed_bound = th.where(any_ok, step_bounds[rows, first], fallback_bound)
    return Shielded(
        actions=actions,
        refused=~ok[:, 0],
        certified=executed_bound <= allowance,
        bounds=executed_bound,
    )


# The candidates of the margin shield, as fractions of the way from the controller's action to the
# actor's: the actor's action first, the controller's own last.
STEPS = (1.0, 0.5, 0.25, 0.125, 0.0)


def step_fractions(steps: int | None) -> tuple[float, ...]:
    """The margin shield's fractions: :data:`STEPS` (``None``), or ``k / steps`` for ``k = steps, …, 0``, the
    certified set's frontier along the segment from the controller's action to the actor's, found to
    ``1 / steps``."""
    return STEPS if steps is None else tuple(k / steps for k in range(steps, -1, -1))


class MarginDecision(NamedTuple):
    """What the margin shield decided for each of ``n`` states (:func:`margin_shield`)."""

    actions: np.ndarray  # (n, A) the action to execute (scaled)
    refused: np.ndarray  # (n,) the actor's action was not executed
    certified: np.ndarray  # (n,) the executed action is certified, or the controller's from a proven state
    fallback: np.ndarray  # (n,) the controller's action, executed because nothing else was certified
    candidate_margin: np.ndarray  # (n,) the actor's action passed the one-step margin check
    candidate_recovery: np.ndarray  # (n,) the actor's action has a way back to the controller
    recoverable: np.ndarray  # (n,) the state reached is proven inside the controller's safe region
    chosen: np.ndarray | None = None  # (n,) index of the executed one of ``steps`` (-1: the fallback)


def margin_shield(
    steps: np.ndarray,
    certification: Any,
    recoverable: np.ndarray,
    persisting: np.ndarray,
    proposals: int = 1,
) -> MarginDecision:
    """Execute the first certified of ``steps`` — the actor's proposals (its action; under optimistic
    exploration, its candidates best first), the steps toward the controller's action, the controller's —
    else the controller's action (docs/design.md §5c).

    The controller's action is the proven way back: from a state inside its safe region (``recoverable``:
    reached by a certified step, or by the controller from such a state) it keeps the state there. Where the
    controller has taken over (``persisting``), nothing else is considered until the episode ends, so that
    its run measures its safety value from where it took over.

    :param steps: ``(n, M, A)`` the candidates in that order (:data:`STEPS`).
    :param certification: :class:`~lipsafe.safe_lsdpg.margin.Certification` of ``steps`` (``None``: nothing
        can be certified yet).
    :param recoverable: ``(n,)`` the current state is proven inside the controller's safe region.
    :param persisting: ``(n,)`` the controller keeps control until the episode ends.
    :param proposals: how many leading ``steps`` are the actor's own (executing one of them is no refusal).
    """
    n, m, _ = steps.shape
    if certification is None:
        margin_ok = way_back = np.zeros((n, m), dtype=bool)
    else:
        margin_ok = certification.margin.cpu().numpy() >= 0
        way_back = certification.way_back.cpu().numpy()
    ok = margin_ok & way_back & ~persisting[:, None]
    any_ok = ok.any(axis=1)
    first = np.argmax(ok, axis=1)
    actions = np.where(any_ok[:, None], steps[np.arange(n), first], steps[:, -1])
    fallback = ~any_ok
    certified = any_ok | recoverable
    return MarginDecision(
        actions=actions,
        refused=~ok[:, :proposals].any(axis=1),
        certified=certified,
        fallback=fallback,
        candidate_margin=margin_ok[:, 0],
        candidate_recovery=way_back[:, 0],
        recoverable=certified,
        chosen=np.where(any_ok, first, -1),
    )
