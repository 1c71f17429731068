"""csi_node end to end: the node in its own process, virtual routers behind a REAL sshd on loopback, DDS on loopback.

Each test starts virtual router processes (tests/sshd_fixture.py) and ``python -m wiros.ros.csi_node`` with a params
file, and observes the node only through its topics and its service (plus the router's control socket to check
what the router really did). Skips with the reason when sshd cannot run here or rf_msgs is not built.
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from ros_helpers import ros_processes, ros_test_node, spin_until, stop_process, wait_for_line  # noqa: E402,F401
from sshd_fixture import AP36_MAC, AP157_MAC, udp_receiver, virtual_router_factory  # noqa: E402,F401

from rf_msgs.msg import ChannelSwitch, CsiStatus, Wifi  # noqa: E402
from rf_msgs.srv import ConfigureCSI  # noqa: E402

from wiros.sim.errors import CommandError  # noqa: E402
from wiros.sim.control import ControlClient  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.ssh, pytest.mark.slow, pytest.mark.timeout(240)]


def router_collecting(router) -> bool:
    """Whether the virtual router's 5 GHz radio collects CSI (False also when nexmon was never even loaded)."""
    with ControlClient(router.control) as ctl:
        try:
            return bool(ctl.get_csi_collect(iface="eth6"))
        except CommandError:
            return False


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def node_params(tmp: Path, router, udp_port: int, **extra) -> Path:
    params = dict(router_host=router.host, ssh_port=router.port, ssh_user=router.user, ssh_key_file=router.key_path,
                  known_hosts_file=router.known_hosts, udp_bind_address="127.0.0.1", udp_port=udp_port,
                  channel=36, bw=80, retry_base_delay_s=0.2, retry_max_delay_s=1.0, ssh_command_timeout_s=20.0)
    params.update(extra)
    path = tmp / f"params-{router.router_id}-{udp_port}.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
    return path


def start_node(spawn, params: Path, ns: str):
    proc = spawn(["python", "-m", "wiros.ros.csi_node", "--ros-args", "-r", f"__ns:={ns}", "--params-file", str(params)],
                 {"RCUTILS_LOGGING_USE_STDOUT": "1"})
    wait_for_line(proc, "listening on UDP", timeout_s=30)
    return proc


class Topics:
    """Collects the node's messages in the test process."""

    def __init__(self, node, ns: str) -> None:
        self.node, self.csi, self.status, self.switches = node, [], [], []
        node.create_subscription(Wifi, f"{ns}/csi", self.csi.append, 50)
        node.create_subscription(CsiStatus, f"{ns}/status", self.status.append, 10)
        node.create_subscription(ChannelSwitch, f"{ns}/channel_switch", self.switches.append, 10)
        self.cli = node.create_client(ConfigureCSI, f"{ns}/configure_csi")

    def wait_csi(self, pred, n: int = 3, timeout_s: float = 40.0) -> list:
        start = len(self.csi)
        ok = spin_until(self.node, lambda: sum(1 for m in self.csi[start:] if pred(m)) >= n, timeout_s)
        assert ok, f"no {n} matching csi messages within {timeout_s} s; got {len(self.csi) - start} others; " \
                   f"last status: {self.status[-1] if self.status else None}"
        return [m for m in self.csi[start:] if pred(m)]

    def call(self, chan: int, bw: int, mac_filter: str, timeout_s: float = 60.0):
        assert self.cli.wait_for_service(timeout_sec=20.0)
        fut = self.cli.call_async(ConfigureCSI.Request(chan=chan, bw=bw, mac_filter=mac_filter))
        assert spin_until(self.node, fut.done, timeout_s), "configure_csi did not answer"
        return fut.result()


