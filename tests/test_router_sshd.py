"""Router client against a REAL sshd on loopback whose commands run in a real /bin/sh (no ForceCommand).

Here an injected command *would* execute, so these tests can fail: a positive control proves that a command which
gets through creates the marker file, and every injection attempt in every string parameter must raise
:class:`ParameterError` before anything is sent, leaving no marker. Also: command failure with stderr, a changed host
key refused, a wrong key refused. Skips when sshd cannot run here (not installed, not root).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from wiros.csi.errors import HostKeyMismatch, RouterAuthError, RouterCommandError, UnknownHostKey
from wiros.csi.router import RouterClient
from wiros.errors import ParameterError

pytestmark = [pytest.mark.ssh, pytest.mark.timeout(120)]
SSHD = "/usr/sbin/sshd"


@pytest.fixture(scope="module")
def shell_sshd(tmp_path_factory):
    if not os.path.exists(SSHD) or shutil.which("ssh-keygen") is None:
        pytest.skip(f"{SSHD} or ssh-keygen not installed (apt-get install openssh-server)")
    if os.geteuid() != 0:
        pytest.skip("sshd on loopback needs root (privilege separation)")
    d = tmp_path_factory.mktemp("shell-sshd")
    for name in ("host", "client", "other"):
        subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(d / name)], check=True)
    (d / "authorized_keys").write_text((d / "client.pub").read_text())
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    (d / "sshd_config").write_text("\n".join([
        f"Port {port}", "ListenAddress 127.0.0.1", f"HostKey {d / 'host'}", f"AuthorizedKeysFile {d / 'authorized_keys'}",
        f"PidFile {d / 'sshd.pid'}", "PermitRootLogin prohibit-password", "PasswordAuthentication no",
        "KbdInteractiveAuthentication no", "UsePAM no", "StrictModes no", "UseDNS no", "LogLevel ERROR", ""]))
    os.makedirs("/run/sshd", mode=0o755, exist_ok=True)
    proc = subprocess.Popen([SSHD, "-D", "-e", "-f", str(d / "sshd_config")], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5) as c:
                if c.recv(4).startswith(b"SSH-"):
                    break
        except OSError:
            time.sleep(0.05)
    else:
        proc.kill()
        pytest.skip(f"sshd did not start: {proc.stderr.read().decode(errors='replace')[-500:]}")
    kind, key = (d / "host.pub").read_text().split()[:2]
    (d / "known_hosts").write_text(f"[127.0.0.1]:{port} {kind} {key}\n")
    yield dict(port=port, dir=d, known_hosts=str(d / "known_hosts"), key=str(d / "client"), other=str(d / "other"))
    proc.terminate()
    try:
        proc.wait(timeout=5)
    except subprocess.TimeoutExpired:
        proc.kill()


def client(s, **kw) -> RouterClient:
    args = dict(key_file=s["key"], known_hosts=s["known_hosts"], port=s["port"], connect_timeout_s=5.0,
                command_timeout_s=20.0)
    args.update(kw)
    return RouterClient(args.pop("host", "127.0.0.1"), args.pop("user", "root"), **args)


PAYLOADS = ["; touch {m}", "$(touch {m})", "`touch {m}`", "&& touch {m}", "\ntouch {m}", "| touch {m}",
            "' ; touch {m} ; '", "\" ; touch {m} ; \""]


def test_positive_control_marker_is_created_when_a_command_runs(shell_sshd, tmp_path):
    marker = tmp_path / "control"
    with client(shell_sshd) as c:
        c.run(f"touch {marker}", "control")
    assert marker.exists()     # so a marker that stays absent below really means nothing ran


def test_injection_in_every_string_parameter_rejected(shell_sshd, tmp_path):
    marker = tmp_path / "pwned"
    with client(shell_sshd) as c:
        for p in PAYLOADS:
            bad = p.format(m=marker)
            calls = [
                lambda: c.configure(157, 80, mac_filter="aa:bb" + bad),
                lambda: c.configure(157, 80, mac_filter=bad),
                lambda: c.start_beacon(20, 4, 100000, "11:11:11:aa:bb:cc" + bad),
                lambda: c.start_beacon(20, 4, 100000, "11:11:11:aa:bb:cc", iface="eth6" + bad),
                lambda: c.scan(iface="eth6" + bad),
                lambda: client(shell_sshd, host="127.0.0.1" + bad),
                lambda: client(shell_sshd, user="root" + bad),
            ]
            for call in calls:
                with pytest.raises(ParameterError):
                    call()
    assert not marker.exists()


def test_command_failure_reports_stderr(shell_sshd):
    with client(shell_sshd) as c, pytest.raises(RouterCommandError) as ei:
        c.configure(157, 80)        # no /jffs/csi here: reload.sh fails in the real shell
    assert ei.value.exit_status != 0 and "reload.sh" in ei.value.stderr


def test_changed_host_key_refused_by_real_sshd(shell_sshd, tmp_path):
    kind, key = Path(shell_sshd["other"] + ".pub").read_text().split()[:2]
    kh = tmp_path / "known_hosts"
    kh.write_text(f"[127.0.0.1]:{shell_sshd['port']} {kind} {key}\n")
    marker = tmp_path / "ran"
    with pytest.raises(HostKeyMismatch):
        client(shell_sshd, known_hosts=str(kh), trust_new_host_key=True).run(f"touch {marker}", "probe")
    assert not marker.exists()


def test_wrong_client_key_refused(shell_sshd):
    with pytest.raises(RouterAuthError):
        client(shell_sshd, key_file=shell_sshd["other"]).run("true", "probe")


def test_paramiko_rejects_unknown_host_by_default(shell_sshd, tmp_path):
    empty = tmp_path / "kh"
    empty.write_text("")
    with pytest.raises(UnknownHostKey):
        client(shell_sshd, known_hosts=str(empty)).run("true", "probe")
