"""Where a benchmark result comes from: the commit every script records beside its numbers."""

from zoo.provenance import git_commit

__all__ = ["git_commit"]
