"""PGPE: policy gradients with parameter-based exploration (docs/design.md §6)."""

from lipsafe.pgpe.pgpe import PGPE, centered_ranks, pgpe_gradients

__all__ = ["PGPE", "centered_ranks", "pgpe_gradients"]
