"""Matrix-product precision, set for a block of code and restored after it (torch's flag is global).

``torch.set_float32_matmul_precision("medium")`` lets float32 products run in bfloat16 with float32
accumulation: on a CPU with AMX or AVX512-BF16 (oneDNN) the updates' 256-wide products run 2-4× faster,
at a relative error of about 2·10⁻³ (``benchmarks/update_floor.py``). LSDPG scopes it to its gradient
steps (``matmul_precision``); what certifies stays exact (:func:`exact_matmul`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from typing import Literal

import torch as th

MatmulPrecision = Literal["highest", "high", "medium"]
PRECISIONS = ("highest", "high", "medium")


def check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise ValueError(f"matmul_precision must be one of {', '.join(map(repr, PRECISIONS))}, got {precision!r}")
    return precision


@contextmanager
def matmul_precision(precision: str) -> Iterator[None]:
    """Run the block with ``torch.set_float32_matmul_precision(precision)``, then restore the caller's."""
    previous = th.get_float32_matmul_precision()
    if previous == precision:
        yield
        return
    th.set_float32_matmul_precision(precision)
    try:
        yield
    finally:
        th.set_float32_matmul_precision(previous)


def exact_matmul() -> AbstractContextManager[None]:
    """Full float32 products for the block (a spectral norm's estimate must not carry bfloat16's error)."""
    return matmul_precision("highest")
