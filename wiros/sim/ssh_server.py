"""An in-process SSH server (paramiko) for the virtual router: the fallback when no real sshd is available.

Each ``exec`` request runs its command string through :func:`wiros.sim.shell.run_command` against the router, and
returns stdout, stderr and the exit status like sshd + the router's shell would. Authentication: public key (the
generated client key, or any key listed in ``authorized_keys``) and, if a password is set, password. The host key
is exported in known_hosts format so clients verify it (:func:`wiros.sim.sshd.ensure_keys`).

Paramiko pitfall: the exec output must be sent from the connection thread after ``check_channel_exec_request``
has returned True, not from inside it, or the client sees the channel closed.
"""

from __future__ import annotations

import hmac
import socket
import threading
from pathlib import Path
from typing import Any

import paramiko

from wiros.sim.router import require_loopback
from wiros.sim.sshd import KeyFiles, ensure_keys, known_hosts_line

EXEC_WAIT_S = 10.0
MAX_CONNECTIONS = 32


class _ServerInterface(paramiko.ServerInterface):
    def __init__(self, owner: "ParamikoRouterServer") -> None:
        self.owner = owner
        self.command: str | None = None
        self.exec_event = threading.Event()

    def get_allowed_auths(self, username: str) -> str:
        return "publickey,password" if self.owner.password else "publickey"

    def check_auth_password(self, username: str, password: str) -> int:
        ok = (self.owner.password is not None and username == self.owner.user
              and hmac.compare_digest(password.encode(), self.owner.password.encode()))
        return paramiko.AUTH_SUCCESSFUL if ok else paramiko.AUTH_FAILED

    def check_auth_publickey(self, username: str, key: paramiko.PKey) -> int:
        ok = username == self.owner.user and (key.get_name(), key.get_base64()) in self.owner.authorized
        return paramiko.AUTH_SUCCESSFUL if ok else paramiko.AUTH_FAILED

    def check_channel_request(self, kind: str, chanid: int) -> int:
        return paramiko.OPEN_SUCCEEDED if kind == "session" else paramiko.OPEN_FAILED_ADMINISTRATIVELY_PROHIBITED

    def check_channel_exec_request(self, channel: paramiko.Channel, command: bytes) -> bool:
        if self.command is not None:
            return False
        self.command = command.decode("utf-8", "replace")
        self.exec_event.set()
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
        return {"host": self.address, "port": self.port, "user": self.user, "key_path": str(self.keys.client_key),
                "known_hosts": str(self.keys.known_hosts), "password": self.password}

    def start(self) -> None:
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
            chan = transport.accept(timeout=EXEC_WAIT_S)
            if chan is None or not iface.exec_event.wait(EXEC_WAIT_S):
                return
            from wiros.sim.shell import run_command
            res = run_command(iface.command or "", self.router,
                              cancelled=lambda: chan.closed or self._stop.is_set() or not transport.is_active())
            if res.rc == 255 and not getattr(self.router, "online", True):
                return                                   # rebooting: drop the session like the real router
            try:
                if res.stdout:
                    chan.sendall(res.stdout.encode())
                if res.stderr:
                    chan.sendall_stderr(res.stderr.encode())
                chan.send_exit_status(res.rc)
                chan.shutdown_write()
                chan.close()
            except (OSError, EOFError, paramiko.SSHException):
                pass
        finally:
            transport.close()
            with self._lock:
                self._transports.discard(transport)

    def stop(self) -> None:
        """Refuse new connections and drop the open ones."""
        self._stop.set()
        with self._lock:
            sock, self._sock = self._sock, None
            transports = list(self._transports)
        if sock is not None:
            sock.close()
        for t in transports:
            t.close()
        for t in self._threads:
            t.join(timeout=2)
