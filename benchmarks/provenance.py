"""Where a benchmark result comes from: the commit every script records beside its numbers."""

from __future__ import annotations

import subprocess


def git_commit() -> str:
    """The short hash of the checked-out commit (empty outside a git work tree)."""
    return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
