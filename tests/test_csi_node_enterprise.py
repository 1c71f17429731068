"""End to end automatic channel switching in the ``enterprise`` scene.

A robot drives a 40 m corridor past five APs on channels 36, 52, 100, 149, 36 (wiros/sim/scenes/enterprise.yaml).
The virtual router (the robot's receiver) runs the channel simulator; csi_node runs with ``auto_switch`` and must
follow the nearest AP along the corridor, in order, without flapping, with a median sensing downtime (last frame on
the old channel to first frame on the new one, measured by the node and published on ``channel_switch``) < 500 ms.

The SSH mode is a parameter: ``paramiko`` (the in-process server) and ``sshd`` (a real OpenSSH sshd on loopback
whose ForceCommand is a stdlib-only relay to the router process); both are held to the 500 ms bound.
"""

from __future__ import annotations

import socket
import statistics
import time
from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from ros_helpers import ros_processes, ros_test_node, spin_until, wait_for_line  # noqa: E402,F401
from sshd_fixture import virtual_router_factory  # noqa: E402,F401

from rf_msgs.msg import ChannelSwitch  # noqa: E402

import wiros.sim  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(300)]

SCENE = Path(wiros.sim.__file__).parent / "scenes" / "enterprise.yaml"
TIME_SCALE = 2.0                       # simulation seconds per wall second
PASS_SIM_S = (39 - 1) / 0.8            # one pass down the corridor
CORRIDOR_CHANNELS = [52, 100, 149, 36]  # ap2, ap3, ap4, ap5 after starting at ap1 (36)
CORRIDOR_MACS = ["02:00:00:00:01:02", "02:00:00:00:01:03", "02:00:00:00:01:04", "02:00:00:00:01:05"]


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_corridor(factory, spawn, tmp_path: Path, ssh: str) -> list:
    if not SCENE.is_file():
        pytest.skip(f"enterprise scene missing: {SCENE}")
    port = free_udp_port()
    (router,) = factory(1, ssh=ssh, udp_dest=("127.0.0.1", port), scene=SCENE, ids=["robot"],
                        addresses=["127.0.0.2"], time_scale=TIME_SCALE)
    t_router = time.monotonic()
    params = dict(router_host=router.host, ssh_port=router.port, ssh_user=router.user, ssh_key_file=router.key_path,
                  known_hosts_file=router.known_hosts, udp_bind_address="127.0.0.1", udp_port=port,
                  channel=36, bw=80, auto_switch=True, scan_period_s=1.5, scan_settle_s=0,
                  switch_margin_db=4.0, switch_min_dwell_s=2.0, switch_stale_after_s=6.0,
                  reconfigure_after_s=0.0, retry_base_delay_s=0.2)
    path = tmp_path / "enterprise.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
    proc = spawn(["python", "-m", "wiros.ros.csi_node", "--ros-args", "-r", "__ns:=/robot", "--params-file", str(path)],
                 {"RCUTILS_LOGGING_USE_STDOUT": "1"})
    wait_for_line(proc, "listening on UDP", timeout_s=30)
    with ros_test_node("enterprise_test") as node:
        switches: list = []
        node.create_subscription(ChannelSwitch, "/robot/channel_switch", switches.append, 50)
        end = t_router + PASS_SIM_S / TIME_SCALE - 1.0    # stop before the loop turns the robot around
        spin_until(node, lambda: time.monotonic() >= end, timeout_s=PASS_SIM_S / TIME_SCALE + 5)
        assert proc.poll() is None
    return switches


def check_corridor(switches: list, max_median_s: float | None) -> float:
    seq = [s.to_channel for s in switches]
    macs = [":".join(f"{b:02x}" for b in s.target_mac) for s in switches]
    downtimes = [s.downtime_s for s in switches]
    print(f"switches: {list(zip(seq, macs, [round(d, 3) for d in downtimes]))}")
    assert all(d >= 0 for d in downtimes), "a switch never produced frames on the new channel"
    assert seq == CORRIDOR_CHANNELS[:len(seq)] and len(seq) >= 3, seq   # in corridor order, no return = no flap
    assert macs == CORRIDOR_MACS[:len(macs)]
    assert [s.from_channel for s in switches] == ([36] + CORRIDOR_CHANNELS)[:len(seq)]
    median = statistics.median(downtimes)
    if max_median_s is not None:
        assert median < max_median_s, downtimes
    return median


def test_enterprise_corridor_switching_paramiko(virtual_router_factory, ros_processes, tmp_path):
    switches = run_corridor(virtual_router_factory, ros_processes, tmp_path, "paramiko")
    median = check_corridor(switches, max_median_s=0.5)
    print(f"paramiko: median switch downtime {median * 1000:.0f} ms")


def test_enterprise_corridor_switching_real_sshd(virtual_router_factory, ros_processes, tmp_path):
    switches = run_corridor(virtual_router_factory, ros_processes, tmp_path, "sshd")
    median = check_corridor(switches, max_median_s=0.5)
    print(f"sshd: median switch downtime {median * 1000:.0f} ms")
