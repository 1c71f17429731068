"""Faults end to end over ROS 2, every component in its own process, loopback only.

1. A router reboot mid-stream (virtual router behind a real sshd -> csi_node -> bearing_node with a calibration made
   from the router's true hardware offsets): the CSI node's status goes streaming -> stopped/reconnecting ->
   streaming with frames flowing again, and the bearing node reports the calibration stale (new offsets).
2. SSH unreachable at start: the node receives and publishes UDP meanwhile and reports ``reconnecting``; once an sshd
   comes up it connects and configures the router (status streaming on the configured channel, router collecting).
3. A DDS subscriber process killed (SIGKILL) and restarted: the publisher keeps publishing, the new subscriber
   receives.

The node and router helpers come from tests/test_csi_node_ssh.py and tests/sshd_fixture.py.
"""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from ros_helpers import ros_processes, ros_test_node, spin_until, stop_process, wait_for_line  # noqa: E402,F401
from sshd_fixture import virtual_router_factory  # noqa: E402,F401
from test_csi_node_ssh import Topics, free_udp_port, node_params, router_collecting, start_node  # noqa: E402

from rf_msgs.msg import CsiStatus  # noqa: E402

from wiros.arrays import rtac86u_ula  # noqa: E402
from wiros.bearing.calibration import Calibration, save_calibration  # noqa: E402
from wiros.bearing.preprocess import subcarrier_plan  # noqa: E402
from wiros.csi.channels import channel_frequency_hz  # noqa: E402
from wiros.csi.router_commands import configure_command  # noqa: E402
from wiros.sim.impairments import ChainOffsets  # noqa: E402
from wiros.sim.control import ControlClient  # noqa: E402

pytestmark = [pytest.mark.ros]

RX = "127.0.0.2"
AP_MAC = "02:00:00:00:01:01"
# one AP on 36/80 at 20 Hz heard by one static robot with the RT-AC86U ULA (the bearing node's default array)
SCENE = f"""\
name: reboot-e2e
walls:
  - {{polygon: [[-4, -4], [6, -4], [6, 5], [-4, 5]], reflection: -0.3}}
aps:
  - {{id: ap36, mac: "{AP_MAC}", position: [3.0, 1.5], channel: 36, bw_mhz: 80, rate_hz: 20, array: single}}
robots:
  - {{id: r1, mac: "02:00:00:00:00:01", rx_id: {RX}, array: rtac86u_ula,
      trajectory: {{type: static, pose: [0, 0, 0]}}}}
"""


def _scene(tmp_path: Path) -> Path:
    p = tmp_path / "reboot_scene.yaml"
    p.write_text(SCENE)
    return p


def _calibration_from_router(router, chan: int, bw: int, out_dir: Path) -> tuple[Path, dict]:
    """A calibration file for (RX, chan, bw) made from the router's *true* current hardware offsets."""
    with ControlClient(router.control) as ctl:
        hw = ctl.status()["hardware"]
    off = ChainOffsets(np.asarray(hw["phase_rad"]), np.asarray(hw["delay_s"]), np.asarray(hw["drift_rad_s"]))
    f = off.factor(channel_frequency_hz(chan) + subcarrier_plan(bw).baseband_hz)
    corr = np.conj(f * np.conj(f[:, :1]))                   # exact correction, chain 0 as reference
    save_calibration(Calibration(RX, chan, bw, corr / np.abs(corr), rtac86u_ula(), "test/true-offsets"), out_dir)
    return out_dir, hw


def _states_after(status: list, start: int) -> list[str]:
    """The node's status states from index ``start`` on, consecutive repeats collapsed."""
    out: list[str] = []
    for s in status[start:]:
        if not out or out[-1] != s.state:
            out.append(s.state)
    return out


