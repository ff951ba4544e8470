"""Where a result comes from: the commit recorded beside every benchmark number."""

from __future__ import annotations

import subprocess
from pathlib import Path


def git_commit() -> str:
    """The short hash of the checked-out commit of this source tree ("unknown" outside a git work tree)."""
    try:
        command = ["git", "rev-parse", "--short", "HEAD"]
        out = subprocess.run(command, capture_output=True, text=True, check=False, cwd=Path(__file__).parent)
    except OSError:
        return "unknown"
    return out.stdout.strip() or "unknown"
