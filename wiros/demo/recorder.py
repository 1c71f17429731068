"""The demo's recorder: an rclpy node in the demo process that subscribes to whatever the graph publishes.

It discovers topics by type once a second (so it follows the nodes' own topic names) and keeps compact records:
CSI frames (for the offline algorithm comparison), bearing estimates, status counters, channel switches, poses,
paths, AP markers, strings, odometry and the latest images of each Image topic. Bounded: at most
``max_frames_per_rx`` CSI frames per receiver and ``max_images`` images per topic are kept (every message is
counted).

Lossless by design in the demo: CSI and bearing subscriptions are reliable and deep, and with ``sim_time`` the
recorder runs on the scene clock and reports how far behind it is (``lag_s`` of an rf_msgs/CsiStatus on
``status_topic``), which pauses the clock while the recorder catches up (:mod:`wiros.demo.clock`).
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


def per_key_totals(keys: dict) -> dict:
    """A bearing node's status summed over its receiver keys (each key has its own counters)."""
    total: dict = {"datagrams_received": 0, "frames_published": 0, "drops": {}}
    for k in keys.values():
        total["datagrams_received"] += k["datagrams_received"]
        total["frames_published"] += k["frames_published"]
        for reason, n in k["drops"].items():
            total["drops"][reason] = total["drops"].get(reason, 0) + n
    return total


def get_message(kind: str) -> Any:
    """The message class of a type name ``pkg/msg/Name``."""
    import importlib
    pkg, _, name = kind.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


@dataclass
class Recording:
    """What the recorder kept, by topic."""

    frames: dict = field(default_factory=lambda: defaultdict(list))       # rx_id -> [Frame] (after finish())
    raw_csi: dict = field(default_factory=lambda: defaultdict(list))      # topic -> [serialized Wifi] (while running)
    csi_counts: dict = field(default_factory=lambda: defaultdict(int))    # topic -> messages received
    bearings: dict = field(default_factory=lambda: defaultdict(list))     # topic -> [(t, rx, tx, aoa, sigma, rssi, ch)]
    status: dict = field(default_factory=dict)                            # topic -> last CsiStatus fields
    status_keys: dict = field(default_factory=dict)                       # topic -> {(rx_id, chan, bw): last fields}
    switches: list = field(default_factory=list)                          # (topic, t, from, to, downtime, reason)
    poses: dict = field(default_factory=lambda: defaultdict(list))        # topic -> [(t, x, y, yaw, sxx, sxy, syy)]
    paths: dict = field(default_factory=dict)                             # topic -> (N, 4) t, x, y, yaw
    markers: dict = field(default_factory=dict)                           # topic -> [(ns, id, type, x, y, sx, text)]
    marker_lines: dict = field(default_factory=dict)                      # topic -> {id: (N, 2) LINE_STRIP points}
    strings: dict = field(default_factory=lambda: defaultdict(list))      # topic -> [(t received, text)]
    odom: dict = field(default_factory=lambda: defaultdict(list))         # topic -> [(t, x, y, yaw)]
    images: dict = field(default_factory=lambda: defaultdict(list))       # topic -> [(t, rgb uint8)]
    image_counts: dict = field(default_factory=lambda: defaultdict(int))
    scans: dict = field(default_factory=lambda: defaultdict(int))
    csi_age_s: list = field(default_factory=list)                         # scene time at receipt - stamp, per frame
    bad_csi: int = 0                                                      # kept CSI messages that did not decode
    topics: dict = field(default_factory=dict)                            # topic -> type


