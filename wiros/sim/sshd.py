"""A real OpenSSH ``sshd`` on a loopback address in front of a virtual router.

:class:`SshdServer` writes, in its own directory: a host key, a client key pair with its ``authorized_keys``,
``known_hosts`` (the host key, ``[127.0.0.x]:PORT`` form, for clients that verify host keys) and an ``sshd_config``
that listens only on the router's address, allows only public-key login as root, and forces every session into
``<this python> -S -I ssh_exec.py --control SOCKET``, which relays ``SSH_ORIGINAL_COMMAND`` to the router process. sshd runs in
the foreground (``-D``) as a child of the router process; ``stop()`` ends it and its session processes.

sshd needs its privilege-separation directory ``/run/sshd``; it is created if missing (root only). Without root or
without ``/usr/sbin/sshd`` :class:`SshdUnavailable` is raised (tests skip on it).
"""

from __future__ import annotations

import os
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from wiros.errors import WirosError
from wiros.procs import descendant_pids as descendants

SSHD = "/usr/sbin/sshd"
PRIVSEP_DIR = "/run/sshd"
START_TIMEOUT_S = 10.0
STOP_TIMEOUT_S = 3.0


class SshdUnavailable(WirosError):
    """sshd cannot run here (not installed, not root, or it failed to start)."""


@dataclass(frozen=True)
class KeyFiles:
    host_key: Path
    host_key_pub: Path
    client_key: Path
    client_key_pub: Path
    authorized_keys: Path
    known_hosts: Path


def _keygen(path: Path, comment: str) -> None:
    if path.exists():
        return
    if shutil.which("ssh-keygen"):
        subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-C", comment, "-f", str(path)], check=True,
                       stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=20)
    else:                                   # paramiko cannot create ed25519 keys
        import paramiko
        key = paramiko.RSAKey.generate(2048)
        key.write_private_key_file(str(path))
        path.with_name(path.name + ".pub").write_text(f"{key.get_name()} {key.get_base64()} {comment}\n")
    os.chmod(path, 0o600)


def ensure_keys(directory: Path) -> KeyFiles:
    """Create (once) the host key, the client key and ``authorized_keys`` in ``directory``."""
    directory.mkdir(parents=True, exist_ok=True)
    os.chmod(directory, 0o700)
    host, client = directory / "ssh_host_key", directory / "client_key"
    _keygen(host, "wiros-virtual-router-host")
    _keygen(client, "wiros-virtual-router-client")
    auth = directory / "authorized_keys"
    if not auth.exists():
        auth.write_text((directory / "client_key.pub").read_text())
        os.chmod(auth, 0o600)
    return KeyFiles(host, directory / "ssh_host_key.pub", client, directory / "client_key.pub", auth,
                    directory / "known_hosts")


def known_hosts_line(address: str, port: int, host_key_pub: Path) -> str:
    """The known_hosts entry of a host key (``[addr]:port`` unless the port is 22)."""
    kind, blob = host_key_pub.read_text().split()[:2]
    name = address if port == 22 else f"[{address}]:{port}"
    return f"{name} {kind} {blob}\n"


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
        from wiros.sim.router import require_loopback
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
