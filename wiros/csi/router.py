"""SSH control of a nexmon router (real RT-AC86U or the wiros virtual router), per docs/router_protocol.md.

Security rules this module enforces:

- host keys are verified against ``known_hosts`` (paramiko ``RejectPolicy``); an unknown key is refused unless
  ``trust_new_host_key=True``, and a *changed* key is always refused with :class:`HostKeyMismatch`;
- the password is held only in a private attribute: never logged, never in ``repr`` or in an exception, never on a
  command line (paramiko sends it inside the encrypted SSH session);
- every value put into a command is validated first and then ``shlex.quote``-d, so no parameter can inject a command.

Errors are :class:`~wiros.csi.errors.RouterError` subclasses. :func:`with_retries` retries the transient ones
(unreachable, dropped connection, timeout) with bounded exponential backoff and jitter; the client reconnects lazily.
"""

from __future__ import annotations

import base64
import queue
import logging
import random
import re
import shlex
import struct
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, TypeVar

import paramiko

from wiros.csi.channels import encode_chanspec, validate_channel
from wiros.csi.errors import RouterError
from wiros.csi.macfilter import MacFilter, parse_mac
from wiros.csi.scanner import ScanResult, parse_scanresults
from wiros.errors import ParameterError

log = logging.getLogger(__name__)

CSI_DIR = "/jffs/csi"
WL = "/usr/sbin/wl"
IFCONFIG = "/sbin/ifconfig"
CSI_DELAY_US = 0x50
MAX_OUTPUT_BYTES = 1 << 20
T = TypeVar("T")
_HOST = re.compile(r"^(?=.{1,253}$)[A-Za-z0-9](?:[A-Za-z0-9.-]*[A-Za-z0-9])?$")
_USER = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9._-]{0,31}$")


# --- errors --------------------------------------------------------------------------------------------------------

class RouterUnreachable(RouterError):
    """No TCP/SSH connection could be made (refused, no route, connect timeout)."""


class RouterAuthError(RouterError):
    """The router rejected the credentials."""


class HostKeyError(RouterError):
    """The router's host key could not be verified."""


class UnknownHostKey(HostKeyError):
    """The host is not in known_hosts and trusting new keys is off."""


class HostKeyMismatch(HostKeyError):
    """The host key differs from the one in known_hosts: possible man-in-the-middle; never accepted."""


class RouterConnectionLost(RouterError):
    """The SSH connection dropped while a command was running (or before it could start)."""


class RouterTimeout(RouterError):
    """A command did not finish within its timeout."""


class RouterCommandError(RouterError):
    """A router command exited non-zero; ``exit_status`` and ``stderr`` say why."""

    def __init__(self, operation: str, exit_status: int, stderr: str) -> None:
        self.operation, self.exit_status, self.stderr = operation, exit_status, stderr
        detail = stderr.strip()[-500:] or "(no stderr)"
        super().__init__(f"router {operation} failed with exit status {exit_status}: {detail}")


TRANSIENT_ERRORS: tuple[type[RouterError], ...] = (RouterUnreachable, RouterConnectionLost, RouterTimeout)


# --- command construction (pure, unit-testable) --------------------------------------------------------------------

