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
from pathlib import Path
from typing import Any

import numpy as np
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rf_msgs.msg import Bearing as BearingMsg
from rf_msgs.msg import BearingEstimate, CsiStatus, Profile as ProfileMsg, Wifi
from sensor_msgs.msg import Image
from visualization_msgs.msg import Marker

from wiros.arrays import ArrayGeometry, load_array
from wiros.bearing.algorithms import ALGORITHMS
from wiros.bearing.algorithms.base import Grid
from wiros.bearing.blas import limit_blas_threads
from wiros.bearing.calibration import CalibrationStore
from wiros.bearing.errors import BearingError
from wiros.bearing.pipeline import DEFAULT_ALGORITHM, BearingPipeline
from wiros.bearing.preprocess import preprocess
from wiros.bearing.render import render_mag_phase, render_profile
from wiros.bearing.stale import CalibrationMonitor
from wiros.bearing.types import Drop
from wiros.csi.wifi_msg import WifiMessageError
from wiros.errors import InputFileError, ParameterError, WirosError
from wiros.params import coerce_types
from wiros.resources import config_path
from wiros.ros.convert import (bearing_to_estimate_msg, bearing_to_upstream_msg, clock_now_s, frame_from_wifi_msg,
                               mac_to_msg, set_yaw)
from wiros.ros.runtime import run_node

NODE_NAME = "wiros_bearing_node"

# name -> (default, description). The defaults fix each parameter's type.
PARAMETERS: dict[str, tuple[Any, str]] = {
    "array": ("rtac86u_ula", "receive array: preset name (rtac86u_ula, square_0019) or array YAML path"),
    "algorithm": (DEFAULT_ALGORITHM, f"estimator: one of {', '.join(ALGORITHMS)}"),
    "calibration": ("", "calibration file(s)/directory(ies), separated by ':' or ',' ('' = none, uncalibrated)"),
    "require_calibration": (False, "drop frames whose (rx_id, chan, bw) has no calibration"),
    "tx_array": ("", "transmitter array (preset or YAML) for AoD of MIMO transmitters ('' = no AoD)"),
    "rssi_threshold_dbm": (-65.0, "drop frames below this RSSI, dBm (frames without RSSI are kept)"),
    "window": (10, "frames per transmitter window (1 for a fast-turning robot)"),
    "window_s": (2.0, "maximum age of a frame in the window, s"),
    "max_transmitters": (256, "transmitter windows kept (least recently heard evicted)"),
    "ttl_s": (30.0, "forget a transmitter after this long without frames, s"),
    "n_theta": (181, "angle grid points"),
    "range_min_m": (-20.0, "first relative path length of the range grid, m"),
    "range_max_m": (60.0, "last relative path length of the range grid, m"),
    "n_range": (100, "range grid points"),
    "frame_id": ("", "frame_id of published messages ('' = the Wifi header's frame_id)"),
    "publish_profile": (True, "publish profile/image + profile/info"),
    "publish_channel": (True, "publish channel/image + channel/info (magnitude/phase)"),
    "profile_period_s": (0.5, "minimum time between images of one transmitter, s"),
    "profile_dynamic_range_db": (30.0, "dB below the peak shown in profile images"),
    "publish_marker": (True, "publish bearing_marker arrows"),
    "marker_length_m": (1.0, "arrow length, m"),
    "status_period_s": (1.0, "period of the status topic, s"),
    "queue_depth": (10, "depth of the csi subscription queue"),
    "sigma_floor_deg": (-1.0, "multipath sigma floor added in quadrature, deg (< 0: per bandwidth, 13 at 20 MHz "
                              "from real rooms; the simulator's scenes need about 6)"),
}


@dataclass(frozen=True)
class BearingNodeConfig:
    """Validated node parameters (see :data:`PARAMETERS`)."""

    values: dict
    array: ArrayGeometry
    tx_array: ArrayGeometry | None
    calibrations: CalibrationStore | None

    def __getattr__(self, name: str) -> Any:
        try:
            return self.values[name]
        except KeyError:
            raise AttributeError(name) from None


