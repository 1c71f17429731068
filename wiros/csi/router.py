"""SSH control of a nexmon router (real RT-AC86U or the wiros virtual router), per docs/router_protocol.md.

Security rules this module enforces:

- host keys are verified against ``known_hosts`` (paramiko ``RejectPolicy``); an unknown key is refused unless
  ``trust_new_host_key=True``, and a *changed* key is always refused with :class:`HostKeyMismatch`;
- the password is held only in a private attribute: never logged, never in ``repr`` or in an exception, never on a
  command line (paramiko sends it inside the encrypted SSH session);
- every value put into a command is validated first and then ``shlex.quote``-d, so no parameter can inject a command.

Errors are :class:`~wiros.csi.errors.RouterError` subclasses; the commands come from :mod:`wiros.csi.router_commands`.
:func:`wiros.csi.router_worker.with_retries` retries the transient errors (unreachable, dropped connection, timeout);
the client reconnects lazily.
"""

from __future__ import annotations

import logging
import re
import threading
import time
from pathlib import Path

import paramiko

from wiros.csi.errors import (HostKeyError, HostKeyMismatch, RouterAuthError, RouterCommandError, RouterConnectionLost,
                              RouterError, RouterTimeout, RouterUnreachable, UnknownHostKey)
from wiros.csi.macfilter import MacFilter
from wiros.csi.router_commands import (REBOOT_COMMAND, STOP_BEACON_COMMAND, CsiConfig, beacon_command, check_int,
                                       configure_command, iface_for_channel, scan_command)
from wiros.csi.scanner import ScanResult, parse_scanresults
from wiros.errors import ParameterError

log = logging.getLogger(__name__)

MAX_OUTPUT_BYTES = 1 << 20
_HOST = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?$")
_USER = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,31}$")


class _TrustNewKey(paramiko.MissingHostKeyPolicy):
    """Accept a host *not yet* in known_hosts and record it there (an explicit opt-in)."""

    def __init__(self, known_hosts: str | None) -> None:
        self.known_hosts = known_hosts

    def missing_host_key(self, client: paramiko.SSHClient, hostname: str, key: paramiko.PKey) -> None:
        client.get_host_keys().add(hostname, key.get_name(), key)
        log.warning("trusting new host key %s %s for %s", key.get_name(), key.get_fingerprint().hex(), hostname)
        if self.known_hosts:
            try:
                client.save_host_keys(self.known_hosts)
            except OSError as exc:
                log.warning("could not save host key to %s: %s", self.known_hosts, exc)


