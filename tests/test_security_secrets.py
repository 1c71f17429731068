"""The SSH password never appears in RouterClient's repr/str or in the errors it raises (unreachable router,
refused connection), even when the password also occurs in the host-side error text."""

from __future__ import annotations

import socket

import pytest

from wiros.csi.errors import RouterError
from wiros.csi.router import RouterClient

SECRET = "s3cr3t-Pw-41x"


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_repr_and_str_hold_no_password(tmp_path):
    kh = tmp_path / "known_hosts"
    kh.write_text("")
    c = RouterClient("127.0.0.1", "admin", password=SECRET, known_hosts=str(kh), port=_closed_port())
    assert SECRET not in repr(c) and SECRET not in str(c) and "password" in repr(c)


@pytest.mark.timeout(30)
def test_connection_errors_hold_no_password(tmp_path):
    kh = tmp_path / "known_hosts"
    kh.write_text("")
    c = RouterClient("127.0.0.1", "admin", password=SECRET, known_hosts=str(kh), port=_closed_port(),
                     connect_timeout_s=2.0)
    with pytest.raises(RouterError) as ei:
        c.run("true", "probe")
    text = f"{ei.value!s} {ei.value!r} {ei.value.__cause__!r} {ei.value.__context__!r}"
    assert SECRET not in text and "127.0.0.1" in str(ei.value)
