"""DPO: the thesis algorithm — grid abstraction, bounded-parameter MDP, IVI, projection (DESIGN.md §4)."""

from lipsafe.dpo.dpo import DPO, GridAbstraction

__all__ = ["DPO", "GridAbstraction"]
