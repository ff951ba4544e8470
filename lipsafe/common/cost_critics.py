"""Twin cost critics for a TD3-style policy (TD3-Lag's and the cost-aware LSDPG's)."""

from __future__ import annotations

from typing import Any


def build_cost_critics(policy: Any, lr_schedule: Any) -> None:
    """Give a TD3-style ``policy`` twin cost critics: ``cost_critic`` (with its own optimizer, as the
    reward critics') and ``cost_critic_target``, from the policy's own ``make_critic`` and never sharing a
    features extractor (the cost and reward signals should not fight over one representation)."""
    policy.cost_critic = policy.make_critic(features_extractor=None)
    policy.cost_critic_target = policy.make_critic(features_extractor=None)
    policy.cost_critic_target.load_state_dict(policy.cost_critic.state_dict())
    policy.cost_critic.optimizer = policy.optimizer_class(
        policy.cost_critic.parameters(), lr=lr_schedule(1), **policy.optimizer_kwargs
    )
    policy.cost_critic_target.set_training_mode(False)
