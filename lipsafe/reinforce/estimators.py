"""Policy-gradient estimators on padded episodes (thesis §1.3.4; docs/design.md §6).

Inputs, for ``N`` episodes padded to ``H`` steps and ``P`` policy parameters:
``step_grads (N, H, P)`` = ``∇_θ log π(a_t | s_t)``, ``rewards (N, H)``, ``mask (N, H)`` (1 on real
steps, 0 on padding). Everything is computed in float64; a 0/0 baseline is 0.
"""

from __future__ import annotations

from typing import Literal

import torch as th

Baseline = Literal["peters", "average", "none"]


def _safe_ratio(numerator: th.Tensor, denominator: th.Tensor) -> th.Tensor:
    return th.where(denominator > 0, numerator / th.where(denominator > 0, denominator, 1.0), 0.0)


def discounted_rewards(rewards: th.Tensor, mask: th.Tensor, gamma: float) -> th.Tensor:
    """``γ^t r_t`` on real steps, 0 on padding, shape ``(N, H)``."""
    discounts = gamma ** th.arange(rewards.shape[1], dtype=th.float64, device=rewards.device)
    return rewards * mask * discounts


def reinforce_gradient(
    step_grads: th.Tensor, rewards: th.Tensor, mask: th.Tensor, gamma: float, baseline: Baseline = "peters"
) -> tuple[th.Tensor, th.Tensor]:
    """REINFORCE (Williams 1992): ``1/N Σ_n (Σ_t g_t^n)(R_n − b)`` with ``R_n = Σ_t γ^t r_t^n``.

    ``peters``: the component-wise variance-minimising baseline ``b^h = Σ_n (Σ_t g_t^h)² R_n / Σ_n (Σ_t g_t^h)²``
    (Peters & Schaal 2008); ``average``: ``b = mean_n R_n``; ``none``: 0.

    :return: ``(gradient (P,), baseline (P,))``.
    """
    step_grads, rewards, mask = step_grads.double(), rewards.double(), mask.double()
    total_grads = (step_grads * mask[..., None]).sum(dim=1)  # (N, P)
    returns = discounted_rewards(rewards, mask, gamma).sum(dim=1)  # (N,)
    if baseline == "peters":
        b = _safe_ratio((total_grads**2 * returns[:, None]).sum(dim=0), (total_grads**2).sum(dim=0))
    elif baseline == "average":
        b = returns.mean().expand(total_grads.shape[1])
    elif baseline == "none":
        b = th.zeros(total_grads.shape[1], dtype=th.float64, device=total_grads.device)
    else:
        raise ValueError(f"baseline must be 'peters', 'average' or 'none', got {baseline!r}")
    return (total_grads * (returns[:, None] - b)).mean(dim=0), b


def gpomdp_gradient(
    step_grads: th.Tensor, rewards: th.Tensor, mask: th.Tensor, gamma: float, baseline: Baseline = "peters"
) -> tuple[th.Tensor, th.Tensor]:
    """G(PO)MDP (Baxter & Bartlett 2001): ``1/N Σ_n Σ_k (Σ_{t≤k} g_t^n)(γ^k r_k^n − b_k)``.

    An episode that ended before step ``k`` stays in the sums as an absorbing state: reward 0 and its
    score sum frozen at its last step. That keeps the baseline unbiased (a score sum stopped at the
    episode's end still has mean 0) and keeps the signal of ending early: with a constant reward per
    step (MiniGolf's −1 a shot), a baseline over the surviving episodes only would cancel every term.

    ``peters``: per timestep and component, ``b_k^h = Σ_n (Σ_{t≤k} g_t^h)² γ^k r_k / Σ_n (Σ_{t≤k} g_t^h)²``;
    ``average``: ``b_k = mean_n γ^k r_k``; both over all ``N`` episodes.

    :return: ``(gradient (P,), baseline (H, P))``.
    """
    step_grads, rewards, mask = step_grads.double(), rewards.double(), mask.double()
    cumulative = th.cumsum(step_grads * mask[..., None], dim=1)  # (N, H, P), frozen after the episode ends
    scaled = discounted_rewards(rewards, mask, gamma)  # (N, H), 0 after the end
    if baseline == "peters":
        b = _safe_ratio((cumulative**2 * scaled[..., None]).sum(dim=0), (cumulative**2).sum(dim=0))
    elif baseline == "average":
        b = scaled.mean(dim=0)[:, None].expand(-1, step_grads.shape[2])
    elif baseline == "none":
        b = th.zeros(step_grads.shape[1:], dtype=th.float64, device=step_grads.device)
    else:
        raise ValueError(f"baseline must be 'peters', 'average' or 'none', got {baseline!r}")
    advantages = scaled[..., None] - b[None]
    return (cumulative * advantages).sum(dim=1).mean(dim=0), b
