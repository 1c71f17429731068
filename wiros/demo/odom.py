"""``python -m wiros.demo.odom``: the simulated robot's wheel odometry as nav_msgs/Odometry on ``/odom``.

Samples are on a fixed grid of the scene clock (:mod:`wiros.demo.clock`), stamped ``epoch + t_sim`` like every
message of the demo. The odometry is the simulator's (with the demo's kidnap applied: it does not
see the teleport). Parameters are flags: --scene, --seed, --robot, --registry, --rate-hz, --topic.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wiros.demo.odom", description=__doc__.split("\n\n")[0])
    p.add_argument("--scene", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--robot", default="robot")
    p.add_argument("--registry", required=True, type=Path)
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--topic", default="/odom")
    args, ros_args = p.parse_known_args(argv)

    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.executors import ExternalShutdownException

    from rclpy.clock import Clock, ClockType

    from wiros.demo.clock import open_clock
    from wiros.demo.scenario import KidnapSpec, apply_kidnap
    from wiros.demo.source import KIDNAP_ENV
    from wiros.sim import Scene, Simulator
    from wiros.ros.convert import time_to_msg
    from wiros.sim.motion import odometry_message

    sim = Simulator(Scene.load(args.scene), seed=args.seed)
    if os.environ.get(KIDNAP_ENV):
        apply_kidnap(sim, KidnapSpec.from_env(os.environ[KIDNAP_ENV]))
    odom = sim.odometry(args.robot)
    period_s = 1.0 / args.rate_hz

    rclpy.init(args=[sys.argv[0], *ros_args])
    node = rclpy.create_node("wiros_sim_odometry")
    pub = node.create_publisher(Odometry, args.topic, 20)
    state: dict[str, Any] = {"clock": None, "k": 0}     # the scene clock once open, the next sample index

    def publish(t_sim: float, epoch: float) -> None:
        pose = odom.pose_at(t_sim)
        prev = odom.pose_at(max(0.0, t_sim - 0.1))
        v = math.hypot(*(pose[:2] - prev[:2])) / 0.1
        w = math.remainder(pose[2] - prev[2], 2 * math.pi) / 0.1
        t = epoch + t_sim
        d = odometry_message(t, pose, (v, w))
        m = Odometry()
        m.header.stamp = time_to_msg(t)
        m.header.frame_id, m.child_frame_id = d["header"]["frame_id"], d["child_frame_id"]
        pp = d["pose"]["pose"]
        m.pose.pose.position.x, m.pose.pose.position.y = pp["position"]["x"], pp["position"]["y"]
        m.pose.pose.orientation.z, m.pose.pose.orientation.w = pp["orientation"]["z"], pp["orientation"]["w"]
        m.pose.covariance = [float(c) for c in d["pose"]["covariance"]]
        m.twist.twist.linear.x, m.twist.twist.angular.z = float(v), float(w)
        pub.publish(m)

    def tick() -> None:
        clock = state["clock"]
        if clock is None:
            clock = state["clock"] = open_clock(args.registry)
            if clock is None:
                return
            node.get_logger().info(f"epoch {clock.epoch_unix_s:.3f}: publishing {args.topic} at {args.rate_hz} Hz")
        # samples on a fixed grid of simulated time (k / rate), caught up in bounded steps: the same odometry
        # messages whatever the scheduling, and none while the scene clock is paused
        now, epoch = clock.now_s(), clock.epoch_unix_s
        for _ in range(50):
            t_k = state["k"] * period_s
            if t_k > now:
                break
            publish(t_k, epoch)
            state["k"] += 1

    node.create_timer(period_s / 2, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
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
