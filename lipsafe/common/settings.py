"""What every settings object shares: built from itself, a dict of its fields (YAML nests them) or its
shorthand, with an unknown field named beside the closest one (and a flat keyword of before beside the
field it became, :mod:`lipsafe.common.renamed`)."""

from __future__ import annotations

import difflib
from dataclasses import fields
from typing import Any, TypeVar

from lipsafe.common.renamed import RENAMED

S = TypeVar("S")


def from_dict(cls: type[S], group: str, value: dict[str, Any]) -> S:
    """``cls(**value)``, with a one-line error naming an unknown field of ``group`` and the closest known."""
    known = [f.name for f in fields(cls)]  # type: ignore[arg-type]
    for key in value:
        if key not in known:
            renamed_group, renamed_field = RENAMED.get(key, ("", ""))
            close = [renamed_field] if renamed_group == group else difflib.get_close_matches(str(key), known, n=1)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise ValueError(f"{group} has no field {key!r}{hint} (fields: {', '.join(known)})")
    return cls(**value)


def non_default(settings: Any) -> dict[str, Any]:
    """The fields of a settings object that differ from their defaults (what a run's identity holds)."""
    return {f.name: getattr(settings, f.name) for f in fields(settings) if getattr(settings, f.name) != f.default}
