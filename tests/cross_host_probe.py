"""A ROS 2 observer for tests/test_cross_host.py, run as its own process (inside the SLAM side's network namespace).

``python tests/cross_host_probe.py --bearing-topic T [...] [--markers-topic M] [--pose-topic P] [--period-s S]``
``python tests/cross_host_probe.py --publish T [--rate-hz R] [--payload-bytes N]``

With ``--publish``: publishes a dummy rf_msgs/BearingEstimate on T at R Hz (stamped now; its ``rx_id`` padded with N
bytes, so that the bytes a message costs on the wire are known), prints ``probe
publishing`` and runs until SIGINT/SIGTERM (the other end of a discovery check). Otherwise it subscribes to the BearingEstimate topics, SLAM's AP markers and pose, prints ``probe ready`` once spinning, then one
JSON line per period (``probe {...}``) until SIGINT/SIGTERM:

- ``bearings``: messages received per topic;
- ``publishers``: per topic (bearings, ``/odom``, ``/clock``), the publishers this process has discovered;
- ``age_ms``: per topic, the median over every message so far of (now - header stamp) in ms, "now" being the
  newest ``/clock`` received when the graph runs on simulated time, else this host's wall clock. The stamp is set
  where the CSI was received (the other host), so this is processing + transport latency (+ the clock offset
  between the hosts when on wall time);
- ``clock``: the newest ``/clock`` (s) or null;
- ``poses``: SLAM poses received, ``last_pose_stamp``: the newest pose's stamp (s);
- ``aps``: the latest AP map, ``{ap_id: [x, y, sigma_xy]}`` from the SPHERE + TEXT marker pairs.
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import sys
import threading
import time


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cross_host_probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--bearing-topic", action="append", default=[])
    p.add_argument("--markers-topic", default="/slam_node/ap_markers")
    p.add_argument("--pose-topic", default="/slam_node/pose")
    p.add_argument("--period-s", type=float, default=1.0)
    p.add_argument("--publish", metavar="TOPIC")
    p.add_argument("--rate-hz", type=float, default=20.0)
    p.add_argument("--payload-bytes", type=int, default=0)
    args = p.parse_args(argv)
    if args.publish:
        return publish(args.publish, args.rate_hz, args.payload_bytes)

    import rclpy
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.executors import ExternalShutdownException
    from rf_msgs.msg import BearingEstimate
    from rosgraph_msgs.msg import Clock
    from visualization_msgs.msg import MarkerArray

    def stamp_s(stamp) -> float:
        return stamp.sec + 1e-9 * stamp.nanosec

    lock = threading.Lock()
    counts = {t: 0 for t in args.bearing_topic}
    ages: dict[str, list[float]] = {t: [] for t in args.bearing_topic}
    state = {"poses": 0, "last_pose_stamp": None, "aps": {}, "clock": None}

    rclpy.init()
    node = rclpy.create_node("wiros_cross_host_probe")

    def on_bearing(topic: str):
        def cb(msg) -> None:
            with lock:
                counts[topic] += 1
                now = state["clock"] if state["clock"] is not None else time.time()
                ages[topic].append(1e3 * (now - stamp_s(msg.header.stamp)))
        return cb

    def on_pose(msg) -> None:
        with lock:
            state["poses"] += 1
            state["last_pose_stamp"] = stamp_s(msg.header.stamp)

    def on_markers(msg) -> None:
        spheres = {int(m.id): m for m in msg.markers if m.type == m.SPHERE}
        aps = {}
        for m in msg.markers:
            if m.type == m.TEXT_VIEW_FACING and int(m.id) - 2 in spheres:
                s = spheres[int(m.id) - 2]
                aps[m.text] = [s.pose.position.x, s.pose.position.y, max(s.scale.x, 0.2) / 2]
        with lock:
            state["aps"] = aps

    def on_clock(msg) -> None:
        with lock:
            state["clock"] = stamp_s(msg.clock)

    node.create_subscription(Clock, "/clock", on_clock, 10)
    for t in args.bearing_topic:
        node.create_subscription(BearingEstimate, t, on_bearing(t), 500)
    node.create_subscription(PoseWithCovarianceStamped, args.pose_topic, on_pose, 50)
    node.create_subscription(MarkerArray, args.markers_topic, on_markers, 5)

    watched = [*args.bearing_topic, "/odom", "/clock"]

    def report() -> None:
        pubs = {t: node.count_publishers(t) for t in watched}
        with lock:
            age = {t: round(statistics.median(v), 1) for t, v in ages.items() if v}
            doc = {"t": time.time(), "bearings": dict(counts), "publishers": pubs, "age_ms": age,
                   **state}
        print("probe " + json.dumps(doc), flush=True)

    node.create_timer(args.period_s, report)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print("probe ready", flush=True)
    try:
        while not stop.is_set():
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


def publish(topic: str, rate_hz: float, payload_bytes: int = 0) -> int:
    import math

    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rf_msgs.msg import BearingEstimate

    rclpy.init()
    node = rclpy.create_node("wiros_cross_host_talker")
    pub = node.create_publisher(BearingEstimate, topic, 10)

    def tick() -> None:
        m = BearingEstimate()
        m.header.stamp = node.get_clock().now().to_msg()
        m.rx_id, m.txmac, m.chan, m.bw = "probe" + "x" * payload_bytes, bytes(6), 36, 20
        m.aoa_rad, m.sigma_aoa_rad, m.has_aod = 0.0, 0.1, False
        m.aod_rad = m.sigma_aod_rad = math.nan
        pub.publish(m)

    node.create_timer(1.0 / rate_hz, tick)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print("probe publishing", flush=True)
    try:
        while not stop.is_set():
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
