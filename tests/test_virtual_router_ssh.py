"""Virtual routers as processes behind a real sshd on 127.0.0.x: channel change over SSH, reboot, shutdown."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from pathlib import Path

import paramiko
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from sshd_fixture import AP36_MAC, AP157_MAC, sshd_routers, udp_receiver, virtual_router_factory  # noqa: E402,F401

from wiros.csi.errors import DecodeError  # noqa: E402
from wiros.csi.nexmon import decode_datagram  # noqa: E402
from wiros.sim.control import ControlClient  # noqa: E402
from wiros.sim.sshd import descendants  # noqa: E402

pytestmark = [pytest.mark.ssh, pytest.mark.slow]


def ssh_exec(client: paramiko.SSHClient, command: str, timeout_s: float = 20.0) -> tuple[int, str, str]:
    _, out, err = client.exec_command(command, timeout=timeout_s)
    rc = out.channel.recv_exit_status()
    return rc, out.read().decode(), err.read().decode()


def collect(sock: socket.socket, seconds: float) -> dict[str, list]:
    """Datagrams received for ``seconds``, decoded, keyed by source address."""
    got: dict[str, list] = {}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            data, (addr, port) = sock.recvfrom(4096)
        except socket.timeout:
            continue
        assert port == 5500
        try:
            got.setdefault(addr, []).append(decode_datagram(data, src=addr))
        except DecodeError as exc:
            pytest.fail(f"undecodable datagram from {addr}: {exc}")
    return got


def drain(sock: socket.socket) -> None:
    sock.settimeout(0.0)
    try:
        while True:
            sock.recvfrom(4096)
    except (BlockingIOError, socket.timeout):
        pass
    finally:
        sock.settimeout(0.2)


def test_channel_change_over_real_sshd_changes_only_that_router(sshd_routers, udp_receiver):
    r1, r2 = sshd_routers
    clients = [r.ssh_client() for r in (r1, r2)]
    try:
        for c in clients:
            rc, out, err = ssh_exec(c, "/jffs/csi/setup.sh 36 80 4 2>&1")
            assert rc == 0 and "Chanspec set to 0xe02a" in out, (out, err)
        drain(udp_receiver)
        got = collect(udp_receiver, 1.5)
        assert set(got) == {"127.0.0.2", "127.0.0.3"}
        for addr in got:
            assert {d.mac for d in got[addr]} == {AP36_MAC} and {d.chan for d in got[addr]} == {42}
        # r1 moves to 157/80 with the exact command the CSI node sends
        from wiros.csi.router_commands import configure_command
        rc, out, err = ssh_exec(clients[0], configure_command(157, 80))
        assert rc == 0, err
        rc, out, _ = ssh_exec(clients[0], "/usr/sbin/wl -i eth6 chanspec")
        assert (rc, out) == (0, "157/80 (0xe29b)\n")
        time.sleep(0.1)
        drain(udp_receiver)
        got = collect(udp_receiver, 1.5)
        assert got["127.0.0.2"] and {d.mac for d in got["127.0.0.2"]} == {AP157_MAC}
        assert {d.chanspec.raw for d in got["127.0.0.2"]} == {0xE29B}
        assert got["127.0.0.3"] and {d.mac for d in got["127.0.0.3"]} == {AP36_MAC}
        assert {d.chan for d in got["127.0.0.3"]} == {42}
    finally:
        for c in clients:
            c.close()


def test_unknown_host_key_is_rejected_by_a_verifying_client(sshd_routers):
    r1, _ = sshd_routers
    c = paramiko.SSHClient()
    c.set_missing_host_key_policy(paramiko.RejectPolicy())          # empty known_hosts
    with pytest.raises(paramiko.SSHException, match="not found in known_hosts"):
        c.connect(r1.host, r1.port, username=r1.user, key_filename=r1.key_path, look_for_keys=False,
                  allow_agent=False, timeout=5)
    c.close()


def test_beacon_over_ssh_is_heard_by_the_other_router(sshd_routers, udp_receiver):
    r1, r2 = sshd_routers
    c1, c2 = r1.ssh_client(), r2.ssh_client()
    try:
        for c in (c1, c2):
            assert ssh_exec(c, "/jffs/csi/setup.sh 157 80 4")[0] == 0
        from wiros.csi.router_commands import beacon_command
        assert ssh_exec(c2, beacon_command(80, 4, 50_000, "11:11:11:77:63:02"))[0] == 0
        time.sleep(0.3)
        drain(udp_receiver)
        got = collect(udp_receiver, 1.5)
        assert "11:11:11:77:63:02" in {d.mac for d in got.get("127.0.0.2", [])}
        assert "11:11:11:77:63:02" not in {d.mac for d in got.get("127.0.0.3", [])}     # never hears itself
        assert ssh_exec(c2, "killall send.sh")[0] == 0
        time.sleep(0.3)
        drain(udp_receiver)
        got = collect(udp_receiver, 1.0)
        assert got.get("127.0.0.2") and {d.mac for d in got["127.0.0.2"]} == {AP157_MAC}
    finally:
        c1.close()
        c2.close()


def test_reboot_drops_ssh_and_udp_then_comes_back_unconfigured(sshd_routers, udp_receiver):
    r1, r2 = sshd_routers
    with r2.ssh_client() as c2:
        assert ssh_exec(c2, "/jffs/csi/setup.sh 36 80 4")[0] == 0
    c = r1.ssh_client()
    assert ssh_exec(c, "/jffs/csi/setup.sh 36 80 4")[0] == 0
    with ControlClient(r1.control) as ctl:
        before = ctl.status()
    try:
        c.exec_command("reboot", timeout=5)
        deadline = time.monotonic() + 5
        while c.get_transport().is_active() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not c.get_transport().is_active()            # the session dropped
    finally:
        c.close()
    time.sleep(0.3)
    with pytest.raises((paramiko.SSHException, OSError)):
        r1.ssh_client(timeout_s=2)                           # refused while down
    drain(udp_receiver)
    got = collect(udp_receiver, 0.8)
    assert "127.0.0.2" not in got and got.get("127.0.0.3")   # r1 silent, r2 unaffected
    deadline = time.monotonic() + 15
    client = None
    while time.monotonic() < deadline:
        try:
            client = r1.ssh_client(timeout_s=2)
            break
        except (paramiko.SSHException, OSError):
            time.sleep(0.2)
    assert client is not None, "router did not come back"
    try:
        rc, out, _ = ssh_exec(client, "/jffs/csi/nexutil -I eth6 -g501")
        assert rc != 0                                       # nexmon firmware unloaded after boot
        rc, out, _ = ssh_exec(client, "sh /jffs/csi/reload.sh && /jffs/csi/nexutil -I eth6 -g501")
        assert (rc, out.splitlines()[-1]) == (0, "0")        # CSI collection off
    finally:
        client.close()
    with ControlClient(r1.control) as ctl:
        after = ctl.status()
    assert after["boot_id"] != before["boot_id"]
    assert after["hardware"]["resets"] == before["hardware"]["resets"] + 1
    assert after["hardware"]["phase_rad"] != before["hardware"]["phase_rad"]
    drain(udp_receiver)
    assert "127.0.0.2" not in collect(udp_receiver, 0.5)


def test_sigterm_stops_sshd_and_frees_the_port(sshd_routers):
    r1, r2 = sshd_routers
    c = r1.ssh_client()
    c.close()
    children = descendants(r1.process.pid)
    assert children, "the router process should run sshd as its child"
    r1.process.terminate()
    assert r1.process.wait(timeout=10) == 0
    for pid in children:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((r1.host, r1.port))                           # port free again
    assert not Path(r1.control).exists()
    # (the UDP source port 5500 is bound with SO_REUSEADDR, so other test runs may hold it too: not checked)


def test_process_refuses_a_non_loopback_destination(tmp_path):
    from sshd_fixture import write_test_scene
    scene = write_test_scene(tmp_path / "s.yaml")
    res = subprocess.run([sys.executable, "-m", "wiros.sim.router", "--id", "r1", "--scene", str(scene),
                          "--udp-dest", "10.10.10.10:5500", "--no-ssh"], capture_output=True, text=True, timeout=60)  # refused
    assert res.returncode == 2 and "10.10.10.10 is not a loopback address" in res.stderr  # message of the refusal
    res = subprocess.run([sys.executable, "-m", "wiros.sim.router", "--id", "r1", "--scene", str(scene),
                          "--address", "0.0.0.0", "--no-ssh"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "not a loopback address" in res.stderr
