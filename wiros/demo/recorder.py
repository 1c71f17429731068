"""The demo's recorder: an rclpy node in the demo process that subscribes to whatever the graph publishes.

It discovers topics by type once a second (so it follows the nodes' own topic names) and keeps compact records:
CSI frames (for the offline algorithm comparison), bearing estimates, status counters, channel switches, poses,
paths, AP markers, strings, odometry and the latest images of each Image topic. Bounded: at most
``max_frames_per_rx`` CSI frames per receiver and ``max_images`` images per topic are kept.
"""

from __future__ import annotations

import math
import threading
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

WANTED = {
    "rf_msgs/msg/Wifi", "rf_msgs/msg/BearingEstimate", "rf_msgs/msg/CsiStatus", "rf_msgs/msg/ChannelSwitch",
    "rf_msgs/msg/AccessPoints", "sensor_msgs/msg/Image", "geometry_msgs/msg/PoseWithCovarianceStamped",
    "geometry_msgs/msg/PoseStamped", "nav_msgs/msg/Path", "nav_msgs/msg/Odometry",
    "visualization_msgs/msg/MarkerArray", "std_msgs/msg/String",
}


def get_message(kind: str) -> Any:
    """The message class of a type name ``pkg/msg/Name``."""
    import importlib
    pkg, _, name = kind.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _t(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def _mac(b: Any) -> str:
    return ":".join(f"{int(x):02x}" for x in bytes(b))


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


@dataclass
class Recording:
    """What the recorder kept, by topic."""

    frames: dict = field(default_factory=lambda: defaultdict(list))       # rx_id -> [Frame]
    csi_counts: dict = field(default_factory=lambda: defaultdict(int))    # topic -> messages received
    bearings: dict = field(default_factory=lambda: defaultdict(list))     # topic -> [(t, rx, tx, aoa, sigma, rssi, ch)]
    status: dict = field(default_factory=dict)                            # topic -> last CsiStatus fields
    switches: list = field(default_factory=list)                          # (topic, t, from, to, downtime, reason)
    poses: dict = field(default_factory=lambda: defaultdict(list))        # topic -> [(t, x, y, yaw, sxx, sxy, syy)]
    paths: dict = field(default_factory=dict)                             # topic -> (N, 4) t, x, y, yaw
    markers: dict = field(default_factory=dict)                           # topic -> [(ns, id, type, x, y, sx, text)]
    marker_lines: dict = field(default_factory=dict)                      # topic -> {id: (N, 2) LINE_STRIP points}
    strings: dict = field(default_factory=lambda: defaultdict(list))      # topic -> [(t_recv, text)]
    odom: dict = field(default_factory=lambda: defaultdict(list))         # topic -> [(t, x, y, yaw)]
    images: dict = field(default_factory=lambda: defaultdict(list))       # topic -> [(t, rgb uint8)]
    image_counts: dict = field(default_factory=lambda: defaultdict(int))
    scans: dict = field(default_factory=lambda: defaultdict(int))
    topics: dict = field(default_factory=dict)                            # topic -> type


class Recorder:
    """Start with :meth:`start` (own rclpy context and thread); :meth:`stop` ends it. Thread-safe reads via lock."""

    def __init__(self, max_frames_per_rx: int = 3000, max_images: int = 3) -> None:
        self.rec = Recording()
        self.lock = threading.Lock()
        self.max_frames = max_frames_per_rx
        self.max_images = max_images
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._subs: dict[str, Any] = {}
        self.error: str | None = None

    def start(self) -> "Recorder":
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)

    # -- handlers ------------------------------------------------------------------------------------------------
    def _handler(self, topic: str, kind: str):
        from wiros.ros.convert import frame_from_wifi_msg
        r = self.rec

        def wifi(m):
            with self.lock:
                r.csi_counts[topic] += 1
                rx = str(m.rx_id)
                if len(r.frames[rx]) < self.max_frames:
                    try:
                        r.frames[rx].append(frame_from_wifi_msg(m))
                    except Exception:  # noqa: BLE001 - a malformed message is skipped, the count stays
                        pass

        def bearing(m):
            with self.lock:
                r.bearings[topic].append((_t(m.header.stamp), str(m.rx_id), _mac(m.txmac), float(m.aoa_rad),
                                          float(m.sigma_aoa_rad), float(m.rssi), int(m.chan)))

        def status(m):
            with self.lock:
                r.status[topic] = {"rx_id": m.rx_id, "datagrams_received": int(m.datagrams_received),
                                   "frames_published": int(m.frames_published),
                                   "drops": dict(zip(list(m.drop_reasons), [int(c) for c in m.drop_counts])),
                                   "frame_rate_hz": float(m.frame_rate_hz), "state": str(m.state),
                                   "chan": int(m.chan), "message": str(m.message)}

        def switch(m):
            with self.lock:
                r.switches.append((topic, _t(m.header.stamp), int(m.from_channel), int(m.to_channel),
                                   float(m.downtime_s), str(m.reason), _mac(m.target_mac)))

        def aps(m):
            with self.lock:
                r.scans[topic] += 1

        def image(m):
            with self.lock:
                r.image_counts[topic] += 1
                if m.encoding != "rgb8" or m.height * m.width == 0:
                    return
                arr = np.frombuffer(bytes(m.data), np.uint8)
                if arr.size < m.height * m.step:
                    return
                img = arr[:m.height * m.step].reshape(m.height, m.step)[:, :m.width * 3].reshape(m.height, m.width, 3)
                keep = r.images[topic]
                keep.append((_t(m.header.stamp), img.copy()))
                if len(keep) > self.max_images:
                    keep.pop(0)

        def pose_cov(m):
            p, c = m.pose.pose, m.pose.covariance
            with self.lock:
                r.poses[topic].append((_t(m.header.stamp), p.position.x, p.position.y, _yaw(p.orientation),
                                       float(c[0]), float(c[1]), float(c[7])))

        def pose(m):
            p = m.pose
            with self.lock:
                r.poses[topic].append((_t(m.header.stamp), p.position.x, p.position.y, _yaw(p.orientation),
                                       math.nan, math.nan, math.nan))

        def path(m):
            rows = [(_t(ps.header.stamp), ps.pose.position.x, ps.pose.position.y, _yaw(ps.pose.orientation))
                    for ps in m.poses]
            with self.lock:
                r.paths[topic] = np.array(rows, float).reshape(-1, 4)

        def odom(m):
            p = m.pose.pose
            with self.lock:
                r.odom[topic].append((_t(m.header.stamp), p.position.x, p.position.y, _yaw(p.orientation)))

        def markers(m):
            rows = [(mk.ns, int(mk.id), int(mk.type), mk.pose.position.x, mk.pose.position.y, mk.scale.x, mk.text)
                    for mk in m.markers]
            strips = {int(mk.id): np.array([[q.x, q.y] for q in mk.points], float)
                      for mk in m.markers if int(mk.type) == 4 and len(mk.points)}     # LINE_STRIP: ellipses
            with self.lock:
                r.markers[topic] = rows
                r.marker_lines[topic] = strips

        def string(m):
            import time
            with self.lock:
                r.strings[topic].append((time.time(), str(m.data)))

        return {"rf_msgs/msg/Wifi": wifi, "rf_msgs/msg/BearingEstimate": bearing, "rf_msgs/msg/CsiStatus": status,
                "rf_msgs/msg/ChannelSwitch": switch, "rf_msgs/msg/AccessPoints": aps, "sensor_msgs/msg/Image": image,
                "geometry_msgs/msg/PoseWithCovarianceStamped": pose_cov, "geometry_msgs/msg/PoseStamped": pose,
                "nav_msgs/msg/Path": path, "nav_msgs/msg/Odometry": odom,
                "visualization_msgs/msg/MarkerArray": markers, "std_msgs/msg/String": string}[kind]

    # -- thread --------------------------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            import rclpy
            from rclpy.executors import SingleThreadedExecutor
            from rclpy.qos import QoSProfile
        except ImportError as exc:
            self.error = f"rclpy unavailable: {exc}"
            return
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node("wiros_demo_recorder", context=ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        import time
        next_scan = 0.0
        try:
            while not self._stop.is_set():
                if time.monotonic() >= next_scan:
                    next_scan = time.monotonic() + 1.0
                    for name, types in node.get_topic_names_and_types():
                        kind = next((t for t in types if t in WANTED), None)
                        if kind is None or name in self._subs:
                            continue
                        depth = 50 if kind in ("rf_msgs/msg/Wifi", "rf_msgs/msg/BearingEstimate") else 10
                        self._subs[name] = node.create_subscription(get_message(kind), name,
                                                                    self._handler(name, kind), QoSProfile(depth=depth))
                        with self.lock:
                            self.rec.topics[name] = kind
                ex.spin_once(timeout_sec=0.05)
        except Exception as exc:  # noqa: BLE001 - reported in the demo summary, the run goes on
            self.error = f"recorder failed: {exc!r}"
        finally:
            ex.remove_node(node)
            node.destroy_node()
            ex.shutdown()
            rclpy.try_shutdown(context=ctx)


__all__ = ["Recorder", "Recording", "WANTED"]
