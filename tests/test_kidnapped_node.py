"""The `localizer` ROS 2 node (real process, loopback DDS) and its ROS-free streaming core.

Inputs: AP-side bearings of the `kidnapped` scene geometry with heavy-tailed noise (tests/test_kidnapped_sim.py),
sent as rf_msgs/BearingEstimate (track mode) or upstream rf_msgs/Bearing (snapshot mode).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import yaml

from kidnapped.config import LocalizerConfig
from kidnapped.online import OnlineLocalizer
from ros_helpers import ros_processes, ros_test_node, spin_until  # noqa: F401
from test_kidnapped_sim import T_KIDNAP_S, _scenario


def _write_aps(path, aps):
    path.write_text(yaml.safe_dump({"aps": [
        {"id": a.id, "rx_id": a.rx_id, "mac": a.mac, "position": list(a.xy_m), "yaw_deg": math.degrees(a.yaw_rad),
         "array": "square_0019"} for a in aps]}))


def test_online_track_matches_truth_and_drops_repeats():
    aps, b, truth_at, _, _ = _scenario(0)
    loc = OnlineLocalizer(aps, "track", LocalizerConfig())
    outs = []
    for i, (t, a, aoa, s) in enumerate(zip(b.t, b.ap_index, b.aoa_rad, b.sigma_rad)):
        if t > 30.0:
            break
        assert loc.add(float(t), aps[a].rx_id, float(aoa), float(s), seq=i)
        assert not loc.add(float(t) + 0.01, aps[a].rx_id, float(aoa), float(s), seq=i)   # sample-and-hold repeat
        outs += loc.advance()
    assert loc.n_repeats > 1000 and loc.status == "tracking"
    t = np.array([o.t for o in outs])
    assert np.all(np.diff(t) > 0) and len(t) > 0.9 * 30.0 / LocalizerConfig().keyframe_s
    e = np.linalg.norm(np.array([o.xy for o in outs]) - truth_at(t), axis=1)
    assert np.median(e) < 0.8
    assert all(o.cov.shape == (2, 2) and o.cov[0, 0] > 0 for o in outs)
    assert not loc.add(1.0, "no-such-ap", 0.1, 0.1) and loc.n_unknown_rx == 1
    assert not loc.add(40.0, aps[0].rx_id, math.nan, 0.1) and loc.n_bad == 1


@pytest.mark.parametrize("mode", ["track", "snapshot"])
def test_online_survives_a_gap_in_the_bearings(mode):
    """A pause longer than the window (a stalled bearing node, a router reboot, the robot's radio on another channel)
    empties the buffer for the keyframes inside the gap; the live demo's localizer once crashed there (IndexError in
    gather_windows)."""
    aps, b, truth_at, _, _ = _scenario(0)
    loc = OnlineLocalizer(aps, mode, LocalizerConfig())
    outs = []
    for i, (t, a, aoa, s) in enumerate(zip(b.t, b.ap_index, b.aoa_rad, b.sigma_rad)):
        if 10.0 < t < 25.0 or t > 40.0:       # 15 s without any bearing
            continue
        loc.add(float(t), aps[a].rx_id, float(aoa), float(s), seq=i)
        outs += loc.advance()
    t = np.array([o.t for o in outs])
    sigma = np.array([math.sqrt(o.cov[0, 0]) for o in outs])
    assert (t < 10.0).any() and (t > 25.0).any()      # fixes before and after the gap
    inside = (t > 10.0 + LocalizerConfig().window_s + 1.0) & (t < 25.0)
    if mode == "snapshot":
        assert not inside.any()                       # no held bearing is that old: no fix is made up
    else:                                             # the track coasts on its motion prior, honestly less sure
        assert inside.any() and sigma[inside].max() > 2 * sigma[t < 10.0][-1]
    late = t > 30.0
    assert np.median(np.linalg.norm(np.array([o.xy for o in outs])[late] - truth_at(t[late]), axis=1)) < 1.0


class _RefusesOnce:
    """A gtsam smoother whose next update() raises as gtsam does on an ill-conditioned system (pybind methods cannot
    be patched, so this wraps the real smoother)."""

    def __init__(self, smoother, log: list) -> None:
        self._s, self._log = smoother, log

    def update(self, *args):
        if not self._log:
            self._log.append(True)
            raise RuntimeError("Indeterminate linear system detected while working near variable x1")
        return self._s.update(*args)

    def __getattr__(self, name):
        return getattr(self._s, name)


def test_online_survives_a_smoother_that_refuses_an_update():
    """gtsam throws IndeterminateSystemException (a RuntimeError) on an ill-conditioned update; an offline replay of
    a 3 m/s demo run hit it and the exception escaped advance(). The track must restart from a snapshot instead."""
    aps, b, truth_at, _, _ = _scenario(0)
    loc = OnlineLocalizer(aps, "track", LocalizerConfig())
    outs, refused = [], []
    for i, (t, a, aoa, s) in enumerate(zip(b.t, b.ap_index, b.aoa_rad, b.sigma_rad)):
        if t > 30.0:
            break
        loc.add(float(t), aps[a].rx_id, float(aoa), float(s), seq=i)
        tr = loc.tracker
        if t > 10.0 and not refused and tr is not None and not tr.lost:
            tr.smoother = _RefusesOnce(tr.smoother, refused)
        outs += loc.advance()
    assert refused and loc.tracker.n_solver_failures == 1 and len(loc.tracker.lost_times) >= 1
    assert loc.status == "tracking"
    t = np.array([o.t for o in outs])
    late = t > 15.0                                     # restarted from a snapshot and tracking again
    assert late.sum() > 0.8 * 15.0 / LocalizerConfig().keyframe_s
    assert np.median(np.linalg.norm(np.array([o.xy for o in outs])[late] - truth_at(t[late]), axis=1)) < 0.8


def test_online_reports_lost_after_kidnap():
    aps, b, _, _, _ = _scenario(1)
    loc = OnlineLocalizer(aps, "track", LocalizerConfig())
    statuses = []
    for t, a, aoa, s in zip(b.t, b.ap_index, b.aoa_rad, b.sigma_rad):
        if t > T_KIDNAP_S + 10.0:
            break
        loc.add(float(t), aps[a].rx_id, float(aoa), float(s))
        loc.advance()
        statuses.append((float(t), loc.status))
    lost_t = [t for t, s in statuses if s == "lost"]
    assert lost_t and T_KIDNAP_S <= lost_t[0] <= T_KIDNAP_S + 5.0
    assert statuses[-1][1] == "tracking"


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.parametrize("mode", ["track", "snapshot"])
def test_localizer_node_publishes_pose_and_status(tmp_path, mode, ros_processes):  # noqa: F811
    rf_msgs = pytest.importorskip("rf_msgs.msg", reason="rf_msgs not built (make setup)")
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from std_msgs.msg import String

    aps, b, truth_at, _, _ = _scenario(2)
    _write_aps(tmp_path / "aps.yaml", aps)
    upstream = mode == "snapshot"                      # snapshot mode exercises the upstream rf_msgs/Bearing path
    topic_param = "node.upstream_bearing_topics:=[/t_up]" if upstream else "node.bearing_topics:=[/t_be]"
    robot_mac = "02:00:00:00:00:01"
    if True:  # node process lifetime = this block (stopped by the fixture at teardown)
        ros_processes(["python", "-m", "kidnapped.node", "--ros-args", "-p", f"node.aps_file:={tmp_path / 'aps.yaml'}",
               "-p", f"node.mode:={mode}", "-p", topic_param, "-p", "node.pose_topic:=/t_pose",
               "-p", "node.status_topic:=/t_status", "-p", f"node.robot_id:={robot_mac}"])
        poses, status = [], []
        with ros_test_node() as node:
            node.create_subscription(PoseWithCovarianceStamped, "/t_pose", poses.append, 1000)
            node.create_subscription(String, "/t_status", lambda m: status.append(m.data), 100)
            if upstream:
                pub = node.create_publisher(rf_msgs.Bearing, "/t_up", 1000)
            else:
                pub = node.create_publisher(rf_msgs.BearingEstimate, "/t_be", 1000)
            assert spin_until(node, lambda: pub.get_subscription_count() > 0, 30.0), "localizer did not subscribe"
            mac = bytes(int(x, 16) for x in robot_mac.split(":"))
            wall0 = time.monotonic()
            for i, (t, a, aoa, s) in enumerate(zip(b.t, b.ap_index, b.aoa_rad, b.sigma_rad)):
                if t > 20.0:
                    break
                m = rf_msgs.Bearing() if upstream else rf_msgs.BearingEstimate()
                m.header.stamp.sec, m.header.stamp.nanosec = int(t), int((t - int(t)) * 1e9)
                m.txmac, m.seq = mac, i
                if upstream:
                    m.ap_id, m.aoa = int(a), [float(aoa)]
                else:
                    m.rx_id, m.aoa_rad, m.sigma_aoa_rad = aps[a].rx_id, float(aoa), float(s)
                    m.aod_rad = m.sigma_aod_rad = math.nan
                pub.publish(m)
                # at 5x real time: a burst as fast as Python can publish overflows the node's queue on a busy machine
                while time.monotonic() - wall0 < (t - b.t[0]) / 5.0:
                    node.executor.spin_once(timeout_sec=0.005)
            assert spin_until(node, lambda: len(poses) > 40 and "tracking" in status, 30.0), \
                f"{len(poses)} poses, status {status[-3:]}"
            spin_until(node, lambda: False, 0.5)
    p = poses[-1]
    assert p.header.frame_id == "map"
    t = np.array([q.header.stamp.sec + 1e-9 * q.header.stamp.nanosec for q in poses])
    xy = np.array([[q.pose.pose.position.x, q.pose.pose.position.y] for q in poses])
    e = np.linalg.norm(xy - truth_at(t), axis=1)
    assert np.median(e[t > 5.0]) < 1.0
    assert 0 < p.pose.covariance[0] < 4.0 and 0 < p.pose.covariance[7] < 4.0
    assert p.pose.covariance[35] == pytest.approx(math.pi ** 2)      # yaw not observable from AP-side bearings
    assert status[0] in ("waiting", "tracking")


@pytest.mark.ros
@pytest.mark.slow
def test_localizer_node_uses_odometry_for_track_and_heading(tmp_path, ros_processes):  # noqa: F811
    """``node.odom_topic``: nav_msgs/Odometry into track mode (kidnapped.track); the initialpose then carries the
    robot's heading with a finite variance instead of yaw 0 / π²."""
    rf_msgs = pytest.importorskip("rf_msgs.msg", reason="rf_msgs not built (make setup)")
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from wiros.ros.convert import set_yaw, yaw_from_quaternion

    from kidnapped.synthetic import make_run

    run = make_run(0, errors="wiros_real", duration_s=40.0, t_kidnap_s=1e9)
    assert run.odom is not None
    _write_aps(tmp_path / "aps.yaml", run.aps)
    ros_processes(["python", "-m", "kidnapped.node", "--ros-args", "-p", f"node.aps_file:={tmp_path / 'aps.yaml'}",
                   "-p", "node.mode:=track", "-p", "node.bearing_topics:=[/t_be]", "-p", "node.odom_topic:=/t_odom",
                   "-p", "node.pose_topic:=/t_pose"])
    poses = []
    b, od = run.bearings, run.odom
    events = sorted([(float(t), 0, i) for i, t in enumerate(b.t)] + [(float(t), 1, i) for i, t in enumerate(od.t)])
    with ros_test_node() as node:
        node.create_subscription(PoseWithCovarianceStamped, "/t_pose", poses.append, 1000)
        pub_b = node.create_publisher(rf_msgs.BearingEstimate, "/t_be", 1000)
        pub_o = node.create_publisher(Odometry, "/t_odom", 1000)
        assert spin_until(node, lambda: pub_b.get_subscription_count() > 0 and pub_o.get_subscription_count() > 0,
                          30.0), "localizer did not subscribe"
        wall0 = time.monotonic()
        for t, kind, i in events:
            if kind == 0:
                m = rf_msgs.BearingEstimate()
                m.rx_id, m.aoa_rad, m.sigma_aoa_rad = run.aps[int(b.ap_index[i])].rx_id, float(b.aoa_rad[i]), \
                    float(b.sigma_rad[i])
                m.aod_rad = m.sigma_aod_rad = math.nan
                m.txmac, m.seq = bytes(6), i
                msg, pub = m, pub_b
            else:
                msg, pub = Odometry(), pub_o
                msg.pose.pose.position.x, msg.pose.pose.position.y = map(float, od.poses[i, :2])
                set_yaw(msg.pose.pose.orientation, float(od.poses[i, 2]))
            msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int((t - int(t)) * 1e9)
            pub.publish(msg)
            while time.monotonic() - wall0 < (t - events[0][0]) / 5.0:      # 5x real time, as the test above
                node.executor.spin_once(timeout_sec=0.005)
        assert spin_until(node, lambda: any(p.header.stamp.sec > 35 for p in poses), 30.0), f"{len(poses)} poses"
    t = np.array([p.header.stamp.sec + 1e-9 * p.header.stamp.nanosec for p in poses])
    xy = np.array([[p.pose.pose.position.x, p.pose.pose.position.y] for p in poses])
    late = t > 20.0
    assert np.median(np.linalg.norm(xy[late] - run.truth_xy(t[late]), axis=1)) < 0.6
    yaw = np.array([yaw_from_quaternion(p.pose.pose.orientation) for p in poses])
    var = np.array([p.pose.covariance[35] for p in poses])
    d = run.truth_xy(t[late] + 0.05) - run.truth_xy(t[late] - 0.05)
    err = np.remainder(yaw[late] - np.arctan2(d[:, 1], d[:, 0]) + np.pi, 2 * np.pi) - np.pi
    assert np.all(var[late] < 0.1) and np.degrees(np.median(np.abs(err))) < 10.0
