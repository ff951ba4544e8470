"""The learning settings of the benchmark scripts, read from ``benchmarks/configs/<script>.yml``.

Scripts that measure something a suite does not (a gain's distance to LQR, overshoots per putt) keep
their settings in YAML beside them, never in code, so that every committed number names the file
and entry that produced it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

CONFIGS = Path(__file__).parent / "configs"


def load(name: str) -> dict[str, Any]:
    """The settings of the script ``name`` (``benchmarks/configs/<name>.yml``)."""
    return yaml.safe_load((CONFIGS / f"{name}.yml").read_text())
