"""Router SSH client: command construction, validation/injection, host keys, auth, faults and retries.

Fast tests against an in-process paramiko SSH server (``FakeSshRouter`` below) on loopback; the must-show ones also
run against a real sshd in tests/test_router_sshd.py.
"""

from __future__ import annotations

import base64
import logging
import queue
import socket
import threading
import time
from pathlib import Path
from typing import Callable

import paramiko
import pytest

from wiros.csi.errors import (HostKeyMismatch, RouterAuthError, RouterCommandError, RouterConnectionLost,
                              RouterUnreachable, UnknownHostKey)
from wiros.csi.router import RouterClient
from wiros.csi.router_commands import beacon_command, chanspec_arg, configure_command, csi_params, scan_command
from wiros.csi.router_worker import RetryPolicy, with_retries
from wiros.errors import ParameterError

Handler = Callable[[str], tuple[int, str, str]]


class _Server(paramiko.ServerInterface):
    def __init__(self, fake: "FakeSshRouter") -> None:
        self.fake = fake
        self.commands: queue.Queue[str] = queue.Queue()

    def check_channel_request(self, kind, chanid):
        return paramiko.OPEN_SUCCEEDED if kind == "session" else paramiko.OPEN_FAILED_ADMINISTRATIVELY_PROHIBITED

    def get_allowed_auths(self, username):
        return "password,publickey"

    def check_auth_password(self, username, password):
        ok = username == self.fake.user and self.fake.password is not None and password == self.fake.password
        return paramiko.AUTH_SUCCESSFUL if ok else paramiko.AUTH_FAILED

    def check_auth_publickey(self, username, key):
        ok = username == self.fake.user and self.fake.client_key is not None and key == self.fake.client_key
        return paramiko.AUTH_SUCCESSFUL if ok else paramiko.AUTH_FAILED

    def check_channel_exec_request(self, channel, command):
        self.commands.put(command.decode("utf-8", "replace"))
        return True


class FakeSshRouter:
    def __init__(self, tmp: Path, user: str = "admin", password: str | None = "s3cret-pw",
                 client_key: paramiko.PKey | None = None, handler: Handler | None = None) -> None:
        self.user, self.password, self.client_key = user, password, client_key
        self.host_key = paramiko.ECDSAKey.generate()
        self.handler = handler or (lambda cmd: (0, "", ""))
        self.commands: list[str] = []
        self.drop_next = 0
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind(("127.0.0.1", 0))
        self._sock.listen(8)
        self._sock.settimeout(0.2)
        self.port = self._sock.getsockname()[1]
        self.known_hosts = tmp / "known_hosts"
        self.write_known_hosts(self.host_key)
        self._stop = threading.Event()
        self._transports: list[paramiko.Transport] = []
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def write_known_hosts(self, key: paramiko.PKey) -> None:
        self.known_hosts.write_text(f"[127.0.0.1]:{self.port} {key.get_name()} {key.get_base64()}\n")

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._sock.accept()
            except (socket.timeout, OSError):
                continue
            threading.Thread(target=self._session, args=(conn,), daemon=True).start()

    def _session(self, conn: socket.socket) -> None:
        t = paramiko.Transport(conn)
        self._transports.append(t)
        t.add_server_key(self.host_key)
        server = _Server(self)
        try:
            t.start_server(server=server)
        except (paramiko.SSHException, EOFError, OSError):
            return
        while t.is_active() and not self._stop.is_set():
            chan = t.accept(timeout=0.5)
            if chan is None:
                continue
            try:
                cmd = server.commands.get(timeout=5.0)
            except queue.Empty:
                chan.close()
                continue
            self.commands.append(cmd)
            if self.drop_next > 0:
                self.drop_next -= 1
                t.close()
                return
            rc, out, err = self.handler(cmd)
            if out:
                chan.sendall(out.encode())
            if err:
                chan.sendall_stderr(err.encode())
            chan.send_exit_status(rc)
            chan.close()

    def close(self) -> None:
        self._stop.set()
        for t in self._transports:
            t.close()
        self._sock.close()
        self._thread.join(2.0)