@pytest.mark.slow
@pytest.mark.ssh
@pytest.mark.timeout(90)
def test_router_reboot_mid_stream_reconnects_and_flags_stale_calibration(virtual_router_factory, ros_processes,
                                                                         tmp_path):
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="sshd", udp_dest=("127.0.0.1", port), scene=_scene(tmp_path),
                                       ids=["r1"], addresses=[RX], reboot_s=5.0)
    # The re-drawn offsets are a pure function of (seed 0, reset count 1): a re-draw the steering-fit detector cannot
    # see (about 1 in 8, docs/reliability.md) would fail this test every time, never intermittently.
    # The watchdog fires (2 s of silence) while the router is still down (5 s): connection refused -> retries.
    params = node_params(tmp_path, router, port, reconfigure_after_s=2.0, retry_attempts=30, status_period_s=0.5)
    start_node(ros_processes, params, "/rb")
    with ros_test_node("reboot_e2e_test") as node:
        t = Topics(node, "/rb")
        t.wait_csi(lambda m: m.chan == 42, n=5)
        assert spin_until(node, lambda: bool(t.status) and t.status[-1].state == "streaming", 10)
        cal_dir, hw_before = _calibration_from_router(router, 42, 80, tmp_path / "cal")

        bstat: list = []
        node.create_subscription(CsiStatus, "/rb/bearing/status", bstat.append, 10)
        bproc = ros_processes(["python", "-m", "wiros.ros.bearing_node", "--ros-args", "-r", "__ns:=/rb/bearing",
                               "-r", "csi:=/rb/csi", "-p", f"calibration:={cal_dir}", "-p", "window:=1",
                               "-p", "rssi_threshold_dbm:=-100.0", "-p", "publish_profile:=false",
                               "-p", "publish_channel:=false", "-p", "publish_marker:=false",
                               "-p", "status_period_s:=0.5"], {"RCUTILS_LOGGING_USE_STDOUT": "1"})
        wait_for_line(bproc, "bearing node ready", timeout_s=30)

        def bearing(key_pred):
            return [s for s in bstat if s.rx_id == RX and s.chan == 42 and key_pred(s)]
        # baseline learned (>= 50 calibrated frames) and the calibration judged fine before the reboot
        assert spin_until(node, lambda: bool(bearing(lambda s: s.frames_published >= 70)), 30), bstat[-1:]
        assert all(s.calibration_state == "loaded" for s in bearing(lambda s: True)), \
            {s.calibration_state for s in bstat}

        with ControlClient(router.control) as ctl:
            boot = ctl.get_boot_id()
            ctl.reboot()
        mark, n_csi = len(t.status), len(t.csi)
        # silence -> the node re-applies, the router is still down (retries) -> back to streaming with frames
        assert spin_until(node, lambda: "reconnecting" in _states_after(t.status, mark)
                          and _states_after(t.status, mark)[-1] == "streaming", 45), \
            (_states_after(t.status, mark), t.status[-1].message if t.status else None)
        states = _states_after(t.status, mark)
        assert states.index("reconnecting") < len(states) - 1           # streaming came after reconnecting
        assert "stopped" in states[:states.index("reconnecting") + 1]  # the silence is reported, not "starting"
        t.wait_csi(lambda m: m.chan == 42, n=5, timeout_s=15)
        assert len(t.csi) > n_csi + 5
        with ControlClient(router.control) as ctl:
            assert ctl.get_boot_id() != boot and ctl.get_csi_collect(iface="eth6") is True
            hw_after = ctl.status()["hardware"]
        assert hw_after["resets"] == hw_before["resets"] + 1 and hw_after["phase_rad"] != hw_before["phase_rad"]

        # the bearing node notices the re-drawn offsets from the calibrated CSI alone
        assert spin_until(node, lambda: bool(bearing(lambda s: s.calibration_state == "stale")), 30), \
            [(s.calibration_state, s.frames_published, s.state) for s in bstat[-3:]]
        stale = bearing(lambda s: s.calibration_state == "stale")[-1]
        assert "stale" in stale.message and stale.calibration_loaded
        assert bproc.poll() is None
    out, err = stop_process(bproc)
    assert "STALE" in out + err