def test_configure_receive_publish_and_change_channel(virtual_router_factory, ros_processes, tmp_path):
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="sshd", udp_dest=("127.0.0.1", port))
    proc = start_node(ros_processes, node_params(tmp_path, router, port), "/r1")
    with ros_test_node("csi_node_test") as node:
        t = Topics(node, "/r1")
        msgs = t.wait_csi(lambda m: m.chan == 42)           # 36/80 -> centre channel 42
        m = msgs[-1]
        assert m.rx_id == "127.0.0.2" and m.bw == 80 and m.n_sub == 256 and len(m.csi_real) == 256 * 16
        assert ":".join(f"{b:02x}" for b in m.txmac) == AP36_MAC
        assert router_collecting(router)
        assert spin_until(node, lambda: any(s.state == "streaming" and s.frames_published > 0
                                            for s in t.status), 10)

        # run-time change through the service
        res = t.call(157, -1, "")
        assert res.success, res.result
        msgs = t.wait_csi(lambda m: m.chan == 155)          # 157/80 -> centre 155
        assert ":".join(f"{b:02x}" for b in msgs[-1].txmac) == AP157_MAC
        assert spin_until(node, lambda: any(s.to_channel == 157 for s in t.switches), 10)
        sw = [s for s in t.switches if s.to_channel == 157][-1]
        assert sw.from_channel == 36 and sw.reason == "service" and 0 < sw.downtime_s < 30

        # invalid requests: clear errors, node keeps running and keeps its configuration
        for chan, bw, filt in [(15, 80, ""), (157, 160, ""), (-1, -1, "aa:bb;touch /tmp/x"), (165, 80, "")]:
            res = t.call(chan, bw, filt)
            assert not res.success and res.result.startswith("rejected:"), (chan, bw, filt, res.result)
        assert proc.poll() is None
        t.wait_csi(lambda m: m.chan == 155, n=2)

    proc.send_signal(15)                                    # SIGTERM: clean exit
    assert proc.wait(timeout=15) == 0


def test_wrong_host_key_is_refused(virtual_router_factory, ros_processes, tmp_path):
    import paramiko
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="sshd", udp_dest=("127.0.0.1", port))
    fake = paramiko.ECDSAKey.generate()
    kh = tmp_path / "wrong_known_hosts"
    kh.write_text(f"[{router.host}]:{router.port} {fake.get_name()} {fake.get_base64()}\n")
    params = node_params(tmp_path, router, port, known_hosts_file=str(kh), trust_new_host_key=True,
                         retry_attempts=2)
    proc = start_node(ros_processes, params, "/rk")
    with ros_test_node("csi_node_test_hk") as node:
        t = Topics(node, "/rk")
        assert spin_until(node, lambda: any(s.state == "error" and "CHANGED" in s.message for s in t.status), 40), \
            [s.message for s in t.status[-3:]]
        assert not router_collecting(router)               # nothing was configured
        assert t.csi == []
        assert proc.poll() is None                           # still up: it keeps reporting the error
    out, err = stop_process(proc)
    assert "CHANGED" in out + err


def test_dropped_ssh_connection_recovers(virtual_router_factory, ros_processes, tmp_path):
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="sshd", udp_dest=("127.0.0.1", port), reboot_s=2.0)
    params = node_params(tmp_path, router, port, reconfigure_after_s=3.0, retry_attempts=8)
    proc = start_node(ros_processes, params, "/rd")
    with ros_test_node("csi_node_test_drop") as node:
        t = Topics(node, "/rd")
        t.wait_csi(lambda m: m.chan == 42)
        with ControlClient(router.control) as ctl:
            boot = ctl.get_boot_id()
            ctl.reboot()                                     # sessions drop, UDP stops, CSI setup is lost
        # the node notices the silence, reconnects (with retries while the router is down) and re-applies
        t.wait_csi(lambda m: m.chan == 42, n=3, timeout_s=60)
        with ControlClient(router.control) as ctl:
            assert ctl.get_boot_id() != boot and ctl.get_csi_collect(iface="eth6") is True
        # and the service works over the new connection
        res = t.call(157, 80, "")
        assert res.success, res.result
        t.wait_csi(lambda m: m.chan == 155)
        assert proc.poll() is None


