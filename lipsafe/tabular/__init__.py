"""Finite MDPs: dynamic programming and Interval Value Iteration on bounded-parameter MDPs (docs/design.md §3)."""

from lipsafe.tabular.dp import DPResult, policy_evaluation, policy_iteration, q_values, value_iteration
from lipsafe.tabular.ivi import (
    IVIResult,
    extremal_expectation,
    extremal_transitions,
    interval_q_values,
    interval_value_iteration,
)
from lipsafe.tabular.mdp import BoundedMDP, FiniteMDP

__all__ = [
    "BoundedMDP",
    "DPResult",
    "FiniteMDP",
    "IVIResult",
    "extremal_expectation",
    "extremal_transitions",
    "interval_q_values",
    "interval_value_iteration",
    "policy_evaluation",
    "policy_iteration",
    "q_values",
    "value_iteration",
]
