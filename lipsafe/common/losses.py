"""The losses TD3-style learners share, each written once (docs/design.md §5, §5b).

TD3's target smoothing and clipped double-Q target, the cost critics' pessimistic target, and
OmniSafe's Lagrangian actor loss: :class:`~lipsafe.TD3Lag` and the cost-aware LSDPG
(:class:`~lipsafe.SafeLSDPG`) call these functions, never a copy of them.
"""

from __future__ import annotations

import torch as th
from torch.nn import functional as F


def smoothed_target_actions(
    target_actions: th.Tensor, actions: th.Tensor, noise_std: float, noise_clip: float
) -> th.Tensor:
    """TD3's target policy smoothing ``ã' = clip(μ'(s') + clip(ε, −c, c), −1, 1)``, ``ε ~ N(0, σ²)``.

    :param target_actions: ``μ'(s')``, the target actor's actions at the next observations.
    :param actions: the sampled actions (the noise takes their shape).

    The noise is part of the *target*, never of an executed action; it is drawn like stable-baselines3's
    TD3 draws it (``actions.clone().normal_``), so the same seed gives the same numbers.
    """
    noise = actions.clone().data.normal_(0, noise_std).clamp(-noise_clip, noise_clip)
    return (target_actions + noise).clamp(-1, 1)


def clipped_double_q_loss(
    current_q: tuple[th.Tensor, ...],
    rewards: th.Tensor,
    dones: th.Tensor,
    next_q: tuple[th.Tensor, ...],
    gamma: float | th.Tensor,
) -> th.Tensor:
    """TD3's critic loss: every critic regressed on ``r + γ (1 − d) min_k Q'_k(s', ã')``."""
    with th.no_grad():
        target = rewards + (1 - dones) * gamma * th.min(th.cat(next_q, dim=1), dim=1, keepdim=True).values
    return sum(F.mse_loss(current, target) for current in current_q)


def pessimistic_cost(cost_values: tuple[th.Tensor, ...]) -> th.Tensor:
    """``max_k Q_c,k``, ``(rows, 1)``: over-estimating a cost is the safe error."""
    return th.max(th.cat(cost_values, dim=1), dim=1, keepdim=True).values


def cost_critic_loss(
    current_costs: tuple[th.Tensor, ...],
    costs: th.Tensor,
    dones: th.Tensor,
    next_cost_values: tuple[th.Tensor, ...],
    cost_gamma: float,
) -> th.Tensor:
    """Twin cost critics regressed on the pessimistic target ``c + γ_c (1 − d) max_k Q'_c,k(s', ã')``.

    The cost side takes the *larger* target critic (TD3's min, mirrored). ``next_cost_values`` are the
    target critics at the smoothed next action.
    """
    with th.no_grad():
        target = costs + (1.0 - dones) * cost_gamma * pessimistic_cost(next_cost_values)
    return sum(F.mse_loss(current, target) for current in current_costs)


def lagrangian_actor_loss(
    q_values: th.Tensor, cost_values: th.Tensor, multiplier: float, weights: th.Tensor | None = None
) -> th.Tensor:
    """OmniSafe's TD3-Lag actor loss ``(−Q_r(s, μ(s)) + λ Q_c(s, μ(s))) / (1 + λ)``, batch mean (``weights``:
    the mean weighted by them, over the rows they do not zero)."""
    per_row = (-q_values + multiplier * cost_values) / (1.0 + multiplier)
    if weights is None:
        return per_row.mean()
    return (per_row * weights).sum() / weights.sum().clamp(min=1.0)
