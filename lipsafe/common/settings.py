"""What every settings object shares: built from itself, a dict of its fields (YAML nests them) or its
shorthand, with an unknown field named beside the closest one (and a flat keyword of before beside the
field it became, :mod:`lipsafe.common.renamed`)."""

from __future__ import annotations

import difflib
from dataclasses import fields
from typing import Any, ClassVar, TypeVar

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


class DefaultsWhenNone:
    """A settings object whose keyword means its defaults when left out: :meth:`coerce` takes itself, ``None``
    (the defaults) or a dict of its fields. ``group`` is the keyword it is given as."""

    group: ClassVar[str]

    @classmethod
    def coerce(cls, value: Any) -> Any:
        """``value`` as settings: itself, the defaults for ``None``, or a dict of fields (an unknown one named)."""
        if value is None:
            return cls()
        if isinstance(value, cls):
            return value
        if not isinstance(value, dict):
            raise TypeError(f"{cls.group} must be a {cls.__name__} or a dict of its fields, got {value!r}")
        return from_dict(cls, cls.group, value)
