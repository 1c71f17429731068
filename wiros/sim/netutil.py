"""Loopback-only addresses of the virtual router (a leaf module: the router, its SSH servers and the config use it)."""

from __future__ import annotations

import ipaddress

from wiros.errors import ParameterError
from wiros.sim.errors import NotLoopbackError


def require_loopback(host: str, what: str) -> str:
    """Return ``host`` if it is a literal IPv4 loopback address, else raise :class:`NotLoopbackError`."""
    try:
        addr = ipaddress.IPv4Address(str(host).strip())
    except ValueError:
        raise NotLoopbackError(f"{what} {host!r} is not an IPv4 address; the virtual router only uses "
                               f"literal loopback addresses (127.0.0.0/8)") from None
    if not addr.is_loopback:
        raise NotLoopbackError(f"{what} {host} is not a loopback address; the virtual router only binds and sends "
                               f"on 127.0.0.0/8")
    return str(addr)


def parse_hostport(text: str, what: str) -> tuple[str, int]:
    """``"127.0.0.1:5500"`` -> ``("127.0.0.1", 5500)``, loopback only."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ParameterError(f"{what} {text!r} is not HOST:PORT")
    return require_loopback(host, what), int(port)