@pytest.mark.ssh
@pytest.mark.timeout(90)
def test_ssh_unreachable_at_start_receives_meanwhile_then_configures(virtual_router_factory, ros_processes,
                                                                     tmp_path):
    from wiros.sim.ssh_keys import known_hosts_line
    from wiros.sim.sshd import SshdServer, sshd_available
    reason = sshd_available()
    if reason:
        pytest.skip(f"real sshd unavailable: {reason}")
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="none", udp_dest=("127.0.0.1", port), ids=["r1"],
                                       addresses=[RX])
    # the router streams on 157/80 (set up behind the node's back); the node is told to use 36/80
    with ControlClient(router.control) as ctl:
        res = ctl.exec(command=configure_command(157, 80))
        assert res["rc"] == 0, res
    from sshd_fixture import free_tcp_port
    ssh_port = free_tcp_port(RX)
    sshd = SshdServer(tmp_path / "late-sshd", RX, ssh_port, router.control)     # keys now, listening later
    kh = tmp_path / "late-sshd" / "known_hosts"
    kh.write_text(known_hosts_line(RX, ssh_port, sshd.keys.host_key_pub))
    router.port, router.user, router.key_path, router.known_hosts = ssh_port, "root", str(sshd.keys.client_key), str(kh)
    params = node_params(tmp_path, router, port, channel=36, bw=80, retry_attempts=100, retry_max_delay_s=1.0,
                         status_period_s=0.5)
    start_node(ros_processes, params, "/ru")
    try:
        with ros_test_node("late_sshd_test") as node:
            t = Topics(node, "/ru")
            t.wait_csi(lambda m: m.chan == 155, n=5)                 # UDP flows while SSH is refused
            assert spin_until(node, lambda: any(s.state == "reconnecting" and s.frames_published > 0
                                                for s in t.status), 15), [(s.state, s.message) for s in t.status]
            rec = [s for s in t.status if s.state == "reconnecting"][-1]
            assert "retry" in rec.message and "connect" in rec.message, rec.message
            assert not router_collecting_on(router, 36)

            sshd.start()
            t.wait_csi(lambda m: m.chan == 42, n=5, timeout_s=30)      # configured by the node: 36/80
            assert spin_until(node, lambda: t.status[-1].state == "streaming" and t.status[-1].chan == 42
                              and "done" in t.status[-1].message, 15), (t.status[-1].state, t.status[-1].message)
            assert router_collecting(router) and router_collecting_on(router, 36)
    finally:
        sshd.stop()


def router_collecting_on(router, control_channel: int) -> bool:
    """Whether the router's 5 GHz radio collects CSI with ``control_channel`` as its chanspec."""
    from wiros.csi.channels import decode_chanspec
    with ControlClient(router.control) as ctl:
        st = ctl.status()["ifaces"]["eth6"]
    return bool(st["collecting"]) and decode_chanspec(int(st["chanspec"])).control_channel == control_channel


SUBSCRIBER = """
import sys, rclpy
from rf_msgs.msg import Wifi
rclpy.init()
node = rclpy.create_node("restart_sub")
n = [0]
def cb(m):
    n[0] += 1
    print(f"got {n[0]} seq {m.seq_num}", flush=True)
node.create_subscription(Wifi, sys.argv[1], cb, 10)
print("subscriber up", flush=True)
rclpy.spin(node)
"""


@pytest.mark.timeout(90)
def test_dds_subscriber_killed_and_restarted(virtual_router_factory, ros_processes, tmp_path):
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="none", udp_dest=("127.0.0.1", port), ids=["r1"], addresses=[RX])
    with ControlClient(router.control) as ctl:
        assert ctl.exec(command=configure_command(36, 80))["rc"] == 0
    params = node_params(tmp_path, router, port, configure_router=False, router_address=RX, status_period_s=0.5,
                         ssh_port=22, ssh_user="admin", ssh_key_file="", known_hosts_file="")
    pub = start_node(ros_processes, params, "/rs")
    sub_args = ["python", "-c", SUBSCRIBER, "/rs/csi"]

    sub1 = ros_processes(sub_args)
    wait_for_line(sub1, "subscriber up", timeout_s=30)
    wait_for_line(sub1, "got 3 ", timeout_s=30)
    sub1.send_signal(signal.SIGKILL)
    assert sub1.wait(timeout=10) == -signal.SIGKILL

    with ros_test_node("restart_watch") as node:
        status: list = []
        node.create_subscription(CsiStatus, "/rs/status", status.append, 10)
        assert spin_until(node, lambda: len(status) >= 2, 15)
        before = status[-1].frames_published
        time.sleep(2.0)                                            # no subscriber of csi now: the publisher goes on
        assert spin_until(node, lambda: status[-1].frames_published >= before + 20, 15), \
            (before, status[-1].frames_published)
        assert status[-1].state == "streaming" and pub.poll() is None

    sub2 = ros_processes(sub_args)
    wait_for_line(sub2, "subscriber up", timeout_s=30)
    line = wait_for_line(sub2, "got 3 ", timeout_s=30)
    assert int(line.split()[3]) > 0 and pub.poll() is None
