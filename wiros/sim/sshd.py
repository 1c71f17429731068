"""A real OpenSSH ``sshd`` on a loopback address in front of a virtual router.

:class:`SshdServer` writes, in its own directory: the keys of :mod:`wiros.sim.ssh_keys` (a host key, a client key
pair with its ``authorized_keys``, ``known_hosts`` in ``[127.0.0.x]:PORT`` form for clients that verify host keys)
and an ``sshd_config`` that listens only on the router's address, allows only public-key login as root, and forces
every session into ``<this python> -S -I ssh_exec.py --control SOCKET``, which relays ``SSH_ORIGINAL_COMMAND`` to the
router process. sshd runs in the foreground (``-D``) as a child of the router process; ``stop()`` ends it and its
session processes.

sshd needs its privilege-separation directory ``/run/sshd``; it is created if missing (root only). Without root or
without ``/usr/sbin/sshd`` :class:`SshdUnavailable` is raised (tests skip on it).
"""

from __future__ import annotations

import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from wiros.procs import descendant_pids as descendants
from wiros.sim.errors import SshdUnavailable
from wiros.sim.netutil import require_loopback
from wiros.sim.ssh_keys import ensure_keys, known_hosts_line

SSHD = "/usr/sbin/sshd"
PRIVSEP_DIR = "/run/sshd"
START_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 3.0


def sshd_available() -> str | None:
    """None if a real sshd can run here, else the reason it cannot."""
    if not os.path.exists(SSHD):
        return f"{SSHD} is not installed (apt-get install openssh-server)"
    if os.geteuid() != 0:
        return "sshd on loopback needs root (privilege separation)"
    return None


class SshdServer:
    """One sshd for one virtual router. ``start()``/``stop()`` may repeat (a reboot); keys persist across them."""

    def __init__(self, directory: str | Path, address: str, port: int, control_path: str, *,
                 python: str = sys.executable) -> None:
        self.dir = Path(directory)
        self.address = require_loopback(address, "sshd listen address")
        self.port = int(port)
        self.control_path = str(control_path)
        self.python = python
        self.proc: subprocess.Popen | None = None
        self.keys = ensure_keys(self.dir)
        self.config = self.dir / "sshd_config"
        self.log = self.dir / "sshd.log"

    def info(self) -> dict:
        """How a client connects: host, port, user, client key and known_hosts paths."""
        return {"host": self.address, "port": self.port, "user": "root", "key_path": str(self.keys.client_key),
                "known_hosts": str(self.keys.known_hosts), "password": None}

    def _write_config(self) -> None:
        # a stdlib-only forwarder run without site: ~15 ms per command instead of a full interpreter start-up
        forwarder = str(Path(__file__).with_name("ssh_exec.py").resolve())
        force = " ".join(shlex.quote(a) for a in (self.python, "-S", "-I", forwarder, "--control",
                                                  self.control_path))
        d = self.dir.resolve()
        self.config.write_text("\n".join([
            f"Port {self.port}",
            f"ListenAddress {self.address}",
            f"HostKey {d / 'ssh_host_key'}",
            f"AuthorizedKeysFile {d / 'authorized_keys'}",
            f"PidFile {d / 'sshd.pid'}",
            "PermitRootLogin prohibit-password",
            "AllowUsers root",
            "PubkeyAuthentication yes",
            "PasswordAuthentication no",
            "KbdInteractiveAuthentication no",
            "UsePAM no",
            "StrictModes no",
            "PermitTTY no",
            "X11Forwarding no",
            "AllowTcpForwarding no",
            "AllowAgentForwarding no",
            "PermitTunnel no",
            "PermitUserEnvironment no",
            "PrintMotd no",
            "UseDNS no",
            "MaxStartups 64",
            # bash sources ~/.bashrc for ssh commands only at shell level 1; the account's rc files are not the
            # router's business and cost ~0.5 s per command on a pyenv host
            "SetEnv SHLVL=1",
            "LogLevel ERROR",
            f"ForceCommand {force}",
            "",
        ]))

    def start(self) -> None:
        """Start sshd and wait (bounded) until it greets; raises :class:`SshdUnavailable`."""
        if self.proc is not None and self.proc.poll() is None:
            return
        reason = sshd_available()
        if reason:
            raise SshdUnavailable(reason)
        os.makedirs(PRIVSEP_DIR, mode=0o755, exist_ok=True)
        self._write_config()
        self.keys.known_hosts.write_text(known_hosts_line(self.address, self.port, self.keys.host_key_pub))
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen([SSHD, "-D", "-e", "-f", str(self.config)], stdin=subprocess.DEVNULL,
                                         stdout=log, stderr=log, start_new_session=True)
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                tail = self.log.read_text(errors="replace")[-800:]
                self.proc = None
                raise SshdUnavailable(f"sshd exited at start: {tail.strip()}")
            try:
                with socket.create_connection((self.address, self.port), timeout=0.5) as s:
                    if s.recv(4).startswith(b"SSH-"):
                        return
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise SshdUnavailable(f"sshd did not listen on {self.address}:{self.port} within {START_TIMEOUT_S} s")

    def stop(self) -> None:
        """End sshd and every session process under it (the sessions drop, like a router going down)."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        if proc.poll() is None:
            victims = descendants(proc.pid)
            for pid in [proc.pid] + victims:
                try:
                    os.kill(pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
            try:
                proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=STOP_TIMEOUT_S)
            for pid in victims:
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
