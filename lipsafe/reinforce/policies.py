"""REINFORCE's policies: lipsafe's parametric policies inside a Gaussian with learnable log-std."""

from __future__ import annotations

from typing import Any

from gymnasium import spaces

from lipsafe.policies import GaussianPolicy


class GaussianLinearPolicy(GaussianPolicy):
    """``a ~ N(θᵀ s + b, diag σ²)``; keyword arguments as :class:`~lipsafe.policies.GaussianPolicy`."""

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, lr_schedule: Any = None, **kwargs):
        super().__init__(observation_space, action_space, lr_schedule, **{"mean_policy": "LinearPolicy", **kwargs})


class GaussianRBFPolicy(GaussianPolicy):
    """``a ~ N(Wᵀ φ(s) + b, diag σ²)`` with RBF features (pass ``mean_policy_kwargs`` for the grid)."""

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, lr_schedule: Any = None, **kwargs):
        super().__init__(observation_space, action_space, lr_schedule, **{"mean_policy": "RBFPolicy", **kwargs})


class GaussianMlpPolicy(GaussianPolicy):
    """``a ~ N(f(s), diag σ²)`` with an MLP mean."""

    def __init__(self, observation_space: spaces.Box, action_space: spaces.Box, lr_schedule: Any = None, **kwargs):
        super().__init__(observation_space, action_space, lr_schedule, **{"mean_policy": "MlpPolicy", **kwargs})


LinearPolicy = GaussianLinearPolicy
RBFPolicy = GaussianRBFPolicy
MlpPolicy = GaussianMlpPolicy
