"""Reusable fixtures: virtual routers on 127.0.0.x, as separate processes, behind a real sshd (or paramiko).

Use from a test module::

    from sshd_fixture import sshd_routers, udp_receiver, virtual_router_factory  # noqa: F401  (fixtures)

    def test_x(sshd_routers):
        r = sshd_routers[0]          # RouterHandle: host, port, user, key_path, known_hosts, udp_dest, control ...

- ``udp_receiver``: a UDP socket bound to 127.0.0.1 on a free port (timeout 0.2 s); routers send there.
- ``virtual_router_factory``: ``start(n=2, ssh="sshd"|"paramiko"|"none", scene=PATH, udp_dest=(h, p), ...)`` ->
  ``list[RouterHandle]``; every router started is stopped at teardown (SIGTERM, then SIGKILL; bounded).
- ``sshd_routers``: two routers (scene receivers ``r1`` = 127.0.0.2, ``r2`` = 127.0.0.3) behind real sshd,
  sending to ``udp_receiver``. Skips with the reason when ``/usr/sbin/sshd`` is missing or we are not root.

:func:`write_test_scene` writes the small scene these use: two static robots and two APs on 36/80 and 157/80.
"""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from wiros.sim.sshd import descendants, sshd_available

START_TIMEOUT_S = 20.0
STOP_TIMEOUT_S = 5.0

AP36_MAC = "02:00:00:00:01:01"
AP157_MAC = "04:00:00:00:01:02"
TEST_SCENE = f"""\
name: virtual-router-test
walls:
  - {{polygon: [[0, 0], [8, 0], [8, 6], [0, 6]], reflection: -0.4}}
aps:
  - {{id: ap36, mac: "{AP36_MAC}", position: [1, 1], channel: 36, bw_mhz: 80, rate_hz: 10, ssid: lab-36}}
  - {{id: ap157, mac: "{AP157_MAC}", position: [7, 5], channel: 157, bw_mhz: 80, rate_hz: 10, ssid: lab-157}}
robots:
  - {{id: r1, mac: "02:00:00:00:00:01", rx_id: 127.0.0.2, trajectory: {{type: static, pose: [3, 2, 0]}}}}
  - {{id: r2, mac: "02:00:00:00:00:02", rx_id: 127.0.0.3, trajectory: {{type: static, pose: [5, 4, 90]}}}}
"""


def write_test_scene(path: Path) -> Path:
    path.write_text(TEST_SCENE)
    return path


def free_tcp_port(address: str) -> int:
    with socket.socket() as s:
        s.bind((address, 0))
        return s.getsockname()[1]


@dataclass
class RouterHandle:
    """A running ``virtual_router`` process and what a client needs to reach it."""

    router_id: str
    host: str
    port: int
    user: str
    key_path: str
    known_hosts: str
    udp_dest: tuple[str, int]
    control: str
    state_dir: Path
    process: subprocess.Popen
    info: dict = field(default_factory=dict)

    def ssh_client(self, timeout_s: float = 10.0):
        """A connected paramiko client that verifies the host key against ``known_hosts`` (RejectPolicy)."""
        import paramiko
        c = paramiko.SSHClient()
        c.load_host_keys(self.known_hosts)
        c.set_missing_host_key_policy(paramiko.RejectPolicy())
        c.connect(self.host, self.port, username=self.user, key_filename=self.key_path, timeout=timeout_s,
                  banner_timeout=timeout_s, auth_timeout=timeout_s, look_for_keys=False, allow_agent=False)
        return c

    def stop(self) -> None:
        stop_router(self)


def start_router(router_id: str, address: str, udp_dest: tuple[str, int], state_dir: Path, *, scene: Path,
                 ssh: str = "sshd", ssh_port: int | None = None, registry: Path | None = None, seed: int = 0,
                 reboot_s: float = 2.0, time_scale: float = 1.0, extra: list[str] = ()) -> RouterHandle:
    """Start ``python -m wiros.sim.router`` and wait (bounded) for its ready line."""
    port = ssh_port or (free_tcp_port(address) if ssh != "none" else 0)
    cmd = [sys.executable, "-m", "wiros.sim.router", "--id", router_id, "--scene", str(scene), "--address", address,
           "--udp-dest", f"{udp_dest[0]}:{udp_dest[1]}", "--seed", str(seed), "--reboot-s", str(reboot_s),
           "--time-scale", str(time_scale), "--state-dir", str(state_dir),
           {"sshd": "--sshd", "paramiko": "--paramiko", "none": "--no-ssh"}[ssh], *extra]
    if ssh != "none":
        cmd += ["--ssh-port", str(port)]
    if registry is not None:
        cmd += ["--registry", str(registry)]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ready, _, _ = select.select([proc.stdout], [], [], START_TIMEOUT_S)
    line = proc.stdout.readline() if ready else b""
    if not line:
        _terminate(proc)
        err = proc.stderr.read().decode(errors="replace")[-2000:]
        raise RuntimeError(f"virtual router {router_id} did not start: {err}")
    info = json.loads(line)
    return RouterHandle(router_id, info.get("host", address), int(info.get("port", 0)), info.get("user", ""),
                        info.get("key_path", ""), info.get("known_hosts", ""), udp_dest, info["control"],
                        state_dir, proc, info)


def _terminate(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            for pid in descendants(proc.pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            proc.kill()
            proc.wait(timeout=STOP_TIMEOUT_S)
    for stream in (proc.stdout, proc.stderr):
        if stream is not None:
            stream.close()


def stop_router(handle: RouterHandle) -> None:
    _terminate(handle.process)


@pytest.fixture
def udp_receiver():
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.2)
    yield sock
    sock.close()


@pytest.fixture
def virtual_router_factory(tmp_path):
    handles: list[RouterHandle] = []
    scene_path = write_test_scene(tmp_path / "scene.yaml")
    registry = tmp_path / "registry"

    def start(n: int = 2, *, ssh: str = "sshd", udp_dest: tuple[str, int] = ("127.0.0.1", 5500),
              scene: Path | None = None, ids: list[str] | None = None, addresses: list[str] | None = None,
              **kw) -> list[RouterHandle]:
        if ssh == "sshd":
            reason = sshd_available()
            if reason:
                pytest.skip(f"real sshd unavailable: {reason}")
        ids = ids or [f"r{i + 1}" for i in range(n)]
        addresses = addresses or [f"127.0.0.{i + 2}" for i in range(n)]
        out = []
        for rid, addr in zip(ids, addresses):
            h = start_router(rid, addr, udp_dest, tmp_path / f"router-{rid}", scene=scene or scene_path, ssh=ssh,
                             registry=registry, **kw)
            handles.append(h)
            out.append(h)
        return out

    yield start
    for h in handles:
        stop_router(h)


@pytest.fixture
def sshd_routers(virtual_router_factory, udp_receiver):
    return virtual_router_factory(2, ssh="sshd", udp_dest=udp_receiver.getsockname())
