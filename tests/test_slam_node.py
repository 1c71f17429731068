"""ROS 2 test of ``slam_node``: real node process, odometry + BearingEstimate in, pose/path/markers/map->odom out.

Inputs are the first 150 s of the synthetic office loop (wiros_slam.synthetic: ground-truth-geometry bearings plus
heavy-tailed noise, not CSI-derived), published with their simulated stamps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

pytestmark = [pytest.mark.ros, pytest.mark.slow]

rf_msgs = pytest.importorskip("rf_msgs.msg", reason="rf_msgs not built (make setup)")

from ros_helpers import ros_processes, ros_test_node, spin_until  # noqa: E402,F401


def _stamp_s(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def test_slam_node_publishes(tmp_path, ros_processes):  # noqa: F811
    from geometry_msgs.msg import PoseWithCovarianceStamped, TransformStamped
    from nav_msgs.msg import Odometry, Path
    from visualization_msgs.msg import MarkerArray

    from wiros_slam.synthetic import make_run

    # the packaged slam_node.yaml is tuned for real bearing errors (issue #15): feed it the real-error model. (On the
    # heavy-tailed independent errors the packaged defaults ended 3.3 m off here, offline 1.3 m against 0.07 m for
    # SlamConfig.before_issue15(); on this model offline 1.4 m against 1.9 m; odometry 4.3 m)
    run = make_run(0, errors="wiros_real")
    aps_file = tmp_path / "aps.yaml"
    aps_file.write_text(yaml.safe_dump({"aps": [
        {"id": a.id, "rx_id": a.rx_id, "mac": a.mac, "array": "rtac86u_ula" if a.array_linear else "square_0019"}
        for a in run.aps]}))
    ros_processes(["python", "-m", "wiros_slam.node", "--ros-args", "-p", f"node.aps_file:={aps_file}",
                   "-p", f"node.robot_mac:={run.robot_mac}", "-p", "node.odom_topic:=/t_odom",
                   "-p", "node.bearing_topics:=[/t_bearings]"])
    got: dict[str, list] = {"pose": [], "path": [], "markers": [], "tf": []}
    with ros_test_node() as node:
        node.create_subscription(PoseWithCovarianceStamped, "/slam_node/pose", got["pose"].append, 100)
        node.create_subscription(Path, "/slam_node/path", got["path"].append, 10)
        node.create_subscription(MarkerArray, "/slam_node/ap_markers", got["markers"].append, 10)
        node.create_subscription(TransformStamped, "/slam_node/map_to_odom", got["tf"].append, 100)
        pub_o = node.create_publisher(Odometry, "/t_odom", 100)
        pub_b = node.create_publisher(rf_msgs.BearingEstimate, "/t_bearings", 500)
        assert spin_until(node, lambda: pub_o.get_subscription_count() > 0 and pub_b.get_subscription_count() > 0,
                          30.0), "slam_node did not subscribe"
        bi = 0
        t_end = 150.0
        since_sync = 0           # messages published since slam_node last caught up
        for i in range(0, len(run.odom.t), 5):
            t = float(run.odom.t[i])
            if t > t_end:
                break
            while bi < len(run.bearings) and run.bearings[bi].t <= t:
                b = run.bearings[bi]
                m = rf_msgs.BearingEstimate()
                m.header.stamp.sec, m.header.stamp.nanosec = int(b.t), int((b.t - int(b.t)) * 1e9)
                m.rx_id, m.txmac = b.rx_id, bytes(int(x, 16) for x in b.txmac.split(":"))
                m.chan, m.bw, m.rssi = b.chan, b.bw_mhz, int(round(b.rssi_dbm))
                m.aoa_rad, m.sigma_aoa_rad, m.has_aod = b.aoa_rad, b.sigma_aoa_rad, False
                m.aod_rad = m.sigma_aod_rad = math.nan
                pub_b.publish(m)
                bi += 1
                since_sync += 1
            o = Odometry()
            o.header.stamp.sec, o.header.stamp.nanosec = int(t), int((t - int(t)) * 1e9)
            x, y, yaw = run.odom.poses[i]
            o.pose.pose.position.x, o.pose.pose.position.y = float(x), float(y)
            o.pose.pose.orientation.z, o.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
            pub_o.publish(o)
            since_sync += 1
            node.executor.spin_once(timeout_sec=0.002)
            # wait for slam_node to catch up (a pose for this very odometry message) well before its queues (odometry
            # 50, bearings 200) could overflow: on a loaded machine a fixed pace lost messages (a 19 m path error)
            if since_sync >= 40:
                assert spin_until(node, lambda: bool(got["pose"]) and _stamp_s(got["pose"][-1]) >= t - 1e-3, 120.0), \
                    f"slam_node did not catch up with t = {t:.1f} s"
                since_sync = 0
        assert spin_until(node, lambda: len(got["markers"]) > 0 and len(got["markers"][-1].markers) > 0, 30.0)
        spin_until(node, lambda: False, 1.0)
    assert len(got["pose"]) > 100 and len(got["tf"]) > 100
    assert got["pose"][-1].header.frame_id == "map" and got["tf"][-1].child_frame_id == "odom"
    path = got["path"][-1]
    assert len(path.poses) > 50
    last = path.poses[-1].pose.position
    gt = run.truth.pose_at(path.poses[-1].header.stamp.sec + 1e-9 * path.poses[-1].header.stamp.nanosec)
    assert np.hypot(last.x - gt[0], last.y - gt[1]) < 3.0
    assert np.isfinite(got["pose"][-1].pose.covariance[0]) and got["pose"][-1].pose.covariance[0] > 0
