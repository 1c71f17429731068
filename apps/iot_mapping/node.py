"""``iot_mapper`` (``ros2 run iot_mapping iot_mapper``): the ROS 2 adapter of :func:`iot_mapping.mapper.map_devices`.

In: robot-side rf_msgs/BearingEstimate on ``node.bearing_topic`` (only ``rx_id == node.robot_id``) and the robot pose on
``node.pose_topic`` (geometry_msgs/PoseWithCovarianceStamped, or nav_msgs/Odometry with ``node.pose_type: odometry``).
Out: every ``node.update_period_s`` a visualization_msgs/MarkerArray on ``node.marker_topic`` (frame ``node.frame_id``):
per resolved device a sphere (ns ``devices``), a 2-sigma covariance ellipse (``ellipses``, LINE_STRIP) and a text
label with the MAC (``labels``). Parameters: wiros/config/iot_mapper.yaml (``config_file``), keys overridable as
``mapper.<key>`` / ``node.<key>``.
"""

from __future__ import annotations

import dataclasses
import math
import sys

from wiros.resources import config_path
from typing import Any

import numpy as np

NODE_NAME = "iot_mapper"
DEFAULT_CONFIG = config_path("iot_mapper.yaml")
NODE_DEFAULTS: dict[str, Any] = {
    "robot_id": "", "bearing_topic": "/bearing_estimate", "pose_topic": "/pose", "pose_type": "pose_cov",
    "marker_topic": "~/devices", "frame_id": "map", "update_period_s": 2.0, "max_bearings": 200000,
}


def ellipse_points(xy, cov, n_sigma: float = 2.0, n: int = 32) -> np.ndarray:
    """(n+1, 2) closed outline of the ``n_sigma`` covariance ellipse of a 2-D estimate."""
    w, v = np.linalg.eigh(np.asarray(cov, float))
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    circle = np.stack([np.cos(a), np.sin(a)], 1) * (n_sigma * np.sqrt(np.clip(w, 0.0, None)))
    return np.asarray(xy, float) + circle @ v.T


def main(argv: list[str] | None = None) -> int:
    from geometry_msgs.msg import Point, PoseWithCovarianceStamped
    from nav_msgs.msg import Odometry
    from wiros.ros.convert import bearing_from_estimate_msg, set_yaw, time_from_msg, yaw_from_quaternion
    from wiros.ros.runtime import run_node
    from rclpy.node import Node
    from rf_msgs.msg import BearingEstimate
    from visualization_msgs.msg import Marker, MarkerArray

    from iot_mapping.mapper import MapperConfig, map_devices
    from wiros.io import read_yaml
    from wiros.bearing.types import Bearing

    class IotMapperNode(Node):
        def __init__(self) -> None:
            super().__init__(NODE_NAME)
            path = self.declare_parameter("config_file", "").value or DEFAULT_CONFIG
            data = read_yaml(path) or {}                # a missing config file is an error, not the defaults
            base = dataclasses.asdict(MapperConfig.from_dict(data.get("mapper")))
            for name, value in base.items():
                base[name] = self.declare_parameter(f"mapper.{name}", value).value
            node_d = dict(NODE_DEFAULTS)
            node_d.update(data.get("node") or {})
            for name, value in list(node_d.items()):
                node_d[name] = self.declare_parameter(f"node.{name}", value).value
            if not node_d["robot_id"]:
                raise SystemExit(f"{NODE_NAME}: parameter node.robot_id (rx_id of the robot's receiver) is required")
            if node_d["pose_type"] not in ("pose_cov", "odometry"):
                raise SystemExit(f"{NODE_NAME}: node.pose_type must be pose_cov or odometry")
            self.p, self.cfg = node_d, MapperConfig.from_dict(base)
            self.robot = str(node_d["robot_id"]).lower()
            self.poses: list[tuple[float, float, float, float]] = []
            self.bearings: list[Bearing] = []
            self.n_dropped = 0
            ptype = Odometry if node_d["pose_type"] == "odometry" else PoseWithCovarianceStamped
            self.create_subscription(ptype, node_d["pose_topic"], self.on_pose, 100)
            self.create_subscription(BearingEstimate, node_d["bearing_topic"], self.on_bearing, 500)
            self.pub = self.create_publisher(MarkerArray, node_d["marker_topic"], 1)
            self.create_timer(float(node_d["update_period_s"]), self.update)
            self.get_logger().info(f"{NODE_NAME}: robot {self.robot}, bearings {node_d['bearing_topic']}, "
                                   f"poses {node_d['pose_topic']} -> {node_d['marker_topic']}")

        def on_pose(self, msg: Any) -> None:
            p = msg.pose.pose.position
            yaw = yaw_from_quaternion(msg.pose.pose.orientation)
            t = time_from_msg(msg.header.stamp)
            if self.poses and t <= self.poses[-1][0]:
                self.n_dropped += 1
                return
            self.poses.append((t, float(p.x), float(p.y), yaw))

        def on_bearing(self, msg: Any) -> None:
            b = bearing_from_estimate_msg(msg)
            if b.rx_id.lower() != self.robot or not math.isfinite(b.aoa_rad) or not b.sigma_aoa_rad > 0:
                self.n_dropped += 1
                return
            self.bearings.append(b)
            if len(self.bearings) > int(self.p["max_bearings"]):
                del self.bearings[: len(self.bearings) // 10]

        def update(self) -> None:
            if len(self.poses) < 2 or not self.bearings:
                return
            devices = map_devices(np.array(self.poses), self.bearings, self.robot, self.cfg)
            arr = MarkerArray()
            clear = Marker()
            clear.action = Marker.DELETEALL
            arr.markers.append(clear)
            stamp = self.get_clock().now().to_msg()
            for j, d in enumerate(d for d in devices if d.status == "ok"):
                for ns, mtype in (("devices", Marker.SPHERE), ("ellipses", Marker.LINE_STRIP),
                                  ("labels", Marker.TEXT_VIEW_FACING)):
                    m = Marker()
                    m.header.stamp, m.header.frame_id = stamp, self.p["frame_id"]
                    m.ns, m.id, m.type, m.action = ns, j, mtype, Marker.ADD
                    set_yaw(m.pose.orientation, 0.0)
                    m.color.r, m.color.g, m.color.b, m.color.a = 1.0, 0.5, 0.0, 0.9
                    if mtype == Marker.SPHERE:
                        m.pose.position.x, m.pose.position.y = d.x, d.y
                        m.scale.x = m.scale.y = m.scale.z = 0.2
                    elif mtype == Marker.LINE_STRIP:
                        m.scale.x = 0.03
                        m.points = [Point(x=float(x), y=float(y)) for x, y in ellipse_points((d.x, d.y), d.cov)]
                    else:
                        m.pose.position.x, m.pose.position.y, m.pose.position.z = d.x, d.y, 0.4
                        m.scale.z = 0.25
                        m.text = d.mac
                    arr.markers.append(m)
            self.pub.publish(arr)

    return run_node(IotMapperNode, NODE_NAME, argv, doc=__doc__, config=DEFAULT_CONFIG)


if __name__ == "__main__":
    sys.exit(main())