class Recorder:
    """Start with :meth:`start` (own rclpy context and thread); :meth:`stop` ends it. Thread-safe reads via lock."""

    def __init__(self, max_frames_per_rx: int = 20_000, max_images: int = 3, *, sim_time: bool = False,
                 status_topic: str = "", queue_depth: int = 1000, scene_clock: Any = None) -> None:
        self.rec = Recording()
        self.sim_time = sim_time
        self.status_topic = status_topic
        self.queue_depth = int(queue_depth)
        self.lag_max_s = 0.0               # the most a CSI or bearing message lagged the clock since the last report
        self._clock: Any = None            # the node's rclpy Clock once the node runs
        # the demo's scene clock (wiros.sim.simclock.SimClock, or a callable returning one once it exists): when
        # given, lags are measured on it (the recorder's own ROS clock is itself a few /clock messages behind)
        self.scene_clock = scene_clock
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

    def subscribed(self) -> set[str]:
        """The topics subscribed so far."""
        return set(self._subs)

    # -- handlers ------------------------------------------------------------------------------------------------
    def _handler(self, topic: str, kind: str):
        from wiros.ros.convert import (bearing_from_estimate_msg, clock_now_s, mac_from_msg, serialized_stamp_s,
                                       time_from_msg, yaw_from_quaternion)
        r = self.rec

        def planar(stamp: Any, pose: Any) -> tuple[float, float, float, float]:
            """(t, x, y, yaw) of a stamp and a geometry_msgs/Pose."""
            return (time_from_msg(stamp), pose.position.x, pose.position.y, yaw_from_quaternion(pose.orientation))

        def wifi(data: bytes):
            # raw (serialized) subscription: keeping up costs a copy, not a 60 KB deserialisation per frame;
            # finish() decodes what is kept. The header stamp is the first field after the CDR encapsulation.
            stamp_s = serialized_stamp_s(data)
            age = math.nan if math.isnan(stamp_s) else self._lag_t(stamp_s)
            with self.lock:
                r.csi_counts[topic] += 1
                if len(r.csi_age_s) < 100_000:
                    r.csi_age_s.append(age)
                if len(r.raw_csi[topic]) < self.max_frames:
                    r.raw_csi[topic].append(bytes(data))

        def bearing(m):
            b = bearing_from_estimate_msg(m)
            self._lag_t(b.t)
            rssi_dbm = b.rssi_dbm if math.isfinite(b.rssi_dbm) else 0.0     # recorded as sent: 0 = unknown
            with self.lock:
                r.bearings[topic].append((b.t, b.rx_id, b.txmac, b.aoa_rad, b.sigma_aoa_rad, rssi_dbm, b.chan))

        def status(m):
            this = {"rx_id": m.rx_id, "datagrams_received": int(m.datagrams_received),
                    "frames_published": int(m.frames_published),
                    "drops": dict(zip(list(m.drop_reasons), [int(c) for c in m.drop_counts])),
                    "frame_rate_hz": float(m.frame_rate_hz), "state": str(m.state),
                    "chan": int(m.chan), "message": str(m.message), "lag_s": float(m.lag_s)}
            with self.lock:
                r.status[topic] = this
                # a bearing node reports once per receiver key (rx_id, chan, bw), each with its own counters
                r.status_keys.setdefault(topic, {})[(this["rx_id"], this["chan"], int(m.bw))] = this

        def switch(m):
            with self.lock:
                r.switches.append((topic, time_from_msg(m.header.stamp), int(m.from_channel), int(m.to_channel),
                                   float(m.downtime_s), str(m.reason), mac_from_msg(m.target_mac)))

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
                keep.append((time_from_msg(m.header.stamp), img.copy()))
                if len(keep) > self.max_images:
                    keep.pop(0)

        def pose_cov(m):
            p, c = m.pose.pose, m.pose.covariance
            with self.lock:
                r.poses[topic].append((*planar(m.header.stamp, p), float(c[0]), float(c[1]), float(c[7])))

        def pose(m):
            p = m.pose
            with self.lock:
                r.poses[topic].append((*planar(m.header.stamp, p), math.nan, math.nan, math.nan))

        def path(m):
            rows = [planar(ps.header.stamp, ps.pose) for ps in m.poses]
            with self.lock:
                r.paths[topic] = np.array(rows, float).reshape(-1, 4)

        def odom(m):
            p = m.pose.pose
            with self.lock:
                r.odom[topic].append(planar(m.header.stamp, p))

        def markers(m):
            rows = [(mk.ns, int(mk.id), int(mk.type), mk.pose.position.x, mk.pose.position.y, mk.scale.x, mk.text)
                    for mk in m.markers]
            strips = {int(mk.id): np.array([[q.x, q.y] for q in mk.points], float)
                      for mk in m.markers if int(mk.type) == 4 and len(mk.points)}     # LINE_STRIP: ellipses
            with self.lock:
                r.markers[topic] = rows
                r.marker_lines[topic] = strips

        def string(m):
            t = clock_now_s(self._clock)     # the node clock: simulated time in the demo
            with self.lock:
                r.strings[topic].append((t, str(m.data)))

        return {"rf_msgs/msg/Wifi": wifi, "rf_msgs/msg/BearingEstimate": bearing, "rf_msgs/msg/CsiStatus": status,
                "rf_msgs/msg/ChannelSwitch": switch, "rf_msgs/msg/AccessPoints": aps, "sensor_msgs/msg/Image": image,
                "geometry_msgs/msg/PoseWithCovarianceStamped": pose_cov, "geometry_msgs/msg/PoseStamped": pose,
                "nav_msgs/msg/Path": path, "nav_msgs/msg/Odometry": odom,
                "visualization_msgs/msg/MarkerArray": markers, "std_msgs/msg/String": string}[kind]

    def _now_stamp_s(self) -> float | None:
        sc = self.scene_clock
        if callable(sc):
            sc = sc()
            if sc is not None:
                self.scene_clock = sc
        if sc is not None:
            return sc.stamp_s()
        if self._clock is None:
            return None
        from wiros.ros.convert import clock_now_s
        return clock_now_s(self._clock)

    def _lag_t(self, t: float) -> float:
        now = self._now_stamp_s()
        if now is None:
            return math.nan
        lag = now - t
        if lag > self.lag_max_s:
            self.lag_max_s = lag
        return lag

    def finish(self) -> None:
        """Decode the kept CSI messages into frames (``rec.frames[rx_id]``); call after :meth:`stop`."""
        from rclpy.serialization import deserialize_message

        from rf_msgs.msg import Wifi
        from wiros.ros.convert import frame_from_wifi_msg
        with self.lock:
            raw, self.rec.raw_csi = self.rec.raw_csi, defaultdict(list)
        for topic, blobs in raw.items():
            for data in blobs:
                try:
                    m = deserialize_message(data, Wifi)
                    self.rec.frames[str(m.rx_id)].append(frame_from_wifi_msg(m))
                except Exception:  # noqa: BLE001 - a malformed message is skipped, the count stays
                    self.rec.bad_csi += 1

    def _status_publisher(self, node: Any):
        from rf_msgs.msg import CsiStatus
        pub = node.create_publisher(CsiStatus, self.status_topic, 10)

        def report() -> None:
            m = CsiStatus()
            m.header.stamp = node.get_clock().now().to_msg()
            m.rx_id, m.state = "recorder", "streaming"
            with self.lock:
                m.datagrams_received = sum(self.rec.csi_counts.values())
            m.lag_s, self.lag_max_s = max(0.0, self.lag_max_s), 0.0
            pub.publish(m)
        return report

    # -- thread --------------------------------------------------------------------------------------------------
    def _run(self) -> None:
        try:
            import rclpy
            from rclpy.qos import QoSProfile
            try:
                # ~30x the messages per second of SingleThreadedExecutor with the recorder's ~60 subscriptions
                # (it rebuilds its wait set per callback): 194 vs 5,984 Wifi messages/s on this machine
                from rclpy.experimental import EventsExecutor as Executor
            except ImportError:
                from rclpy.executors import SingleThreadedExecutor as Executor
        except ImportError as exc:
            self.error = f"rclpy unavailable: {exc}"
            return
        from rclpy.clock import Clock, ClockType
        from rclpy.parameter import Parameter
        ctx = rclpy.Context()
        rclpy.init(context=ctx)
        node = rclpy.create_node("wiros_demo_recorder", context=ctx,
                                 parameter_overrides=[Parameter("use_sim_time", value=self.sim_time)])
        self._clock = node.get_clock()
        if self.status_topic:
            node.create_timer(0.25, self._status_publisher(node), clock=Clock(clock_type=ClockType.STEADY_TIME))
        ex = Executor(context=ctx)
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
                        depth = self.queue_depth if kind in ("rf_msgs/msg/Wifi", "rf_msgs/msg/BearingEstimate",
                                                             "nav_msgs/msg/Odometry") else 50
                        self._subs[name] = node.create_subscription(get_message(kind), name,
                                                                    self._handler(name, kind), QoSProfile(depth=depth),
                                                                    raw=kind == "rf_msgs/msg/Wifi")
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


__all__ = ["Recorder", "Recording", "WANTED", "per_key_totals"]