# --- fixtures ------------------------------------------------------------------------------------------------------

PASSWORD = "s3cret-pw"


@pytest.fixture
def fake(tmp_path):
    f = FakeSshRouter(tmp_path)
    yield f
    f.close()


def client_for(fake: FakeSshRouter, **kw) -> RouterClient:
    args = dict(password=PASSWORD, known_hosts=str(fake.known_hosts), port=fake.port, connect_timeout_s=3.0,
                command_timeout_s=5.0)
    args.update(kw)
    return RouterClient("127.0.0.1", kw.pop("user", "admin"), **{k: v for k, v in args.items() if k != "user"})


# --- pure command construction --------------------------------------------------------------------------------------

def test_csi_params_match_makecsiparams_examples():
    # the worked examples of docs/router_protocol.md / the research notes (nexmon makecsiparams output)
    assert base64.b64encode(csi_params(157, 20)).decode() == "ndAB/wAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABQAA=="
    assert base64.b64encode(csi_params(157, 20, mac_filter="11:11:*:*:*:*")).decode() == \
        "ndAB/wAAAQAREQAAAAAAAAAAAAAAAAAAAAAAAAAAAABQAA=="
    assert base64.b64encode(csi_params(157, 80)).decode() == "m+IB/wAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABQAA=="
    raw = csi_params(36, 40, core_mask=0x3, nss_mask=0x1, mac_filter="aa:bb:cc:dd:ee:ff")
    assert len(raw) == 34 and raw[3] == 0x13 and raw[6] == 1 and raw[8:14] == bytes.fromhex("aabb00000000")


def test_chanspec_args():
    assert chanspec_arg(157, 80) == "157/80" and chanspec_arg(157, 20) == "157" and chanspec_arg(36, 40) == "36/40"
    assert chanspec_arg(6, 40) == "6l" and chanspec_arg(11, 40) == "11u" and chanspec_arg(6, 20) == "6"


def test_configure_command_shape():
    cmd = configure_command(157, 80)
    assert cmd.startswith("sh /jffs/csi/reload.sh && /usr/sbin/wl -i eth6 up && ")
    assert "/usr/sbin/wl -i eth6 chanspec 157/80 && /jffs/csi/nexutil -I eth6 -s500 -b -l38 -v " in cmd
    assert "eth5" in configure_command(6, 20)


@pytest.mark.parametrize("call", [
    lambda: configure_command(157, 160), lambda: configure_command(165, 80), lambda: configure_command(15, 20),
    lambda: configure_command("157; touch /tmp/x", 20), lambda: configure_command(True, 20),
    lambda: configure_command(157, 20, core_mask=0), lambda: configure_command(157, 20, nss_mask=16),
    lambda: configure_command(157, 20, mac_filter="aa:bb;touch /tmp/x"),
    lambda: configure_command(157, 20, mac_filter="$(touch /tmp/x)"),
    lambda: beacon_command(20, 4, 100000, "11:11:11:aa:bb:$(reboot)"),
    lambda: beacon_command(20, 4, 100000, "11:11:11:aa:bb"), lambda: beacon_command(20, 5, 100000, "11:11:11:aa:bb:cc"),
    lambda: beacon_command(20, 4, 999, "11:11:11:aa:bb:cc"), lambda: beacon_command(160, 4, 1000, "11:11:11:aa:bb:cc"),
    lambda: beacon_command(20, 4, 1000, "11:11:11:aa:bb:cc", iface="eth6;reboot"),
    lambda: beacon_command(20, 4, 1000, "11:11:11:aa:bb:cc", iface="eth5"),   # the 2.4 GHz radio has 3 streams
    lambda: scan_command("eth6 && reboot"), lambda: scan_command("eth6", settle_s=-1),
])
def test_invalid_parameters_rejected_before_any_command(call):
    with pytest.raises(ParameterError):
        call()