def _split_paths(spec: str) -> list[str]:
    return [p.strip() for chunk in spec.split(",") for p in chunk.split(":") if p.strip()]


def validate_config(values: dict) -> BearingNodeConfig:
    """Check every parameter; raises :class:`ParameterError` listing all problems at once."""
    v, problems = coerce_types(PARAMETERS, values)
    if problems:
        raise ParameterError("; ".join(problems))

    def check(cond: bool, msg: str) -> None:
        if not cond:
            problems.append(msg)

    check(v["algorithm"] in ALGORITHMS, f"algorithm {v['algorithm']!r} unknown; known: {list(ALGORITHMS)}")
    for name in ("window", "max_transmitters", "queue_depth"):
        check(1 <= v[name] <= 100_000, f"{name} must be in 1..100000")
    check(3 <= v["n_theta"] <= 4096, "n_theta must be in 3..4096")
    check(3 <= v["n_range"] <= 4096, "n_range must be in 3..4096")
    for name in ("window_s", "ttl_s", "status_period_s", "marker_length_m", "profile_dynamic_range_db"):
        check(math.isfinite(v[name]) and v[name] > 0, f"{name} must be > 0")
    check(math.isfinite(v["profile_period_s"]) and v["profile_period_s"] >= 0, "profile_period_s must be >= 0")
    check(math.isfinite(v["rssi_threshold_dbm"]), "rssi_threshold_dbm must be finite")
    check(math.isfinite(v["sigma_floor_deg"]) and v["sigma_floor_deg"] <= 90, "sigma_floor_deg must be <= 90")
    check(math.isfinite(v["range_min_m"]) and math.isfinite(v["range_max_m"]) and v["range_min_m"] < v["range_max_m"],
          "range_min_m must be < range_max_m")
    array = tx_array = store = None
    try:
        array = load_array(v["array"])
    except (WirosError, OSError) as exc:
        problems.append(f"array: {exc}")
    if v["tx_array"]:
        try:
            tx_array = load_array(v["tx_array"])
        except (WirosError, OSError) as exc:
            problems.append(f"tx_array: {exc}")
    paths = _split_paths(v["calibration"])
    for p in paths:
        if not Path(p).expanduser().exists():
            problems.append(f"calibration {p!r} does not exist")
    if paths and not problems:
        try:
            store = CalibrationStore.from_paths([Path(p).expanduser() for p in paths])
        except (InputFileError, WirosError) as exc:
            problems.append(f"calibration: {exc}")
    if v["require_calibration"] and not paths:
        problems.append("require_calibration needs a calibration")
    if problems:
        raise ParameterError("; ".join(problems))
    assert array is not None, "loaded, or a problem was raised above"
    return BearingNodeConfig(v, array, tx_array, store if store is not None else CalibrationStore())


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
        grid = Grid.for_array(c.array, n_theta=c.n_theta, range_min_m=c.range_min_m, range_max_m=c.range_max_m,
                              n_range=c.n_range)
        self.pipeline = BearingPipeline(c.array, c.algorithm, c.calibrations, rssi_threshold_dbm=c.rssi_threshold_dbm,
                                        window=c.window, window_s=c.window_s, max_transmitters=c.max_transmitters,
                                        ttl_s=c.ttl_s, tx_array=c.tx_array, grid=grid,
                                        require_calibration=c.require_calibration,
                                        monitor=CalibrationMonitor(c.array),   # stale-after-reboot check
                                        sigma_floor_deg=c.sigma_floor_deg if c.sigma_floor_deg >= 0 else None)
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
    return run_node(BearingNode, NODE_NAME, args, doc=__doc__, config=config_path("bearing_node.yaml"))


if __name__ == "__main__":
    sys.exit(main())
