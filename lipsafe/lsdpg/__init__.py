"""LSDPG: Lipschitz-safe deterministic policy gradient (docs/design.md §5)."""

from lipsafe.lsdpg.lsdpg import LSDPG
from lipsafe.lsdpg.policies import LipschitzActor, LipschitzCritic, LSDPGPolicy, MlpPolicy, MultiInputPolicy

__all__ = ["LSDPG", "LSDPGPolicy", "LipschitzActor", "LipschitzCritic", "MlpPolicy", "MultiInputPolicy"]