def test_transmitter_mode(virtual_router_factory, ros_processes, tmp_path):
    tx_port, rx_port = free_udp_port(), free_udp_port()
    r1, = virtual_router_factory(1, ssh="sshd", udp_dest=("127.0.0.1", tx_port), ids=["r1"],
                                 addresses=["127.0.0.2"])
    r2, = virtual_router_factory(1, ssh="sshd", udp_dest=("127.0.0.1", rx_port), ids=["r2"],
                                 addresses=["127.0.0.3"])
    beacon = "11:11:11:0a:0b:0c"
    start_node(ros_processes, node_params(tmp_path, r1, tx_port, beacon_period_ms=20, beacon_mac=beacon,
                                          channel=157, bw=20), "/tx")
    start_node(ros_processes, node_params(tmp_path, r2, rx_port, channel=157, bw=20, mac_filter="11:11:11:*:*:*"),
               "/rx")
    with ros_test_node("csi_node_test_tx") as node:
        t = Topics(node, "/rx")
        msgs = t.wait_csi(lambda m: True, n=5, timeout_s=60)
        assert {":".join(f"{b:02x}" for b in m.txmac) for m in msgs} == {beacon}   # only the beacon passes
        assert all(m.chan == 157 and m.rx_id == "127.0.0.3" for m in msgs)
        with ControlClient(r1.control) as ctl:
            assert ctl.beacon_running()


INJECTIONS = ["x; touch {marker}", "$(touch {marker})", "`touch {marker}`", "x && touch {marker}",
              "x\ntouch {marker}", "x | touch {marker}"]


STRING_PARAMS = ["router_host", "ssh_user", "mac_filter", "beacon_mac", "router_address", "ssh_key_file",
                 "known_hosts_file", "ssh_password_file", "udp_bind_address"]


def test_injection_in_string_parameters_rejected(virtual_router_factory, ros_processes, tmp_path):
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="sshd", udp_dest=("127.0.0.1", port))
    marker = tmp_path / "pwned"
    for param in STRING_PARAMS:
        for payload in INJECTIONS[:3]:
            extra = {param: payload.format(marker=marker)}
            if param == "beacon_mac":
                extra["beacon_period_ms"] = 100
            params = node_params(tmp_path, router, port, **extra)
            proc = ros_processes(["python", "-m", "wiros.ros.csi_node", "--ros-args", "--params-file", str(params)])
            rc = proc.wait(timeout=30)
            err = proc.stderr.read()
            assert rc == 2 and "invalid configuration" in err, (param, payload, rc, err[-1000:])
    assert not router_collecting(router)                   # the router was never configured
    assert not marker.exists()


def test_injection_through_service_rejected(virtual_router_factory, ros_processes, tmp_path):
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="sshd", udp_dest=("127.0.0.1", port))
    proc = start_node(ros_processes, node_params(tmp_path, router, port), "/ri")
    marker = tmp_path / "pwned-service"
    with ros_test_node("csi_node_test_inj") as node:
        t = Topics(node, "/ri")
        t.wait_csi(lambda m: m.chan == 42, n=1)
        for payload in INJECTIONS:
            res = t.call(-1, -1, payload.format(marker=marker))
            assert not res.success and "MAC filter" in res.result
        assert proc.poll() is None
    assert not marker.exists()


def test_password_auth_never_logged_or_on_command_line(virtual_router_factory, ros_processes, tmp_path):
    secret = "pw-Z9q-not-in-logs"
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="paramiko", udp_dest=("127.0.0.1", port),
                                       extra=["--ssh-password", secret])   # the test router's own CLI only
    params = node_params(tmp_path, router, port, ssh_key_file="")
    proc = ros_processes(["python", "-m", "wiros.ros.csi_node", "--ros-args", "-r", "__ns:=/rp", "--params-file",
                          str(params)], {"RCUTILS_LOGGING_USE_STDOUT": "1", "WIROS_SSH_PASSWORD": secret})
    wait_for_line(proc, "listening on UDP", timeout_s=30)
    with ros_test_node("csi_node_test_pw") as node:
        t = Topics(node, "/rp")
        t.wait_csi(lambda m: m.chan == 42, n=2)
        # the service works over the password-authenticated session too
        assert t.call(157, 80, "").success
        assert secret not in " ".join(Path(f"/proc/{proc.pid}/cmdline").read_text().split("\0"))
    out, err = stop_process(proc)
    assert "router: configure (startup) done" in out
    assert secret not in out and secret not in err