class RouterClient:
    """One SSH connection to one router; operations connect lazily. Thread-safe (one command at a time)."""

    def __init__(self, host: str, user: str, *, key_file: str | None = None, password: str | None = None,
                 known_hosts: str | None = None, port: int = 22, trust_new_host_key: bool = False,
                 connect_timeout_s: float = 5.0, command_timeout_s: float = 30.0) -> None:
        if not isinstance(host, str) or not _HOST.match(host):
            raise ParameterError(f"invalid router host {host!r}: expected an IPv4 address or a host name")
        if not isinstance(user, str) or not _USER.match(user):
            raise ParameterError(f"invalid SSH user {user!r}: letters, digits, '.', '_' and '-' only")
        check_int("ssh port", port, 1, 65535)
        if key_file is None and password is None:
            raise ParameterError("router SSH needs a key_file or a password")
        if key_file is not None and not Path(key_file).is_file():
            raise ParameterError(f"SSH key file {key_file} does not exist")
        if known_hosts is not None and not Path(known_hosts).is_file() and not trust_new_host_key:
            raise ParameterError(f"known_hosts file {known_hosts} does not exist")
        if known_hosts is None and not trust_new_host_key:
            raise ParameterError("host key verification needs known_hosts (or trust_new_host_key=True)")
        self.host, self.user, self.port = host, user, port
        self.key_file, self.known_hosts = key_file, known_hosts
        self.trust_new_host_key = bool(trust_new_host_key)
        self.connect_timeout_s, self.command_timeout_s = float(connect_timeout_s), float(command_timeout_s)
        self.__password = password
        self._client: paramiko.SSHClient | None = None
        self._lock = threading.RLock()
        self.last_config: CsiConfig | None = None
        self.beacon_running = False

    def __repr__(self) -> str:
        auth = "key" if self.key_file else "password"
        return f"RouterClient({self.user}@{self.host}:{self.port}, auth={auth})"

    # connection ------------------------------------------------------------------------------------------------
    @property
    def connected(self) -> bool:
        c = self._client
        t = c.get_transport() if c is not None else None
        return bool(t is not None and t.is_active())

    def connect(self) -> None:
        """Open the SSH connection (no-op when already connected)."""
        with self._lock:
            if self.connected:
                return
            self.close()
            client = paramiko.SSHClient()
            if self.known_hosts and Path(self.known_hosts).is_file():
                try:
                    client.load_host_keys(self.known_hosts)
                except (OSError, paramiko.SSHException) as exc:
                    raise HostKeyError(f"cannot read known_hosts {self.known_hosts}: {exc}") from None
            client.set_missing_host_key_policy(_TrustNewKey(self.known_hosts) if self.trust_new_host_key
                                               else paramiko.RejectPolicy())
            where = f"{self.user}@{self.host}:{self.port}"
            try:
                client.connect(self.host, port=self.port, username=self.user, password=self.__password,
                               key_filename=self.key_file, timeout=self.connect_timeout_s,
                               banner_timeout=self.connect_timeout_s, auth_timeout=self.connect_timeout_s,
                               channel_timeout=self.connect_timeout_s, allow_agent=False, look_for_keys=False)
            except paramiko.BadHostKeyException as exc:
                client.close()
                raise HostKeyMismatch(
                    f"host key of {self.host}:{self.port} CHANGED (got {exc.key.get_name()} "
                    f"{exc.key.get_fingerprint().hex()}, known_hosts has {exc.expected_key.get_fingerprint().hex()});"
                    f" refusing to connect. If the router was really re-keyed, remove its entry from "
                    f"{self.known_hosts}") from None
            except paramiko.AuthenticationException:
                client.close()
                raise RouterAuthError(f"authentication failed for {where}") from None
            except paramiko.SSHException as exc:
                client.close()
                if "not found in known_hosts" in str(exc):
                    raise UnknownHostKey(f"host {self.host}:{self.port} is not in known_hosts "
                                         f"{self.known_hosts}; add its key or set trust_new_host_key") from None
                raise RouterUnreachable(f"SSH handshake with {where} failed: {_scrub(exc, self.__password)}") \
                    from None
            except (OSError, EOFError) as exc:
                client.close()
                raise RouterUnreachable(f"cannot connect to {where}: {_scrub(exc, self.__password)}") from None
            self._client = client

    def close(self) -> None:
        with self._lock:
            if self._client is not None:
                try:
                    self._client.close()
                except Exception:  # noqa: BLE001 - closing a broken connection may raise anything
                    pass
                self._client = None

    def __enter__(self) -> "RouterClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # exec ------------------------------------------------------------------------------------------------------
    def run(self, command: str, operation: str, timeout_s: float | None = None,
            ok_stderr: tuple[str, ...] = ()) -> str:
        """Run one (already validated and quoted) command; returns stdout, raises on failure.

        A non-zero exit whose stderr contains one of ``ok_stderr`` counts as success.
        """
        timeout = self.command_timeout_s if timeout_s is None else timeout_s
        with self._lock:
            self.connect()
            assert self._client is not None
            try:
                transport = self._client.get_transport()
                if transport is None or not transport.is_active():
                    raise RouterConnectionLost(f"connection to {self.host} is closed")
                chan = transport.open_session(timeout=self.connect_timeout_s)
                chan.settimeout(0.2)
                chan.exec_command(command)
                out, err = bytearray(), bytearray()
                deadline = time.monotonic() + timeout
                while True:
                    progressed = False
                    while chan.recv_ready():
                        out += chan.recv(65536)[: MAX_OUTPUT_BYTES - len(out)]
                        progressed = True
                    while chan.recv_stderr_ready():
                        err += chan.recv_stderr(65536)[: MAX_OUTPUT_BYTES - len(err)]
                        progressed = True
                    if chan.exit_status_ready() and not chan.recv_ready() and not chan.recv_stderr_ready():
                        break
                    if chan.closed or not transport.is_active():
                        if chan.exit_status_ready():
                            break
                        raise RouterConnectionLost(f"connection to {self.host} dropped during {operation}")
                    if time.monotonic() > deadline:
                        chan.close()
                        raise RouterTimeout(f"router {operation} did not finish within {timeout:.1f} s")
                    if not progressed:
                        time.sleep(0.01)
                status = chan.recv_exit_status()
                chan.close()
            except RouterError:
                if not self.connected:
                    self.close()
                raise
            except (paramiko.SSHException, OSError, EOFError) as exc:
                self.close()
                raise RouterConnectionLost(f"connection to {self.host} lost during {operation}: "
                                           f"{_scrub(exc, self.__password)}") from None
        stdout, stderr = out.decode("utf-8", "replace"), err.decode("utf-8", "replace")
        if status != 0 and not any(s in stderr or s in stdout for s in ok_stderr):
            if status == -1:
                raise RouterConnectionLost(f"connection to {self.host} dropped during {operation} (no exit status)")
            raise RouterCommandError(operation, status, stderr or stdout)
        return stdout

    # operations ------------------------------------------------------------------------------------------------
    def configure(self, channel: int, bw_mhz: int, core_mask: int = 0xF, nss_mask: int = 0xF,
                  mac_filter: MacFilter | str = "") -> str:
        """Receiver mode: capture CSI on ``channel``/``bw_mhz``. Stops any beacon (reload.sh does)."""
        cfg = CsiConfig(channel, bw_mhz, core_mask, nss_mask, str(mac_filter) if mac_filter else "").validate()
        out = self.run(configure_command(channel, bw_mhz, core_mask, nss_mask, mac_filter), "configure")
        self.last_config = cfg
        self.beacon_running = False
        return out

    def start_beacon(self, bw_mhz: int, nss: int, period_us: int, mac: str, iface: str | None = None) -> None:
        """Transmitter mode: inject a frame with addr2 = ``mac`` every ``period_us``."""
        if iface is None:
            iface = iface_for_channel(self.last_config.channel) if self.last_config else "eth6"
        self.run(beacon_command(bw_mhz, nss, period_us, mac, iface), "start_beacon", timeout_s=10.0)
        self.beacon_running = True

    def stop_beacon(self) -> None:
        self.run(STOP_BEACON_COMMAND, "stop_beacon", timeout_s=10.0, ok_stderr=("no process killed",))
        self.beacon_running = False

    def scan(self, iface: str | None = None, settle_s: int = 3, reapply: bool = True) -> ScanResult:
        """Scan for access points; re-applies the last CSI configuration afterwards (a scan leaves monitor mode)."""
        if iface is None:
            iface = iface_for_channel(self.last_config.channel) if self.last_config else "eth6"
        out = self.run(scan_command(iface, settle_s), "scan", timeout_s=settle_s + self.command_timeout_s)
        if reapply and self.last_config is not None:
            c = self.last_config
            self.configure(c.channel, c.bw_mhz, c.core_mask, c.nss_mask, c.mac_filter)
        return parse_scanresults(out)

    def reboot(self) -> None:
        """Reboot the router; the connection drops (that is success)."""
        try:
            self.run(REBOOT_COMMAND, "reboot", timeout_s=10.0)
        except (RouterConnectionLost, RouterTimeout):
            pass
        finally:
            self.close()
            self.last_config = None
            self.beacon_running = False


def _scrub(exc: BaseException, secret: str | None) -> str:
    text = str(exc) or type(exc).__name__
    return text.replace(secret, "***") if secret else text


__all__ = ["RouterClient"]