@pytest.mark.parametrize("kw", [dict(host="127.0.0.1 -oProxyCommand=x"), dict(host="-oProxyCommand=x"),
                                dict(user="admin;reboot"), dict(user="-l root"), dict(port=0), dict(port="22")])
def test_invalid_client_parameters(fake, kw):
    args = dict(host="127.0.0.1", user="admin", password=PASSWORD, known_hosts=str(fake.known_hosts), port=fake.port)
    args.update(kw)
    with pytest.raises(ParameterError):
        RouterClient(args.pop("host"), args.pop("user"), **args)


def test_known_hosts_required_unless_trusting(tmp_path):
    with pytest.raises(ParameterError):
        RouterClient("127.0.0.1", "admin", password="x")
    with pytest.raises(ParameterError):
        RouterClient("127.0.0.1", "admin", password="x", known_hosts=str(tmp_path / "missing"))


# --- against the fake SSH server -----------------------------------------------------------------------------------

def test_configure_sends_exact_command(fake):
    with client_for(fake) as c:
        c.configure(157, 80, mac_filter="aa:bb:*:*:*:*")
    assert fake.commands == [configure_command(157, 80, mac_filter="aa:bb:*:*:*:*")]


def test_command_failure_carries_stderr(fake):
    fake.handler = lambda cmd: (1, "", "wl: Bad Channel\n")
    with client_for(fake) as c, pytest.raises(RouterCommandError) as ei:
        c.configure(157, 20)
    assert ei.value.exit_status == 1 and "Bad Channel" in str(ei.value)


def test_stop_beacon_no_process_is_success(fake):
    fake.handler = lambda cmd: (1, "", "killall: send.sh: no process killed\n")
    with client_for(fake) as c:
        c.stop_beacon()
    assert fake.commands == ["killall send.sh"]


def test_scan_parsed_and_config_reapplied(fake):
    out = ('SSID: "ap-1"\nMode: Managed\tRSSI: -60 dBm\tSNR: 30 dB\tnoise: -90 dBm\tChannel: 36/80\n'
           "BSSID: 00:11:22:33:44:01\tCapability: ESS\n"
           'SSID: "ap-2"\nMode: Managed\tRSSI: -45 dBm\tSNR: 30 dB\tnoise: -90 dBm\tChannel: 157/80\n'
           "BSSID: 00:11:22:33:44:02\tCapability: ESS\n")
    fake.handler = lambda cmd: (0, out if "scanresults" in cmd else "", "")
    with client_for(fake) as c:
        c.configure(157, 80)
        res = c.scan(settle_s=0)
    assert [a.mac for a in res.aps_5g] == ["00:11:22:33:44:02", "00:11:22:33:44:01"]
    assert fake.commands[1] == scan_command("eth6", 0) and fake.commands[2] == fake.commands[0]


def test_key_auth(tmp_path):
    key = paramiko.ECDSAKey.generate()
    key_file = tmp_path / "id_ecdsa"
    key.write_private_key_file(str(key_file))
    f = FakeSshRouter(tmp_path, password=None, client_key=key)
    try:
        c = RouterClient("127.0.0.1", "admin", key_file=str(key_file), known_hosts=str(f.known_hosts), port=f.port)
        c.run("true", "probe")
        assert f.commands == ["true"]
        c.close()
    finally:
        f.close()


def test_wrong_password_is_auth_error_without_secret(fake, caplog):
    caplog.set_level(logging.DEBUG)
    secret = "wrong-pw-XYZZY"
    c = client_for(fake, password=secret)
    with pytest.raises(RouterAuthError) as ei:
        c.configure(157, 20)
    assert secret not in str(ei.value) and secret not in repr(c) and secret not in caplog.text
    assert fake.commands == []


