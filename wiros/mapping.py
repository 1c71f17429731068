"""Config mappings (a YAML section, a dict of parameters) checked against the keys they may hold, in one place.

Every reader of a config section rejects keys it does not know, so that a typo is an error, not a silently ignored
setting. The check is here; each caller keeps its own error type and message (``make_error``), which receives the
unknown keys in the mapping's order and the allowed keys sorted.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

T = TypeVar("T")
MakeError = Callable[[list[Any], list[str]], Exception]


def field_names(cls: type) -> set[str]:
    """The field names of a dataclass."""
    return {f.name for f in dataclasses.fields(cls)}


def check_keys(data: Mapping[Any, Any], allowed: Iterable[str], make_error: MakeError) -> None:
    """Raise ``make_error(unknown keys in data order, allowed keys sorted)`` when ``data`` holds a key (compared as
    text) that is not in ``allowed``."""
    allowed = set(allowed)
    unknown = [k for k in data if str(k) not in allowed]
    if unknown:
        raise make_error(unknown, sorted(allowed))


def dataclass_from_mapping(cls: type[T], data: Mapping[str, Any] | None, make_error: MakeError, *,
                           exclude: Iterable[str] = (), **fixed: Any) -> T:
    """``cls(**data, **fixed)`` for a dataclass, after :func:`check_keys` against its fields other than ``exclude``
    (fields the caller sets itself, through ``fixed``). ``None`` is an empty mapping."""
    data = dict(data or {})
    check_keys(data, field_names(cls) - set(exclude), make_error)
    return cls(**data, **fixed)


__all__ = ["MakeError", "check_keys", "dataclass_from_mapping", "field_names"]
