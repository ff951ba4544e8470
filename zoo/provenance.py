"""Where a result comes from: the commit recorded beside every benchmark number."""

from __future__ import annotations

import subprocess
from pathlib import Path

# The source a result depends on (from the work tree's root): a change here that is not committed makes the
# stamp "<hash>+dirty".
SOURCE = (":/lipsafe", ":/zoo")


def git_commit() -> str:
    """The short hash of the checked-out commit of this source tree, with ``+dirty`` when the library or the
    zoo (configs included) differ from it ("unknown" outside a git work tree)."""

    def git(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run(["git", *args], capture_output=True, text=True, check=False, cwd=Path(__file__).parent)

    try:
        head = git("rev-parse", "--short", "HEAD").stdout.strip()
        changed = head and git("diff", "--quiet", "HEAD", "--", *SOURCE).returncode == 1
    except OSError:
        return "unknown"
    return head + ("+dirty" if changed else "") if head else "unknown"
