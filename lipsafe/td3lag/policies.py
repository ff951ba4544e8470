"""TD3-Lag's policy: stable-baselines3's ``TD3Policy`` plus twin cost critics and their targets."""

from __future__ import annotations

from typing import Any

from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import CombinedExtractor, NatureCNN
from stable_baselines3.common.type_aliases import Schedule
from stable_baselines3.td3.policies import TD3Policy

from lipsafe.common.cost_critics import build_cost_critics


class TD3LagPolicy(TD3Policy):
    """``TD3Policy`` with ``cost_critic`` (``n_critics`` Q_c networks) and ``cost_critic_target``.

    The cost critics have the reward critics' architecture and optimizer and their own features
    extractor (never shared: the cost and reward signals should not fight over one representation).
    Same constructor as ``TD3Policy``.
    """

    cost_critic: ContinuousCritic
    cost_critic_target: ContinuousCritic

    def _build(self, lr_schedule: Schedule) -> None:
        super()._build(lr_schedule)
        build_cost_critics(self, lr_schedule)

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.cost_critic.set_training_mode(mode)


MlpPolicy = TD3LagPolicy


class MultiInputPolicy(TD3LagPolicy):
    """:class:`TD3LagPolicy` over Dict observations (SB3's ``CombinedExtractor``)."""

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", CombinedExtractor)
        super().__init__(*args, **kwargs)


class CnnPolicy(TD3LagPolicy):
    """:class:`TD3LagPolicy` over images (SB3's ``NatureCNN``)."""

    def __init__(self, *args: Any, **kwargs: Any):
        kwargs.setdefault("features_extractor_class", NatureCNN)
        super().__init__(*args, **kwargs)
