"""``localizer`` (``ros2 run kidnapped localizer``): the ROS 2 adapter of :class:`kidnapped.online.OnlineLocalizer`.

In: rf_msgs/BearingEstimate on ``node.bearing_topics`` and, as a fallback, upstream rf_msgs/Bearing on
``node.upstream_bearing_topics`` (``ap_id`` = index into the APS file, ``aoa[0]``, sigma ``node.default_sigma_deg``).
Out: geometry_msgs/PoseWithCovarianceStamped on ``node.pose_topic`` (default ``initialpose``, frame ``node.frame_id``:
what AMCL / Nav2 take as an initial pose; x/y covariance from the solver; the yaw unobservable from AP-side bearings,
so 0 with variance π², except in track mode with odometry, which estimates the heading; z/roll/pitch 1e6) and
std_msgs/String on ``node.status_topic``: ``waiting`` | ``tracking`` | ``lost``, published on every change and every
``node.status_period_s``. Optional nav_msgs/Odometry on
``node.odom_topic`` (empty: none): track mode then joins its keyframes by the wheel odometry (kidnapped.track).
Parameters: wiros/config/localizer.yaml (``config_file``), each key overridable as ``localizer.<key>`` /
``node.<key>``. Time is taken from the bearing stamps (so bag playback works).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

from wiros.resources import config_path
from typing import Any

NODE_NAME = "localizer"
DEFAULT_CONFIG = config_path("localizer.yaml")
NODE_DEFAULTS: dict[str, Any] = {
    "mode": "track", "robot_id": "", "aps_file": "", "bearing_topics": ["/bearing_estimate"],
    "upstream_bearing_topics": [""], "default_sigma_deg": 7.0, "pose_topic": "initialpose",
    "status_topic": "~/status", "frame_id": "map", "status_period_s": 1.0, "odom_topic": "",
}


def load_node_config(path: str | None) -> tuple[dict, dict]:
    """``(localizer section, node section with defaults)`` of the YAML at ``path`` (default: the packaged one)."""
    from wiros.io import read_yaml

    data = read_yaml(Path(path) if path else DEFAULT_CONFIG) or {}     # missing: an error, not the defaults
    node = dict(NODE_DEFAULTS)
    node.update(data.get("node") or {})
    return dict(data.get("localizer") or {}), node


def pose_msg_fields(xy, cov, yaw_var: float = math.pi ** 2) -> tuple[list[float], list[float]]:
    """``(position xyz, 36-element covariance)`` of a 2-D fix for PoseWithCovariance (yaw unobserved: π²)."""
    c = [0.0] * 36
    c[0], c[1], c[6], c[7] = float(cov[0][0]), float(cov[0][1]), float(cov[1][0]), float(cov[1][1])
    c[14] = c[21] = c[28] = 1e6
    c[35] = float(yaw_var)
    return [float(xy[0]), float(xy[1]), 0.0], c


def main(argv: list[str] | None = None) -> int:
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry as OdometryMsg
    from wiros.ros.convert import (BearingMessageError, bearing_from_estimate_msg, bearing_from_upstream_msg,
                                   set_yaw, time_from_msg, time_to_msg, yaw_from_quaternion)
    from wiros.ros.runtime import run_node
    from rclpy.node import Node
    from rf_msgs.msg import Bearing as UpstreamBearing
    from rf_msgs.msg import BearingEstimate
    from std_msgs.msg import String

    from kidnapped.aps import load_aps
    from kidnapped.config import LocalizerConfig
    from kidnapped.online import OnlineLocalizer

    class LocalizerNode(Node):
        def __init__(self) -> None:
            super().__init__(NODE_NAME)
            loc_d, node_d = load_node_config(self.declare_parameter("config_file", "").value or None)
            base = dataclasses.asdict(LocalizerConfig.from_dict(loc_d))
            for name, value in base.items():
                base[name] = self.declare_parameter(f"localizer.{name}", value).value
            for name, value in list(node_d.items()):
                node_d[name] = self.declare_parameter(f"node.{name}", value).value
            self.p = node_d
            if not node_d["aps_file"]:
                raise SystemExit(f"{NODE_NAME}: parameter node.aps_file (APS YAML) is required")
            self.aps = load_aps(node_d["aps_file"])
            self.loc = OnlineLocalizer(self.aps, str(node_d["mode"]), LocalizerConfig.from_dict(base))
            self.robot = str(node_d["robot_id"]).lower() or None
            self.default_sigma = math.radians(float(node_d["default_sigma_deg"]))
            self.n_other_tx = 0
            self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, node_d["pose_topic"], 10)
            self.pub_status = self.create_publisher(String, node_d["status_topic"], 10)
            topics = [t for t in node_d["bearing_topics"] if t]
            up = [t for t in node_d["upstream_bearing_topics"] if t]
            for topic in topics:
                self.create_subscription(BearingEstimate, topic, self.on_estimate, 500)
            for topic in up:
                self.create_subscription(UpstreamBearing, topic, self.on_upstream, 500)
            if node_d["odom_topic"]:
                self.create_subscription(OdometryMsg, node_d["odom_topic"], self.on_odom, 50)
            self.last_status: str | None = None
            self.create_timer(float(node_d["status_period_s"]), self.publish_status)
            self.get_logger().info(f"{NODE_NAME}: {node_d['mode']} mode, {len(self.aps)} APs, bearings {topics}, "
                                   f"upstream {up}, odometry {node_d['odom_topic'] or 'none'} -> {node_d['pose_topic']}")

        def _mine(self, txmac: str) -> bool:
            if self.robot is None or txmac == self.robot:
                return True
            self.n_other_tx += 1
            return False

        def on_estimate(self, msg: Any) -> None:
            b = bearing_from_estimate_msg(msg)
            if self._mine(b.txmac):
                self.loc.add(b.t, b.rx_id, b.aoa_rad, b.sigma_aoa_rad, b.seq)
                self.step()

        def on_odom(self, msg: Any) -> None:
            p = msg.pose.pose
            self.loc.add_odometry(time_from_msg(msg.header.stamp), p.position.x, p.position.y,
                                  yaw_from_quaternion(p.orientation))

        def on_upstream(self, msg: Any) -> None:
            try:
                b = bearing_from_upstream_msg(msg, self.default_sigma)
            except BearingMessageError:
                self.loc.n_bad += 1
                return
            if self._mine(b.txmac):     # upstream names the receiver by its index in the APS file
                self.loc.add_index(b.t, int(msg.ap_id), b.aoa_rad, b.sigma_aoa_rad, b.seq)
                self.step()

        def step(self) -> None:
            for fix in self.loc.advance():
                out = PoseWithCovarianceStamped()
                out.header.stamp = time_to_msg(fix.t)
                out.header.frame_id = self.p["frame_id"]
                pos, cov = pose_msg_fields(fix.xy, fix.cov, fix.yaw_var)
                out.pose.pose.position.x, out.pose.pose.position.y, out.pose.pose.position.z = pos
                set_yaw(out.pose.pose.orientation, fix.yaw_rad if fix.yaw_rad is not None else 0.0)
                out.pose.covariance = cov
                self.pub_pose.publish(out)
            if self.loc.status != self.last_status:
                self.publish_status()

        def publish_status(self) -> None:
            self.last_status = self.loc.status
            self.pub_status.publish(String(data=self.loc.status))

    return run_node(LocalizerNode, NODE_NAME, argv, doc=__doc__, config=DEFAULT_CONFIG)


if __name__ == "__main__":
    sys.exit(main())
