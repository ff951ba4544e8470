"""Where a result comes from: the commit recorded beside every benchmark number."""

from __future__ import annotations

import subprocess
from pathlib import Path

# The source a result depends on: a change here that is not committed makes the stamp "<hash>+dirty".
SOURCE = ("lipsafe", "zoo")


def git_commit() -> str:
    """The short hash of the checked-out commit of this source tree, with ``+dirty`` when the library or the
    zoo (configs included) differ from it ("unknown" outside a git work tree)."""
    here = Path(__file__).parent
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False,
                             cwd=here)  # fmt: skip
        if not out.stdout.strip():
            return "unknown"
        root = subprocess.run(["git", "rev-parse", "--show-toplevel"], capture_output=True, text=True, check=False,
                              cwd=here).stdout.strip()  # fmt: skip
        changed = subprocess.run(["git", "diff", "--quiet", "HEAD", "--", *SOURCE], cwd=root or here, check=False)
    except OSError:
        return "unknown"
    return out.stdout.strip() + ("+dirty" if changed.returncode == 1 else "")
