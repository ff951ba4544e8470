"""LSDPG: Lipschitz-safe deterministic policy gradient (docs/design.md §5)."""

from lipsafe.lsdpg.lsdpg import LSDPG
from lipsafe.lsdpg.policies import (
    CnnPolicy,
    LipschitzActor,
    LipschitzCritic,
    LSDPGPolicy,
    MlpPolicy,
    MultiInputPolicy,
)

__all__ = [
    "LSDPG",
    "CnnPolicy",
    "LSDPGPolicy",
    "LipschitzActor",
    "LipschitzCritic",
    "MlpPolicy",
    "MultiInputPolicy",
]
