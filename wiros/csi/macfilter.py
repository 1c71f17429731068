"""Transmitter MAC filters: a full MAC address or a prefix.

Accepted syntax (case-insensitive, ``:`` separated two-digit hex groups):

- ``""`` or ``*:*:*:*:*:*``: accept every transmitter;
- ``aa:bb:cc:dd:ee:ff``: exactly one transmitter;
- ``aa:bb:*:*:*:*``: the upstream six-group prefix form (a ``*`` may be followed only by ``*``);
- ``aa:bb`` / ``aa:bb:cc``: a shorter prefix of 1..5 groups.

Anything else raises :class:`~wiros.errors.ParameterError` (the original node called ``exit()``).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from wiros.errors import ParameterError

_GROUP = re.compile(r"^[0-9a-fA-F]{2}$")


@dataclass(frozen=True)
class MacFilter:
    """A prefix filter on the transmitter MAC; ``prefix`` holds the fixed leading bytes (empty = accept all)."""

    prefix: bytes = b""

    @classmethod
    def parse(cls, text: str) -> "MacFilter":
        """Parse the filter syntax described in the module docstring."""
        if not isinstance(text, str):
            raise ParameterError(f"MAC filter must be a string, got {type(text).__name__}")
        s = text.strip()
        if s == "":
            return cls(b"")
        groups = s.split(":")
        if len(groups) > 6:
            raise ParameterError(f"invalid MAC filter {text!r}: more than six groups")
        fixed: list[int] = []
        wildcard_seen = False
        for g in groups:
            if g == "*":
                wildcard_seen = True
                continue
            if wildcard_seen:
                raise ParameterError(f"invalid MAC filter {text!r}: a byte after '*' (only prefixes are supported)")
            if not _GROUP.match(g):
                raise ParameterError(f"invalid MAC filter {text!r}: group {g!r} is not two hex digits or '*'")
            fixed.append(int(g, 16))
        if wildcard_seen and len(groups) != 6:
            raise ParameterError(f"invalid MAC filter {text!r}: the '*' form needs all six groups")
        return cls(bytes(fixed))

    @property
    def accepts_all(self) -> bool:
        return not self.prefix

    @property
    def is_exact(self) -> bool:
        return len(self.prefix) == 6

    def matches(self, mac: str | bytes) -> bool:
        """True when the transmitter MAC (``"aa:bb:.."`` or 6 raw bytes) starts with the prefix."""
        if not self.prefix:
            return True
        raw = mac if isinstance(mac, (bytes, bytearray)) else _mac_bytes(mac)
        return raw is not None and bytes(raw[:len(self.prefix)]) == self.prefix

    def hardware_entry(self) -> bytes | None:
        """The 6-byte entry for the router's hardware filter (it compares only the first two bytes), or None."""
        if len(self.prefix) < 2:
            return None
        return self.prefix[:2] + b"\0\0\0\0"

    def __str__(self) -> str:
        if not self.prefix:
            return "*:*:*:*:*:*"
        groups = [f"{b:02x}" for b in self.prefix] + ["*"] * (6 - len(self.prefix))
        return ":".join(groups)


def _mac_bytes(mac: str) -> bytes | None:
    parts = mac.split(":")
    if len(parts) != 6 or not all(_GROUP.match(p) for p in parts):
        return None
    return bytes(int(p, 16) for p in parts)


def parse_mac(text: str) -> bytes:
    """Parse a full ``aa:bb:cc:dd:ee:ff`` MAC address into 6 bytes; :class:`ParameterError` otherwise."""
    raw = _mac_bytes(text) if isinstance(text, str) else None
    if raw is None:
        raise ParameterError(f"invalid MAC address {text!r}: expected six two-digit hex groups 'aa:bb:cc:dd:ee:ff'")
    return raw
