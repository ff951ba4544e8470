"""DPO: the thesis algorithm — grid abstraction, bounded-parameter MDP, IVI, projection (docs/design.md §4)."""

from lipsafe.dpo.abstraction import GridAbstraction
from lipsafe.dpo.dpo import DPO

__all__ = ["DPO", "GridAbstraction"]
