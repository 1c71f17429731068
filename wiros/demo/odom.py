"""``python -m wiros.demo.odom``: the simulated robot's wheel odometry as nav_msgs/Odometry on ``/odom``.

Stamps are on the routers' clock (``epoch + t_sim / time_scale``, the epoch from the scene's registry), so they line
up with the CSI frames' receive stamps. The odometry is the simulator's (with the demo's kidnap applied: it does not
see the teleport). Parameters are flags: --scene, --seed, --robot, --registry, --rate-hz, --topic, --time-scale.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wiros.demo.odom", description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--robot", default="robot")
    p.add_argument("--registry", required=True, type=Path)
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--topic", default="/odom")
    p.add_argument("--time-scale", type=float, default=1.0)
    args, ros_args = p.parse_known_args(argv)

    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException

    from wiros.demo.clock import read_epoch
    from wiros.demo.scenario import KidnapSpec, apply_kidnap
    from wiros.demo.source import KIDNAP_ENV
    from wiros.sim import Scene, Simulator
    from wiros.sim.motion import odometry_message

    sim = Simulator(Scene.load(args.scene), seed=args.seed)
    if os.environ.get(KIDNAP_ENV):
        apply_kidnap(sim, KidnapSpec.from_env(os.environ[KIDNAP_ENV]))
    odom = sim.odometry(args.robot)

    rclpy.init(args=[sys.argv[0], *ros_args])
    node = rclpy.create_node("wiros_sim_odometry")
    pub = node.create_publisher(Odometry, args.topic, 20)
    state = {"epoch": None, "n": 0}

    def tick() -> None:
        if state["epoch"] is None:
            state["epoch"] = read_epoch(args.registry)
            if state["epoch"] is None:
                return
            node.get_logger().info(f"epoch {state['epoch']:.3f}: publishing {args.topic} at {args.rate_hz} Hz")
        import time
        t_sim = (time.time() - state["epoch"]) * args.time_scale
        if t_sim < 0:
            return
        pose = odom.pose_at(t_sim)
        prev = odom.pose_at(max(0.0, t_sim - 0.1))
        v = math.hypot(*(pose[:2] - prev[:2])) / 0.1
        w = math.remainder(pose[2] - prev[2], 2 * math.pi) / 0.1
        d = odometry_message(state["epoch"] + t_sim / args.time_scale, pose, (v, w))
        m = Odometry()
        m.header.stamp.sec, m.header.stamp.nanosec = d["header"]["stamp"]["sec"], d["header"]["stamp"]["nanosec"]
        m.header.frame_id, m.child_frame_id = d["header"]["frame_id"], d["child_frame_id"]
        pp = d["pose"]["pose"]
        m.pose.pose.position.x, m.pose.pose.position.y = pp["position"]["x"], pp["position"]["y"]
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = pp["orientation"]["z"], pp["orientation"]["w"]
        m.pose.covariance = [float(c) for c in d["pose"]["covariance"]]
        m.twist.twist.linear.x, m.twist.twist.angular.z = float(v), float(w)
        pub.publish(m)
        state["n"] += 1

    node.create_timer(1.0 / args.rate_hz, tick)
    node.get_logger().info(f"sim odometry of {args.robot} ready")
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
