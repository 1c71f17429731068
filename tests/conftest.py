"""Shared test fixtures.

Real data lives outside the project: in ``$WIROS_DATA`` if set, else ``../shared/data`` relative to the repository
root. Tests that need a file take it through :func:`data_file`, which skips with a reason naming the file and the
directory searched when it is absent.
"""

from __future__ import annotations

import os
import socket
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def data_dir() -> Path:
    env = os.environ.get("WIROS_DATA")
    return Path(env) if env else (REPO_ROOT.parent / "shared" / "data")


def data_file(relative: str) -> Path:
    """Path of a shared data file, or skip the calling test with a clear reason."""
    path = data_dir() / relative
    if not path.is_file():
        pytest.skip(f"{relative} not found in {data_dir()}; set WIROS_DATA to the shared data directory")
    return path


@pytest.fixture
def shared_data():
    """``shared_data('nexmon/example_4366c0.pcap')`` -> Path, skipping when absent."""
    return data_file


@pytest.fixture
def udp_sockets():
    """``udp_sockets(addr="127.0.0.1", rx=False, stamps=True)`` -> a bound, non-blocking UDP socket (receivers: 4 MB
    buffer and, with ``stamps``, kernel receive stamps); all closed after the test."""
    from wiros.csi.udp_slots import SO_TIMESTAMPNS

    made: list[socket.socket] = []

    def make(addr: str = "127.0.0.1", rx: bool = False, stamps: bool = True) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        if rx:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            if stamps:
                s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        s.bind((addr, 0))
        s.setblocking(False)
        made.append(s)
        return s
    yield make
    for s in made:
        s.close()