def test_changed_host_key_refused(fake):
    fake.write_known_hosts(paramiko.ECDSAKey.generate())   # known_hosts now pins a different key
    c = client_for(fake)
    with pytest.raises(HostKeyMismatch, match="CHANGED"):
        c.configure(157, 20)
    c2 = client_for(fake, trust_new_host_key=True)          # trusting *new* keys never overrides a changed one
    with pytest.raises(HostKeyMismatch):
        c2.configure(157, 20)
    assert fake.commands == []


def test_unknown_host_key_refused_unless_trusted(fake, tmp_path):
    empty = tmp_path / "empty_known_hosts"
    empty.write_text("")
    with pytest.raises(UnknownHostKey):
        client_for(fake, known_hosts=str(empty)).run("true", "probe")
    c = client_for(fake, known_hosts=str(empty), trust_new_host_key=True)
    c.run("true", "probe")
    assert str(fake.port) in empty.read_text()             # the trusted key was recorded
    c.close()
    client_for(fake, known_hosts=str(empty)).run("true", "probe")   # and is verified from now on


def test_unreachable():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()   # nothing listens there now
    c = RouterClient("127.0.0.1", "admin", password=PASSWORD, port=port, trust_new_host_key=True,
                     connect_timeout_s=1.0)
    with pytest.raises(RouterUnreachable):
        c.run("true", "probe")


def test_dropped_connection_recovers_with_retries(fake):
    fake.drop_next = 2
    c = client_for(fake)
    retries = []
    with_retries(lambda: c.configure(157, 20), RetryPolicy(attempts=4, base_delay_s=0.01), client=c,
                 on_retry=lambda n, exc, d: retries.append(type(exc).__name__))
    assert retries == ["RouterConnectionLost", "RouterConnectionLost"]
    assert len(fake.commands) == 3 and c.last_config is not None and c.last_config.channel == 157
    c.close()


def test_retries_are_bounded_and_skip_permanent_errors(fake):
    calls = []

    def always_lost():
        calls.append(1)
        raise RouterConnectionLost("gone")
    with pytest.raises(RouterConnectionLost):
        with_retries(always_lost, RetryPolicy(attempts=3, base_delay_s=0.0), sleep=lambda s: None)
    assert len(calls) == 3

    def auth():
        calls.append(2)
        raise RouterAuthError("no")
    with pytest.raises(RouterAuthError):
        with_retries(auth, RetryPolicy(attempts=3), sleep=lambda s: None)
    assert calls.count(2) == 1


def test_backoff_grows_and_is_capped():
    p = RetryPolicy(attempts=10, base_delay_s=0.5, max_delay_s=4.0, jitter=0.25)
    assert [p.delay_s(k, rng=lambda: 0.5) for k in range(5)] == [0.5, 1.0, 2.0, 4.0, 4.0]
    assert p.delay_s(1, rng=lambda: 0.0) == pytest.approx(0.75) and p.delay_s(1, rng=lambda: 1.0) == 1.25


def test_router_worker_reports_busy_around_every_operation_even_a_failing_one():
    from wiros.csi.router_worker import RetryPolicy, RouterWorker
    events: list = []
    class Client:                 # the worker only hands it to the operations and closes it on stop
        def close(self) -> None:
            pass
    w = RouterWorker(Client(), RetryPolicy(1, 0.0, 0.0), on_busy=lambda b: events.append(("busy", b)),
                     on_state=lambda s, m: events.append(("state", s)))
    try:
        assert w.submit("ok", lambda c: events.append(("run", 1)) or 7).result(5) == 7
        bad = w.submit("bad", lambda c: (_ for _ in ()).throw(ValueError("boom")))
        with pytest.raises(ValueError):
            bad.result(5)
        deadline = time.monotonic() + 5
        while len(events) < 7 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        w.stop()
    assert events == [("busy", True), ("run", 1), ("state", "ok"), ("busy", False),
                      ("busy", True), ("state", "error"), ("busy", False)]
