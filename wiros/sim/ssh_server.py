"""An in-process SSH server (paramiko) for the virtual router: the fallback when no real sshd is available.

Each ``exec`` request runs its command string through :func:`wiros.sim.shell.run_command` against the router, and
returns stdout, stderr and the exit status like sshd + the router's shell would. Authentication: public key (the
generated client key, or any key listed in ``authorized_keys``) and, if a password is set, password. The host key
is exported in known_hosts format so clients verify it (:func:`wiros.sim.ssh_keys.ensure_keys`).

Paramiko pitfall: the exec output must be sent from the connection thread after ``check_channel_exec_request``
has returned True, not from inside it, or the client sees the channel closed.
"""

from __future__ import annotations

import hmac
import socket
import threading
import time
from pathlib import Path
from typing import Any

import paramiko
from paramiko.common import AUTH_FAILED, AUTH_SUCCESSFUL, OPEN_FAILED_ADMINISTRATIVELY_PROHIBITED, OPEN_SUCCEEDED

from wiros.sim.netutil import require_loopback
from wiros.sim.shell import run_command
from wiros.sim.ssh_keys import KeyFiles, ensure_keys, known_hosts_line

EXEC_WAIT_S = 10.0
IDLE_TIMEOUT_S = 600.0
MAX_CONNECTIONS = 32


class _ServerInterface(paramiko.ServerInterface):
    def __init__(self, owner: "ParamikoRouterServer") -> None:
        self.owner = owner
        self.commands: dict[int, str] = {}
        self.exec_events: dict[int, threading.Event] = {}
        self._lock = threading.Lock()

    def exec_event(self, chanid: int) -> threading.Event:
        with self._lock:
            return self.exec_events.setdefault(chanid, threading.Event())

    def get_allowed_auths(self, username: str) -> str:
        return "publickey,password" if self.owner.password else "publickey"

    def check_auth_password(self, username: str, password: str) -> int:
        ok = (self.owner.password is not None and username == self.owner.user
              and hmac.compare_digest(password.encode(), self.owner.password.encode()))
        return AUTH_SUCCESSFUL if ok else AUTH_FAILED

    def check_auth_publickey(self, username: str, key: paramiko.PKey) -> int:
        ok = username == self.owner.user and (key.get_name(), key.get_base64()) in self.owner.authorized
        return AUTH_SUCCESSFUL if ok else AUTH_FAILED

    def check_channel_request(self, kind: str, chanid: int) -> int:
        return OPEN_SUCCEEDED if kind == "session" else OPEN_FAILED_ADMINISTRATIVELY_PROHIBITED

    def check_channel_exec_request(self, channel: paramiko.Channel, command: bytes) -> bool:
        if channel.get_id() in self.commands:
            return False
        self.commands[channel.get_id()] = command.decode("utf-8", "replace")
        self.exec_event(channel.get_id()).set()
        return True

    def check_channel_shell_request(self, channel: paramiko.Channel) -> bool:
        return False


class ParamikoRouterServer:
    """SSH for one virtual router on ``address:port`` (loopback only). ``start()``/``stop()`` may repeat (reboot)."""

    def __init__(self, router: Any, address: str, port: int, key_dir: str | Path, *, user: str = "admin",
                 password: str | None = None) -> None:
        self.router = router
        self.address = require_loopback(address, "SSH bind address")
        self.port = int(port)
        self.user = user
        self.password = password
        self.keys: KeyFiles = ensure_keys(Path(key_dir))
        self.host_key = paramiko.PKey.from_path(str(self.keys.host_key))
        self.authorized = {tuple(line.split()[:2]) for line in self.keys.authorized_keys.read_text().splitlines()
                           if line.strip() and not line.startswith("#")}
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._transports: set[paramiko.Transport] = set()
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()

    def info(self) -> dict:
        """How a client connects: host, port, user, client key and known_hosts paths, password."""
        return {"host": self.address, "port": self.port, "user": self.user, "key_path": str(self.keys.client_key),
                "known_hosts": str(self.keys.known_hosts), "password": self.password}

    def start(self) -> None:
        """Listen and serve in daemon threads (no-op if already serving)."""
        with self._lock:
            if self._sock is not None:
                return
            self._stop.clear()
            sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((self.address, self.port))
            self.port = sock.getsockname()[1]
            sock.listen(16)
            sock.settimeout(0.2)
            self._sock = sock
            self.keys.known_hosts.write_text(known_hosts_line(self.address, self.port, self.keys.host_key_pub))
            t = threading.Thread(target=self._accept_loop, args=(sock,), daemon=True, name="ssh-accept")
            self._threads = [t]
            t.start()

    def _accept_loop(self, sock: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            with self._lock:
                if len(self._transports) >= MAX_CONNECTIONS:
                    conn.close()
                    continue
            t = threading.Thread(target=self._serve, args=(conn,), daemon=True, name="ssh-conn")
            t.start()

    def _serve(self, conn: socket.socket) -> None:
        """One connection: any number of sessions, each one exec (like sshd with a ForceCommand)."""
        transport = paramiko.Transport(conn)
        with self._lock:
            self._transports.add(transport)
        try:
            transport.add_server_key(self.host_key)
            iface = _ServerInterface(self)
            try:
                transport.start_server(server=iface)
            except (paramiko.SSHException, EOFError, OSError):
                return
            idle_deadline = time.monotonic() + IDLE_TIMEOUT_S
            while transport.is_active() and not self._stop.is_set() and time.monotonic() < idle_deadline:
                chan = transport.accept(timeout=0.2)
                if chan is None:
                    continue
                idle_deadline = time.monotonic() + IDLE_TIMEOUT_S
                threading.Thread(target=self._session, args=(transport, iface, chan), daemon=True,
                                 name="ssh-session").start()
        finally:
            transport.close()
            with self._lock:
                self._transports.discard(transport)

    def _session(self, transport: paramiko.Transport, iface: _ServerInterface, chan: paramiko.Channel) -> None:
        try:
            if not iface.exec_event(chan.get_id()).wait(EXEC_WAIT_S):
                return
            command = iface.commands.get(chan.get_id(), "")
            res = run_command(command, self.router,
                              cancelled=lambda: chan.closed or self._stop.is_set() or not transport.is_active())
            if res.rc == 255 and not getattr(self.router, "online", True):
                transport.close()                         # rebooting: drop the connection like the real router
                return
            if res.stdout:
                chan.sendall(res.stdout.encode())
            if res.stderr:
                chan.sendall_stderr(res.stderr.encode())
            chan.send_exit_status(res.rc)
            chan.shutdown_write()
        except (OSError, EOFError, paramiko.SSHException):
            pass
        finally:
            chan.close()

    def stop(self) -> None:
        """Refuse new connections and drop the open ones."""
        self._stop.set()
        with self._lock:
            sock, self._sock = self._sock, None
            transports = list(self._transports)
        if sock is not None:
            sock.close()
        for transport in transports:
            transport.close()
        for t in self._threads:
            t.join(timeout=2)
