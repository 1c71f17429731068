"""ROS 2 bearing node (``bearing_node``, node name ``wiros_bearing_node``): a thin adapter around
:class:`~wiros.bearing.pipeline.BearingPipeline` (the same solver the ``wiros bearings`` CLI and the tests use).

Subscribes ``csi`` (rf_msgs/Wifi). Per accepted frame and transmitter it publishes, all with the *original* Wifi
header (stamp and frame_id, or ``frame_id`` when set):

- ``bearing`` (rf_msgs/Bearing, upstream-compatible: ``aoa = [θ]``),
- ``bearing_estimate`` (rf_msgs/BearingEstimate: AoA, AoD when available, 1-sigma uncertainties),
- ``bearing_marker`` (visualization_msgs/Marker: an arrow along the AoA, one per transmitter),
- at most once per ``profile_period_s`` per transmitter: ``profile/image`` (sensor_msgs/Image, rgb8, the bearing-
  range profile: rows = range, columns = angle) with ``profile/info`` (rf_msgs/Profile), and ``channel/image``
  (magnitude/phase per subcarrier, see :mod:`wiros.bearing.render`) with ``channel/info``.

``status`` (rf_msgs/CsiStatus), once per ``status_period_s`` and receiver key (rx_id, chan, bw): frames in,
bearings out, drops by reason, bearing rate, and whether a calibration is loaded for the key; a missing calibration
is also logged once per key as a warning. Bad input (NaN CSI, unknown bandwidth, corrupt messages) is a counted drop;
nothing non-finite is ever published.

Every parameter is documented in ``wiros/config/bearing_node.yaml``. Invalid parameters at start-up: a clear log line
and exit status 2.
"""

from __future__ import annotations

import math
import sys
import time
import zlib
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rf_msgs.msg import Bearing as BearingMsg
from rf_msgs.msg import BearingEstimate, CsiStatus, Profile as ProfileMsg, Wifi
from sensor_msgs.msg import Image
from visualization_msgs.msg import Marker

from wiros.bearing.blas import limit_blas_threads
from wiros.bearing.heap import retain_freed_memory
from wiros.bearing.errors import BearingError
from wiros.bearing.preprocess import preprocess
from wiros.bearing.render import render_mag_phase, render_profile
from wiros.bearing.types import Drop
from wiros.csi.wifi_msg import WifiMessageError
from wiros.resources import config_path
from wiros.ros.bearing_params import PARAMETERS, BearingNodeConfig, make_pipeline, validate_config
from wiros.ros.convert import (bearing_to_estimate_msg, bearing_to_upstream_msg, clock_now_s, frame_from_wifi_msg,
                               mac_to_msg, set_yaw)
from wiros.ros.runtime import run_node

NODE_NAME = "wiros_bearing_node"

# the parameter table, its validation and the pipeline it builds are shared with csi_node's in-process bearings
# (wiros.ros.bearing_params); re-exported for the node's users
__all__ = ["NODE_NAME", "PARAMETERS", "BearingNode", "BearingNodeConfig", "main", "validate_config"]


@dataclass
class _KeyStats:
    """Counters of one receiver key (rx_id, chan, bw) for the status topic."""

    frames_in: int = 0
    bearings_out: int = 0
    drops: Counter = field(default_factory=Counter)
    times: deque = field(default_factory=lambda: deque(maxlen=1000))


MAX_STATUS_KEYS = 64
RATE_WINDOW_S = 5.0


class BearingNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, doc) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=doc))
        self.cfg = c = validate_config({name: self.get_parameter(name).value for name in PARAMETERS})
        self.pipeline = make_pipeline(c)
        self._stats: dict[tuple[str, int, int], _KeyStats] = {}
        self._bad_messages = 0
        self._warned: set = set()
        self._last_image_t: dict[str, float] = {}
        self._lag_max_s = 0.0              # the most a frame lagged the node clock since the last status
        self.pub_bearing = self.create_publisher(BearingMsg, "bearing", 10)
        self.pub_estimate = self.create_publisher(BearingEstimate, "bearing_estimate", 10)
        self.pub_marker = self.create_publisher(Marker, "bearing_marker", 10)
        self.pub_profile = self.create_publisher(Image, "profile/image", 3)
        self.pub_profile_info = self.create_publisher(ProfileMsg, "profile/info", 3)
        self.pub_channel = self.create_publisher(Image, "channel/image", 3)
        self.pub_channel_info = self.create_publisher(ProfileMsg, "channel/info", 3)
        self.pub_status = self.create_publisher(CsiStatus, "status", 10)
        self.create_subscription(Wifi, "csi", self._on_csi, c.queue_depth)
        # status on the steady clock: under use_sim_time a paused scene clock must still hear how far behind we are
        self.create_timer(c.status_period_s, self._publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        n_cal = len(c.calibrations) if c.calibrations is not None else 0
        self.get_logger().info(f"bearing node ready: algorithm {c.algorithm}, array {c.array.name}, "
                               f"{n_cal} calibration(s), window {c.window}")

    # --- per frame ---------------------------------------------------------------------------------------------
    def _key_stats(self, key: tuple[str, int, int]) -> _KeyStats:
        st = self._stats.get(key)
        if st is None:
            if len(self._stats) >= MAX_STATUS_KEYS:
                self._stats.pop(next(iter(self._stats)))
            st = self._stats[key] = _KeyStats()
        return st

    def _on_csi(self, msg: Wifi) -> None:
        try:
            frame = frame_from_wifi_msg(msg)
        except (WifiMessageError, ValueError) as exc:
            self._bad_messages += 1
            if self._bad_messages == 1 or self._bad_messages % 1000 == 0:
                self.get_logger().warning(f"bad Wifi message ({self._bad_messages} so far): {exc}")
            return
        key = (frame.rx_id, int(frame.chan), int(frame.bw_mhz))
        st = self._key_stats(key)
        st.frames_in += 1
        lag_s = clock_now_s(self.get_clock()) - frame.t
        if lag_s > self._lag_max_s:
            self._lag_max_s = lag_s
        c = self.cfg
        now = time.monotonic()
        # image thinning on the frames' own time: the same frames get images however the node is scheduled
        want_images = (c.publish_profile or c.publish_channel) and \
            frame.t - self._last_image_t.get(frame.txmac, -math.inf) >= c.profile_period_s
        b = self.pipeline.process(frame, with_profile=bool(want_images and c.publish_profile))
        self._check_calibration(key)
        while self.pipeline.newly_stale:
            k = self.pipeline.newly_stale.popleft()
            self.get_logger().warning(f"calibration for rx_id={k[0]!r} chan={k[1]} bw={k[2]} MHz looks STALE: "
                                      "calibrated CSI no longer fits the array after a gap in the stream (router "
                                      "reboot?); recalibrate (`wiros calibrate`)")
        if isinstance(b, Drop):
            st.drops[b.reason] += 1
            return
        if not (math.isfinite(b.aoa_rad) and math.isfinite(b.sigma_aoa_rad)):   # the pipeline guarantees this
            st.drops["nonfinite_estimate"] += 1
            return
        st.bearings_out += 1
        st.times.append(now)
        header = msg.header
        if c.frame_id:
            header.frame_id = c.frame_id
        self.pub_bearing.publish(bearing_to_upstream_msg(b, header, ap_id=msg.ap_id, n_tx=int(frame.valid_tx.sum()),
                                                         n_rx=int(frame.valid_rx.sum())))
        self.pub_estimate.publish(bearing_to_estimate_msg(b, header))
        if c.publish_marker:
            self.pub_marker.publish(self._marker(b, header))
        if want_images:
            self._last_image_t[frame.txmac] = frame.t
            if len(self._last_image_t) > c.max_transmitters:
                self._last_image_t.pop(next(iter(self._last_image_t)))
            self._publish_images(frame, b, header, key)

    def _check_calibration(self, key: tuple[str, int, int]) -> None:
        if key in self.pipeline.missing_calibrations and key not in self._warned:
            if len(self._warned) >= 4 * MAX_STATUS_KEYS:     # bounded: a flood of rx_ids must not grow it
                self._warned.clear()
            self._warned.add(key)
            self.get_logger().warning(f"no calibration for rx_id={key[0]!r} chan={key[1]} bw={key[2]} MHz: "
                                      "bearings are uncalibrated (run `wiros calibrate`)")

    def _marker(self, b, header) -> Marker:
        m = Marker()
        m.header = header
        m.ns = "bearing"
        m.id = zlib.crc32(f"{b.rx_id}/{b.txmac}".encode()) & 0x7FFFFFFF
        m.type = Marker.ARROW
        m.action = Marker.ADD
        set_yaw(m.pose.orientation, b.aoa_rad)
        m.scale.x, m.scale.y, m.scale.z = float(self.cfg.marker_length_m), 0.04, 0.04
        m.color.r, m.color.g, m.color.b, m.color.a = (0.1, 0.8, 0.2, 1.0) if b.calibrated else (0.9, 0.5, 0.1, 1.0)
        m.lifetime.sec = 2
        return m

    def _image(self, rgb: np.ndarray, header) -> Image:
        img = Image()
        img.header = header
        img.height, img.width = int(rgb.shape[0]), int(rgb.shape[1])
        img.encoding = "rgb8"
        img.is_bigendian = 0
        img.step = 3 * img.width
        img.data = np.ascontiguousarray(rgb, dtype=np.uint8).tobytes()
        return img

    def _info(self, b, header, kind: str) -> ProfileMsg:
        info = ProfileMsg()
        info.header = header
        info.rx_id = b.rx_id
        info.txmac = mac_to_msg(b.txmac)
        info.algorithm = b.algorithm
        info.kind = kind
        return info

    def _publish_images(self, frame, b, header, key) -> None:
        c = self.cfg
        if c.publish_profile and b.profile is not None:
            prof = b.profile
            info = self._info(b, header, "aoa" if prof.range_m is None else "aoa_tof")
            info.theta_min_rad, info.theta_max_rad = float(prof.theta_rad[0]), float(prof.theta_rad[-1])
            info.n_theta = int(prof.theta_rad.size)
            if prof.range_m is not None:
                info.range_min_m, info.range_max_m = float(prof.range_m[0]), float(prof.range_m[-1])
                info.n_range = int(prof.range_m.size)
            else:
                info.n_range = 1
            self.pub_profile.publish(self._image(render_profile(prof, c.profile_dynamic_range_db), header))
            self.pub_profile_info.publish(info)
        if c.publish_channel:
            cal = self.pipeline.calibrations.resolve(*key) if self.pipeline.calibrations is not None else None
            try:
                p = preprocess(frame, cal)
            except BearingError:
                return
            info = self._info(b, header, "mag_phase")
            info.n_theta = int(p.csi.shape[0])          # columns: subcarriers
            info.n_range = int(2 * p.csi.shape[1] * p.csi.shape[2])   # bands: magnitude then phase per chain pair
            self.pub_channel.publish(self._image(render_mag_phase(p.csi), header))
            self.pub_channel_info.publish(info)

    # --- status ------------------------------------------------------------------------------------------------
    def _publish_status(self) -> None:
        now = time.monotonic()
        stamp = self.get_clock().now().to_msg()
        store = self.pipeline.calibrations
        keys = list(self._stats) or [("", 0, 0)]
        for key in keys:
            st = self._stats.get(key, _KeyStats())
            m = CsiStatus()
            m.header.stamp = stamp
            m.header.frame_id = self.cfg.frame_id or key[0]
            m.rx_id, m.chan, m.bw = key[0], int(key[1]) & 0xFF, int(key[2]) & 0xFF
            m.control_channel = 0
            m.datagrams_received = st.frames_in
            m.frames_published = st.bearings_out
            drops = Counter(st.drops)
            if self._bad_messages:
                drops["bad_message"] = self._bad_messages
            m.drop_reasons = sorted(drops)
            m.drop_counts = [int(drops[r]) for r in m.drop_reasons]
            recent = [t for t in st.times if now - t <= RATE_WINDOW_S]
            m.frame_rate_hz = len(recent) / RATE_WINDOW_S
            m.lag_s = max(0.0, self._lag_max_s)
            loaded = store is not None and key[0] != "" and store.resolve(*key) is not None
            stale = loaded and self.pipeline.monitor is not None and self.pipeline.monitor.is_stale(key)
            m.calibration_loaded = bool(loaded)
            m.calibration_state = "stale" if stale else ("loaded" if loaded else "none")
            m.state = "streaming" if recent else ("starting" if not st.frames_in else "stopped")
            m.message = "" if loaded or not st.frames_in else \
                f"no calibration for ({key[0]}, {key[1]}, {key[2]}): bearings uncalibrated"
            if stale:
                m.message = f"calibration for ({key[0]}, {key[1]}, {key[2]}) is stale (router reboot?): recalibrate"
            self.pub_status.publish(m)
        self._lag_max_s = 0.0


def main(args: list[str] | None = None) -> int:
    """Entry point of ``bearing_node``; returns the exit status (2 for invalid parameters)."""
    limit_blas_threads(1)
    retain_freed_memory()
    return run_node(BearingNode, NODE_NAME, args, doc=__doc__, config=config_path("bearing_node.yaml"))


if __name__ == "__main__":
    sys.exit(main())