def _check_int(name: str, value: object, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(f"{name} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ParameterError(f"{name} {value} out of range {lo}..{hi}")
    return value


def iface_for_channel(channel: int) -> str:
    """``eth6`` (5 GHz radio) for channels >= 32, else ``eth5`` (2.4 GHz)."""
    return "eth6" if channel >= 32 else "eth5"


def chanspec_arg(channel: int, bw_mhz: int) -> str:
    """The ``wl chanspec`` argument: ``CH`` at 20 MHz, ``CH/BW`` at 5 GHz, ``CHl``/``CHu`` for 2.4 GHz 40 MHz."""
    validate_channel(channel, bw_mhz)
    if bw_mhz == 20:
        return str(channel)
    if channel <= 14:
        sideband = (encode_chanspec(channel, bw_mhz) >> 8) & 0x7
        return f"{channel}{'l' if sideband == 0 else 'u'}"
    return f"{channel}/{bw_mhz}"


def csi_params(channel: int, bw_mhz: int, core_mask: int = 0xF, nss_mask: int = 0xF,
               mac_filter: MacFilter | str = "") -> bytes:
    """The 34-byte nexmon CSI parameter struct (what ``makecsiparams`` builds) for ``nexutil -s500``."""
    validate_channel(channel, bw_mhz)
    _check_int("core_mask", core_mask, 1, 0xF)
    _check_int("nss_mask", nss_mask, 1, 0xF)
    filt = mac_filter if isinstance(mac_filter, MacFilter) else MacFilter.parse(mac_filter)
    entry = filt.hardware_entry()
    macs = (entry or b"").ljust(4 * 6, b"\0")
    return struct.pack("<HBBBBH24sH", encode_chanspec(channel, bw_mhz), 1, (nss_mask << 4) | core_mask, 0, 0,
                       1 if entry else 0, macs, CSI_DELAY_US)


def configure_command(channel: int, bw_mhz: int, core_mask: int = 0xF, nss_mask: int = 0xF,
                      mac_filter: MacFilter | str = "") -> str:
    """The receiver-mode configuration command (one exec, steps joined with ``&&``)."""
    b64 = base64.b64encode(csi_params(channel, bw_mhz, core_mask, nss_mask, mac_filter)).decode("ascii")
    q = shlex.quote
    iface = q(iface_for_channel(channel))
    steps = [
        f"sh {CSI_DIR}/reload.sh",
        f"{WL} -i {iface} up",
        f"{WL} -i {iface} radio on",
        f"{WL} -i {iface} country UG",
        f"{WL} -i {iface} monitor 1",
        f"{IFCONFIG} {iface} up",
        f"{WL} -i {iface} chanspec {q(chanspec_arg(channel, bw_mhz))}",
        f"{CSI_DIR}/nexutil -I {iface} -s500 -b -l38 -v {q(b64)}",
    ]
    return " && ".join(steps)


def beacon_command(bw_mhz: int, nss: int, period_us: int, mac: str, iface: str = "eth6") -> str:
    """Start the beacon injector in the background (returns at once; its output goes to /dev/null)."""
    if bw_mhz not in (20, 40, 80):
        raise ParameterError(f"beacon bandwidth must be 20, 40 or 80 MHz, got {bw_mhz!r}")
    if iface not in ("eth5", "eth6"):
        raise ParameterError(f"interface must be eth5 or eth6, got {iface!r}")
    _check_int("beacon nss", nss, 1, 4 if iface == "eth6" else 3)
    _check_int("beacon period_us", period_us, 1000, 60_000_000)
    octets = [f"{b:02x}" for b in parse_mac(mac)]
    args = " ".join(shlex.quote(a) for a in [str(bw_mhz), str(nss), str(period_us), iface, *octets])
    return f"{CSI_DIR}/send.sh {args} </dev/null >/dev/null 2>&1 &"


STOP_BEACON_COMMAND = "killall send.sh"
REBOOT_COMMAND = "reboot"


def scan_command(iface: str = "eth6", settle_s: int = 3) -> str:
    if iface not in ("eth5", "eth6"):
        raise ParameterError(f"interface must be eth5 or eth6, got {iface!r}")
    _check_int("scan settle_s", settle_s, 0, 60)
    i = shlex.quote(iface)
    return f"{WL} -i {i} scan && sleep {settle_s} && {WL} -i {i} scanresults"


# --- client --------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class CsiConfig:
    """A receiver configuration as applied to the router."""

    channel: int
    bw_mhz: int
    core_mask: int = 0xF
    nss_mask: int = 0xF
    mac_filter: str = ""

    def validate(self) -> "CsiConfig":
        csi_params(self.channel, self.bw_mhz, self.core_mask, self.nss_mask, self.mac_filter)
        return self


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
        _check_int("ssh port", port, 1, 65535)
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


# --- retries -------------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class RetryPolicy:
    """Bounded exponential backoff: delay_k = min(max_delay, base * 2^k) * (1 + jitter * U[-1, 1])."""

    attempts: int = 5
    base_delay_s: float = 0.5
    max_delay_s: float = 10.0
    jitter: float = 0.3

    def delay_s(self, attempt: int, rng: Callable[[], float] = random.random) -> float:
        d = min(self.max_delay_s, self.base_delay_s * (2 ** attempt))
        return max(0.0, d * (1.0 + self.jitter * (2.0 * rng() - 1.0)))


def with_retries(fn: Callable[[], T], policy: RetryPolicy = RetryPolicy(), *, client: RouterClient | None = None,
                 sleep: Callable[[float], object] = time.sleep,
                 on_retry: Callable[[int, RouterError, float], None] | None = None,
                 should_stop: Callable[[], bool] = lambda: False,
                 rng: Callable[[], float] = random.random) -> T:
    """Call ``fn``; on a transient :class:`RouterError` close ``client`` (so the next try reconnects), back off and
    retry, at most ``policy.attempts`` calls in all. Non-transient errors (auth, host key, command) raise at once."""
    if policy.attempts < 1:
        raise ParameterError("retry attempts must be >= 1")
    for attempt in range(policy.attempts):
        try:
            return fn()
        except TRANSIENT_ERRORS as exc:
            if client is not None:
                client.close()
            if attempt == policy.attempts - 1 or should_stop():
                raise
            delay = policy.delay_s(attempt, rng)
            if on_retry is not None:
                on_retry(attempt + 1, exc, delay)
            sleep(delay)
            if should_stop():
                raise
    raise AssertionError("unreachable")  # pragma: no cover


# --- background worker --------------------------------------------------------------------------------------------

class RouterWorker:
    """Runs router operations one at a time on a background thread, each with :func:`with_retries`.

    ``submit(name, fn)`` returns a :class:`concurrent.futures.Future`; ``fn`` receives the :class:`RouterClient`.
    ``on_state(state, message)`` reports ``"ok"``, ``"reconnecting"`` or ``"error"``; ``on_busy(True/False)`` is
    called when an operation starts and ends. The queue is bounded: when it is full, ``submit`` fails the future
    with :class:`RouterError` instead of blocking the caller.
    """

    def __init__(self, client: RouterClient, policy: RetryPolicy = RetryPolicy(),
                 on_state: Callable[[str, str], None] | None = None, max_queue: int = 16,
                 on_busy: Callable[[bool], None] | None = None) -> None:

        self.client, self.policy = client, policy
        self.on_state = on_state or (lambda state, message: None)
        self.on_busy = on_busy or (lambda busy: None)
        self._queue: "queue.Queue[tuple[str, Callable, Future] | None]" = queue.Queue(maxsize=max_queue)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="router-worker", daemon=True)
        self._thread.start()

    def submit(self, name: str, fn: Callable[[RouterClient], T]):
        fut: Future = Future()
        if self._stop.is_set():
            fut.set_exception(RouterError("router worker is stopped"))
            return fut
        try:
            self._queue.put_nowait((name, fn, fut))
        except queue.Full:
            fut.set_exception(RouterError(f"router is busy ({self._queue.maxsize} operations queued); {name} refused"))
        return fut

    def _loop(self) -> None:
        while not self._stop.is_set():
            item = self._queue.get()
            if item is None:
                break
            name, fn, fut = item
            if not fut.set_running_or_notify_cancel():
                continue

            def retry_note(n: int, exc: RouterError, delay: float, name: str = name) -> None:
                self.on_state("reconnecting", f"{name}: {exc}; retry {n} in {delay:.1f} s")
            self.on_busy(True)
            try:
                result = with_retries(lambda: fn(self.client), self.policy, client=self.client,
                                      sleep=self._stop.wait, on_retry=retry_note, should_stop=self._stop.is_set)
            except BaseException as exc:  # noqa: BLE001 - reported through the future, the worker keeps running
                self.on_state("error", f"{name}: {exc}")
                fut.set_exception(exc)
            else:
                self.on_state("ok", f"{name} done")
                fut.set_result(result)
            finally:
                self.on_busy(False)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop after the running operation (its retries are cut short); pending ones fail."""

        self._stop.set()
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                item[2].set_exception(RouterError("router worker stopped"))
        try:
            self._queue.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(timeout_s)
        self.client.close()


__all__ = [
    "RouterWorker", "CsiConfig", "HostKeyError", "HostKeyMismatch", "RetryPolicy", "RouterAuthError", "RouterClient",
    "RouterCommandError", "RouterConnectionLost", "RouterTimeout", "RouterUnreachable", "TRANSIENT_ERRORS",
    "UnknownHostKey", "beacon_command", "chanspec_arg", "configure_command", "csi_params", "iface_for_channel",
    "scan_command", "with_retries",
]
