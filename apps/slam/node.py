"""``slam_node``: the ROS 2 adapter of :class:`wiros_slam.SlamBackend` (params, topics, conversion only).

In: nav_msgs/Odometry (``node.odom_topic``) and rf_msgs/BearingEstimate (``node.bearing_topics``).
Optionally in: geometry_msgs/PoseWithCovarianceStamped global fixes on ``node.relocalization_topic`` (e.g. the
kidnapped localizer's ``initialpose``): a consistent jump away from the SLAM pose re-anchors it
(:meth:`SlamBackend.offer_fix`); with ``node.relocalization_status_topic`` (std_msgs/String, the localizer's
``~/status``) only fixes received while it says ``tracking`` count.
Out: geometry_msgs/PoseWithCovarianceStamped (corrected pose at every odometry message), nav_msgs/Path (optimised
keyframes), visualization_msgs/MarkerArray (AP map) and geometry_msgs/TransformStamped (map -> odom) on a topic.
Parameters: wiros/config/slam_node.yaml (``config_file`` parameter), each key overridable as ``slam.<key>`` /
``node.<key>``.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from .backend import SlamBackend
from .config import load_config, slam_config_from_dict
from .io import read_aps_yaml


def main(argv: list[str] | None = None) -> int:
    from wiros.ros.convert import bearing_from_estimate_msg, set_yaw, time_from_msg, time_to_msg, yaw_from_quaternion
    from wiros.ros.runtime import run_node
    from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped, TransformStamped
    from nav_msgs.msg import Odometry, Path
    from rclpy.node import Node
    from rf_msgs.msg import BearingEstimate
    from visualization_msgs.msg import Marker, MarkerArray

    class SlamNode(Node):
        def __init__(self) -> None:
            super().__init__("slam_node")
            cfg_file = self.declare_parameter("config_file", "").value
            base_cfg, node_cfg = load_config(cfg_file or None)
            import dataclasses
            slam_d = {f.name: getattr(base_cfg, f.name) for f in dataclasses.fields(base_cfg)}
            for name, value in list(slam_d.items()):
                if name == "robot_mount":
                    continue
                value = float(value) if isinstance(value, float) else value
                slam_d[name] = self.declare_parameter(f"slam.{name}", value).value
            node_cfg.setdefault("relocalization_status_topic", "")   # std_msgs/String: fixes count when "tracking"
            for name, value in list(node_cfg.items()):
                node_cfg[name] = self.declare_parameter(f"node.{name}", value).value
            self.p = node_cfg
            if not node_cfg.get("aps_file"):
                raise SystemExit("slam_node: parameter node.aps_file (APS YAML) is required")
            self.aps = read_aps_yaml(node_cfg["aps_file"])
            self.be = SlamBackend(self.aps, str(node_cfg.get("robot_id", "robot")),
                                  str(node_cfg.get("robot_mac") or "") or None, slam_config_from_dict(slam_d))
            self.pub_pose = self.create_publisher(PoseWithCovarianceStamped, node_cfg.get("pose_topic", "~/pose"), 10)
            self.pub_path = self.create_publisher(Path, node_cfg.get("path_topic", "~/path"), 1)
            self.pub_markers = self.create_publisher(MarkerArray, node_cfg.get("markers_topic", "~/ap_markers"), 1)
            self.pub_tf = self.create_publisher(TransformStamped, node_cfg.get("map_to_odom_topic", "~/map_to_odom"), 10)
            self.create_subscription(Odometry, node_cfg.get("odom_topic", "/odom"), self.on_odom, 50)
            fix_topic = node_cfg.get("relocalization_topic", "")
            if fix_topic:       # global fixes (the kidnapped localizer): a consistent jump re-anchors SLAM
                self.create_subscription(PoseWithCovarianceStamped, fix_topic, self.on_fix, 50)
            self.fix_status: str | None = None       # None = no status topic: every fix is a candidate
            status_topic = node_cfg.get("relocalization_status_topic", "")
            if fix_topic and status_topic:      # the localizer's waiting | tracking | lost
                from std_msgs.msg import String
                self.fix_status = "waiting"
                self.create_subscription(String, status_topic, self.on_fix_status, 10)
            topics = node_cfg.get("bearing_topics") or ["/bearing_estimate"]
            for topic in topics:
                self.create_subscription(BearingEstimate, topic, self.on_bearing, 200)
            self.map_frame = node_cfg.get("map_frame", "map")
            self.odom_frame = node_cfg.get("odom_frame", "odom")
            self.get_logger().info(f"slam_node: {len(self.aps)} APs, odom {node_cfg.get('odom_topic')}, "
                                   f"bearings {topics}")

        def shutdown(self) -> None:
            """Log what the back end did with its inputs (counts by reason) once, at the end. (Publishing a final,
            converged map here is not possible: by now SIGINT has invalidated the context.)"""
            self.get_logger().info("slam stats: " + ", ".join(f"{k} {v}" for k, v in self.be.stats.items()))

        def on_bearing(self, msg: Any) -> None:
            try:
                self.be.add_bearing(bearing_from_estimate_msg(msg))
            except (ValueError, TypeError) as exc:   # malformed message: count and go on
                self.be.stats["dropped_bad_value"] += 1
                self.get_logger().debug(f"bad bearing: {exc}")

        def on_fix(self, msg: Any) -> None:
            p, c = msg.pose.pose.position, msg.pose.covariance
            cov = np.array([[c[0], c[1]], [c[6], c[7]]], float)
            if self.be.offer_fix(time_from_msg(msg.header.stamp), np.array([p.x, p.y]), cov, self.fix_status):
                self.get_logger().warning(f"slam_node: relocalized at ({p.x:.1f}, {p.y:.1f}): new segment "
                                          f"{len(self.be.segment_starts_s) + 1} (kidnap)")

        def on_fix_status(self, msg: Any) -> None:
            self.fix_status = str(msg.data)

        def on_odom(self, msg: Any) -> None:
            p = msg.pose.pose
            k = self.be.add_odometry(time_from_msg(msg.header.stamp), p.position.x, p.position.y,
                                     yaw_from_quaternion(p.orientation))
            if not self.be.kf_t:
                return
            t, pose, cov = self.be.current_pose()
            out = PoseWithCovarianceStamped()
            out.header.stamp = msg.header.stamp
            out.header.frame_id = self.map_frame
            out.pose.pose.position.x, out.pose.pose.position.y = pose.x(), pose.y()
            set_yaw(out.pose.pose.orientation, pose.theta())
            c = [0.0] * 36
            c[0], c[1], c[5], c[6], c[7], c[11] = cov[0, 0], cov[0, 1], cov[0, 2], cov[1, 0], cov[1, 1], cov[1, 2]
            c[30], c[31], c[35] = cov[2, 0], cov[2, 1], cov[2, 2]
            c[14] = c[21] = c[28] = 1e6
            out.pose.covariance = c
            self.pub_pose.publish(out)
            m2o = self.be.map_to_odom()
            tf = TransformStamped()
            tf.header = out.header
            tf.child_frame_id = self.odom_frame
            tf.transform.translation.x, tf.transform.translation.y = m2o.x(), m2o.y()
            set_yaw(tf.transform.rotation, m2o.theta())
            self.pub_tf.publish(tf)
            if k is not None:
                self.publish_map(msg.header.stamp)

        def publish_map(self, stamp: Any) -> None:
            kt, poses = self.be.keyframes()
            path = Path()
            path.header.stamp = stamp
            path.header.frame_id = self.map_frame
            for t, (x, y, yaw) in zip(kt, poses):
                ps = PoseStamped()
                ps.header.frame_id = self.map_frame
                ps.header.stamp = time_to_msg(float(t))
                ps.pose.position.x, ps.pose.position.y = float(x), float(y)
                set_yaw(ps.pose.orientation, float(yaw))
                path.poses.append(ps)
            self.pub_path.publish(path)
            arr = MarkerArray()
            for j, (ap_id, (xy, yaw, cov)) in enumerate(sorted(self.be.ap_estimates().items())):
                for kind, mtype in ((0, Marker.SPHERE), (1, Marker.ARROW), (2, Marker.TEXT_VIEW_FACING)):
                    m = Marker()
                    m.header.stamp = stamp
                    m.header.frame_id = self.map_frame
                    m.ns, m.id, m.type, m.action = "wiros_aps", 3 * j + kind, mtype, Marker.ADD
                    m.pose.position.x, m.pose.position.y = float(xy[0]), float(xy[1])
                    set_yaw(m.pose.orientation, float(yaw))
                    s_xy = float(np.sqrt(max(cov[0, 0], cov[1, 1])))
                    m.scale.x = m.scale.y = m.scale.z = max(0.2, 2 * s_xy) if kind == 0 else 0.3
                    if kind == 1:
                        m.scale.x, m.scale.y, m.scale.z = 1.0, 0.1, 0.1
                    if kind == 2:
                        m.text = ap_id
                        m.pose.position.z = 0.5
                    m.color.r, m.color.g, m.color.b, m.color.a = 0.1, 0.6, 1.0, 0.8
                    arr.markers.append(m)
            self.pub_markers.publish(arr)

    from wiros_slam.config import DEFAULT_CONFIG

    return run_node(SlamNode, "slam_node", argv, doc=__doc__, config=DEFAULT_CONFIG)


if __name__ == "__main__":
    sys.exit(main())
