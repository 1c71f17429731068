"""The `iot_mapper` ROS 2 node (real process, loopback DDS): robot poses + robot-side bearings in, device markers out.

Inputs: the iot-scene scenario of tests/test_iot_mapping.py (geometry bearings + heavy-tailed noise, ~7° median).
"""

from __future__ import annotations

import csv
import math
import time

import numpy as np
import pytest

from ros_helpers import ros_processes, ros_test_node, spin_until  # noqa: F401
from test_iot_mapping import _scenario
from wiros.bearing.io import read_bearings_csv

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def test_iot_mapper_node_publishes_markers(tmp_path, ros_processes):  # noqa: F811
    rf_msgs = pytest.importorskip("rf_msgs.msg", reason="rf_msgs not built (make setup)")
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from visualization_msgs.msg import Marker, MarkerArray

    robot_id, devices, _ = _scenario(tmp_path, 0)
    bearings = read_bearings_csv(tmp_path / "bearings.csv")
    with open(tmp_path / "poses.csv", newline="") as fh:
        poses = [[float(r[k]) for k in ("t", "x", "y", "yaw")] for r in csv.DictReader(fh)]
    ros_processes(["python", "-m", "iot_mapping.node", "--ros-args", "-p", f"node.robot_id:={robot_id}",
                   "-p", "node.bearing_topic:=/t_rb", "-p", "node.pose_topic:=/t_pose",
                   "-p", "node.marker_topic:=/t_markers", "-p", "node.update_period_s:=1.0"])
    got: list = []
    with ros_test_node() as node:
        node.create_subscription(MarkerArray, "/t_markers", got.append, 10)
        pub_p = node.create_publisher(PoseWithCovarianceStamped, "/t_pose", 1000)
        pub_b = node.create_publisher(rf_msgs.BearingEstimate, "/t_rb", 1000)
        assert spin_until(node, lambda: pub_p.get_subscription_count() > 0 and pub_b.get_subscription_count() > 0,
                          30.0), "iot_mapper did not subscribe"
        bi = 0
        wall0 = time.monotonic()
        for i, (t, x, y, yaw) in enumerate(poses):
            p = PoseWithCovarianceStamped()
            p.header.stamp.sec, p.header.stamp.nanosec = int(t), int((t - int(t)) * 1e9)
            p.header.frame_id = "map"
            p.pose.pose.position.x, p.pose.pose.position.y = x, y
            p.pose.pose.orientation.z, p.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            pub_p.publish(p)
            while bi < len(bearings) and bearings[bi].t <= t:
                b = bearings[bi]
                m = rf_msgs.BearingEstimate()
                m.header.stamp.sec, m.header.stamp.nanosec = int(b.t), int((b.t - int(b.t)) * 1e9)
                m.rx_id, m.txmac = b.rx_id, bytes(int(v, 16) for v in b.txmac.split(":"))
                m.chan, m.bw, m.aoa_rad, m.sigma_aoa_rad = b.chan, b.bw_mhz, b.aoa_rad, b.sigma_aoa_rad
                m.aod_rad = m.sigma_aod_rad = math.nan
                pub_b.publish(m)
                bi += 1
            node.executor.spin_once(timeout_sec=0.0)
            while time.monotonic() - wall0 < (t - poses[0][0]) / 20.0:  # 20x real time, not an overflowing burst
                node.executor.spin_once(timeout_sec=0.005)
        n_dev = len(devices)
        full = lambda: got and sum(m.ns == "devices" for m in got[-1].markers) >= n_dev  # noqa: E731
        assert spin_until(node, full, 40.0), f"markers: {[len(m.markers) for m in got[-3:]]}"
    ms = got[-1].markers
    assert ms[0].action == Marker.DELETEALL
    spheres = {m.id: m for m in ms if m.ns == "devices"}
    labels = {m.id: m.text for m in ms if m.ns == "labels"}
    ellipses = [m for m in ms if m.ns == "ellipses"]
    assert len(spheres) == len(labels) == len(ellipses) == n_dev        # the far no-parallax device stays out
    assert all(m.header.frame_id == "map" and len(m.points) > 10 for m in ellipses)
    errors = [np.hypot(spheres[k].pose.position.x - devices[labels[k]][0],
                       spheres[k].pose.position.y - devices[labels[k]][1]) for k in spheres]
    assert np.median(errors) <= 0.5
