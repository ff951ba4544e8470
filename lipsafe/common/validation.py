"""Argument checks shared by every lipsafe class: one wording, one rule for numpy scalars.

Each returns the value converted (``int`` / ``float``) or raises a ``ValueError`` that names the
argument, the rule and the value. Booleans are refused where a number is expected (``True`` is an
``int`` to Python, never a count to a user); numpy integers and floats are accepted.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def check_int(name: str, value: Any, least: int = 0, allow_none: bool = False) -> int | None:
    """An integer ``>= least`` (or ``None`` where allowed)."""
    if allow_none and value is None:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or value < least:
        none = " or None" if allow_none else ""
        raise ValueError(f"{name} must be an integer >= {least}{none}, got {value!r}")
    return int(value)


def check_number(
    name: str,
    value: Any,
    least: float = 0.0,
    strict: bool = False,
    allow_none: bool = False,
    allow_inf: bool = False,
) -> float | None:
    """A finite number ``>= least`` (``> least`` when ``strict``), or ``None`` (off) where allowed, or
    ``math.inf`` (no limit) where allowed."""
    if allow_none and value is None:
        return None
    ok = (
        not isinstance(value, (bool, np.bool_))
        and isinstance(value, (int, float, np.integer, np.floating))
        and (math.isfinite(value) or (allow_inf and value == math.inf))
        and (value > least if strict else value >= least)
    )
    if not ok:
        off = "None (off) or " if allow_none else ""
        kind = "a number" if allow_inf else "a finite number"
        limit = " (math.inf: no limit)" if allow_inf else ""
        raise ValueError(f"{name} must be {off}{kind} {'>' if strict else '>='} {least:g}{limit}, got {value!r}")
    return float(value)


def check_total_timesteps(value: Any) -> int:
    """``learn``'s ``total_timesteps``: a whole number of steps ``>= 1`` (``1e5`` is accepted as 100 000).
    stable-baselines3 silently runs nothing for 0, a negative count or NaN, and rounds a fraction up (1.5
    runs 2 steps); lipsafe's learners refuse all of them."""
    integral = isinstance(value, (int, np.integer)) or (
        isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer()
    )
    if isinstance(value, (bool, np.bool_)) or not integral or value < 1:
        raise ValueError(f"total_timesteps must be a whole number of steps >= 1 (e.g. 10_000), got {value!r}")
    return int(value)
