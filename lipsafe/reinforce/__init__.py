"""REINFORCE / GPOMDP with the Peters–Schaal baseline (docs/design.md §6)."""

from lipsafe.reinforce.estimators import gpomdp_gradient, reinforce_gradient
from lipsafe.reinforce.policies import GaussianLinearPolicy, GaussianMlpPolicy, GaussianRBFPolicy
from lipsafe.reinforce.reinforce import REINFORCE

__all__ = [
    "REINFORCE",
    "GaussianLinearPolicy",
    "GaussianMlpPolicy",
    "GaussianRBFPolicy",
    "gpomdp_gradient",
    "reinforce_gradient",
]
