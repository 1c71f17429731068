"""The control protocol of a virtual router process: JSON lines over a Unix socket, served and called.

Request ``{"method": "set_chanspec", "params": {"iface": "eth6", "chanspec": 53403}}``; reply ``{"result": ...}`` or
``{"error": {"type": "CommandError", "message": "...", "rc": 1}}``. The methods are :data:`API_METHODS` of
:class:`~wiros.sim.router_state.VirtualRouter`, plus ``exec``, which runs a whole command string through
:mod:`wiros.sim.shell` in the router process (what the sshd ``ForceCommand``, ``ssh_exec.py``, sends).
:class:`CsiParams` and :class:`ScanEntry` values travel tagged (:func:`to_json` / :func:`from_json`).
"""

from __future__ import annotations

import json
import os
import socket
import socketserver
import threading
from dataclasses import asdict
from typing import Any, Callable

from wiros.errors import ParameterError, WirosError
from wiros.sim.errors import CommandError, RouterOffline
from wiros.sim.router_state import CsiParams, ScanEntry, VirtualRouter
from wiros.sim.shell import run_command

API_METHODS = frozenset({
    "reload_firmware", "wl_up", "wl_radio", "wl_country", "wl_monitor", "set_chanspec", "get_chanspec", "ifconfig",
    "scan", "scan_results", "set_csi_params", "get_csi_collect", "beacon_start", "beacon_stop", "beacon_running",
    "reboot", "uptime_s", "get_boot_id", "status", "exec",
})



def to_json(value: Any) -> Any:
    """A method's argument or result as JSON-able data: :class:`ScanEntry` and :class:`CsiParams` tagged, lists
    element by element (inverse of :func:`from_json`)."""
    if isinstance(value, list):
        return [to_json(v) for v in value]
    if isinstance(value, ScanEntry):
        return {"__scan__": asdict(value)}
    if isinstance(value, CsiParams):
        return {"__csi_b64__": value.to_base64()}
    return value


def from_json(value: Any) -> Any:
    """Decode what :func:`to_json` encoded."""
    if isinstance(value, list):
        return [from_json(v) for v in value]
    if isinstance(value, dict) and "__scan__" in value:
        return ScanEntry(**value["__scan__"])
    if isinstance(value, dict) and "__csi_b64__" in value:
        return CsiParams.from_base64(value["__csi_b64__"])
    return value


class ControlServer:
    """Serves :data:`API_METHODS` of a router on a Unix socket: one JSON object per line each way.

    Request ``{"method": "set_chanspec", "params": {"iface": "eth6", "chanspec": 53403}}``; reply
    ``{"result": ...}`` or ``{"error": {"type": "CommandError", "message": "...", "rc": 1}}``. ``exec`` runs a whole
    command string through :mod:`wiros.sim.shell` in this process and returns ``{stdout, stderr, rc}``.
    """

    MAX_LINE = 65536

    def __init__(self, router: VirtualRouter, path: str | os.PathLike) -> None:
        self.router = router
        self.path = str(path)
        if os.path.exists(self.path):
            os.unlink(self.path)
        server = self

        class Handler(socketserver.StreamRequestHandler):
            timeout = 30

            def handle(self) -> None:
                while True:
                    try:
                        line = self.rfile.readline(server.MAX_LINE)
                    except OSError:
                        return
                    if not line:
                        return
                    reply = server.dispatch(line)
                    try:
                        self.wfile.write((json.dumps(reply) + "\n").encode())
                    except OSError:
                        return

        class Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
            daemon_threads = True

        self._server = Server(self.path, Handler)
        os.chmod(self.path, 0o600)
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.1},
                                        daemon=True, name="control")

    def start(self) -> "ControlServer":
        """Serve in a daemon thread; returns self."""
        self._thread.start()
        return self

    def dispatch(self, line: bytes) -> dict:
        """One request line -> its reply object; never raises."""
        try:
            req = json.loads(line)
            method = req["method"]
            params = req.get("params") or {}
            if method not in API_METHODS or not isinstance(params, dict):
                raise ParameterError(f"unknown control method {method!r}")
            params = {str(k): from_json(v) for k, v in params.items()}
            if method == "exec":
                res = run_command(str(params["command"]), self.router)
                return {"result": {"stdout": res.stdout, "stderr": res.stderr, "rc": res.rc}}
            return {"result": to_json(getattr(self.router, method)(**params))}
        except CommandError as exc:
            return {"error": {"type": "CommandError", "message": exc.message, "rc": exc.rc}}
        except RouterOffline as exc:
            return {"error": {"type": "RouterOffline", "message": str(exc), "rc": 255}}
        except (ValueError, KeyError, TypeError, WirosError) as exc:
            return {"error": {"type": "BadRequest", "message": str(exc), "rc": 2}}
        except Exception as exc:  # never let a request kill the control server
            return {"error": {"type": "InternalError", "message": f"virtual router: internal error: {exc!r}",
                              "rc": 1}}

    def close(self) -> None:
        """Stop serving and remove the socket file."""
        self._server.shutdown()
        self._server.server_close()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass


class ControlClient:
    """The router API (:data:`API_METHODS`) over a control socket; errors come back typed."""

    def __init__(self, path: str, timeout_s: float = 40.0) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        try:
            self.sock.connect(path)
        except OSError as exc:
            self.sock.close()
            raise RouterOffline(f"control socket {path}: {exc.strerror or exc}") from None
        self._rfile = self.sock.makefile("rb")

    def call(self, method: str, **params: Any) -> Any:
        """Call a router method; raises :class:`CommandError` or :class:`RouterOffline` as the router did."""
        params = {k: to_json(v) for k, v in params.items()}
        try:
            self.sock.sendall((json.dumps({"method": method, "params": params}) + "\n").encode())
            line = self._rfile.readline(1 << 20)
        except OSError as exc:
            raise RouterOffline(f"control socket {self.path}: {exc}") from None
        if not line:
            raise RouterOffline(f"control socket {self.path}: connection closed")
        reply = json.loads(line)
        if "error" in reply:
            err = reply["error"]
            if err["type"] == "RouterOffline":
                raise RouterOffline(err["message"])
            raise CommandError(err["message"], int(err.get("rc", 1)))
        return from_json(reply["result"])

    def __getattr__(self, name: str) -> Callable[..., Any]:
        if name in API_METHODS:
            return lambda **kw: self.call(name, **kw)
        raise AttributeError(name)

    def close(self) -> None:
        self._rfile.close()
        self.sock.close()

    def __enter__(self) -> "ControlClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

