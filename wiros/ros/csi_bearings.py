"""The CSI node's in-process bearing stage (``bearings: true``): bearings from the frames the receive loop just
assembled, without the 65 KB ``csi`` message between two processes.

Frames are collected for up to ``bearings_batch_s`` (or :data:`MAX_BATCH_FRAMES`) and estimated by one
:meth:`~wiros.bearing.pipeline.BearingPipeline.process_batch` (the pipeline ``bearing_node`` builds from the same
parameters, :func:`wiros.ros.bearing_params.make_pipeline`): the CPU per frame falls steeply with the batch (80 MHz
4x4 full_svd on the shared 2-core machine: ~2 ms alone, ~0.25-0.4 ms in batches of 16-64), at the price of up to
``bearings_batch_s`` of latency. Per frame and transmitter it publishes, with the frame's stamp and ``frame_id`` = rx_id (or ``bearing.frame_id``), exactly as
``bearing_node`` would from the frame's Wifi message:

- ``bearing_estimate`` (rf_msgs/BearingEstimate), always;
- ``bearing`` (rf_msgs/Bearing, upstream-compatible), only while someone subscribes to it.

No profile/channel images or markers: run a ``bearing_node`` on ``csi`` for those.

``bearing_status`` (rf_msgs/CsiStatus, the layout of ``bearing_node``'s ``status``), once per status period and
receiver key (rx_id, chan, bw): ``datagrams_received`` = frames that entered the stage, ``frames_published`` =
bearings published, ``drop_reasons``/``drop_counts`` = every other frame by reason (the pipeline's typed drops, plus
``nonfinite_estimate``, ``publish_failed`` and ``stage_error``), so frames in = bearings + drops; ``frame_rate_hz``
is the bearing rate, ``lag_s`` the most a bearing lagged the node's clock when published since the last status.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from builtin_interfaces.msg import Time
from rclpy.node import Node
from rf_msgs.msg import Bearing as BearingMsg
from rf_msgs.msg import BearingEstimate, CsiStatus
from std_msgs.msg import Header

from wiros.bearing.types import Bearing, Drop
from wiros.csi.frames import Frame
from wiros.csi.wifi_msg import stamp_from_time
from wiros.errors import ParameterError
from wiros.ros import bearing_params
from wiros.ros.bearing_params import STAGE_PARAMETERS, BearingNodeConfig, make_pipeline
from wiros.ros.convert import bearing_estimate_cdr, bearing_to_upstream_msg, time_to_msg

PREFIX = "bearing."
# the bearing parameters csi_node declares: bearing_node's, prefixed (same defaults, types and meanings)
PARAMETERS: dict[str, tuple[Any, str]] = {PREFIX + name: bearing_params.PARAMETERS[name] for name in STAGE_PARAMETERS}
PUBLISH_DEPTH = 100          # bearing_estimate history: a batch is published as one burst
MAX_BATCH_FRAMES = 128       # estimate at once when this many frames wait, whatever their age
MAX_STATUS_KEYS = 64
RATE_WINDOW_S = 5.0

Key = tuple[str, int, int]   # (rx_id, chan, bw_mhz)


def validate_stage_config(values: Mapping[str, Any]) -> BearingNodeConfig:
    """The bearing configuration of the prefixed ``bearing.*`` values (other names are ignored; missing ones take
    bearing_node's defaults); :class:`ParameterError` names every problem, prefixed."""
    try:
        return bearing_params.validate_config({name[len(PREFIX):]: value for name, value in values.items()
                                               if name.startswith(PREFIX)})
    except ParameterError as exc:
        raise ParameterError(f"{PREFIX}*: {exc}") from None


@dataclass
class KeyCounts:
    """Counters of one receiver key since start: frames in, bearings out, drops by reason."""

    frames_in: int = 0
    bearings_out: int = 0
    drops: Counter = field(default_factory=Counter)
    times_s: deque = field(default_factory=lambda: deque(maxlen=2000))   # node time of recent bearings


class StageCounters:
    """Per-key counters, written by the receive thread and read by the status timer (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._keys: dict[Key, KeyCounts] = {}
        self.lag_max_s = 0.0

    def _get(self, key: Key) -> KeyCounts:
        st = self._keys.get(key)
        if st is None:
            if len(self._keys) >= MAX_STATUS_KEYS:
                self._keys.pop(next(iter(self._keys)))
            st = self._keys[key] = KeyCounts()
        return st

    def record(self, outcomes: Sequence[tuple[Key, str | None]], now_s: float, lag_s: float = 0.0) -> None:
        """Count a batch of frames: (key, None) for a frame that became a published bearing, (key, reason) for one
        that gave none; ``lag_s``: the most one of these bearings lagged the node clock."""
        with self._lock:
            for key, reason in outcomes:
                st = self._get(key)
                st.frames_in += 1
                if reason is None:
                    st.bearings_out += 1
                    st.times_s.append(now_s)
                else:
                    st.drops[reason] += 1
            self.lag_max_s = max(self.lag_max_s, lag_s)

    def snapshot(self, now_s: float) -> tuple[list[tuple[Key, int, int, dict[str, int], float]], float]:
        """([(key, frames in, bearings out, drops, bearing rate Hz)], max lag s) and the lag restarts at 0."""
        with self._lock:
            rows = [(k, st.frames_in, st.bearings_out, dict(st.drops),
                     sum(1 for t in st.times_s if 0 <= now_s - t <= RATE_WINDOW_S) / RATE_WINDOW_S)
                    for k, st in self._keys.items()]
            lag, self.lag_max_s = self.lag_max_s, 0.0
        return rows, lag


def frame_key(frame: Frame) -> Key:
    """The receiver key a frame is counted under."""
    return (str(frame.rx_id), int(frame.chan), int(frame.bw_mhz))


class InProcessBearings:
    """See the module docstring. ``node`` owns the publishers; ``now_s`` is the node's time base (s); ``log`` its
    logger."""

    def __init__(self, node: Node, cfg: BearingNodeConfig, *, now_s: Callable[[], float], log: Any,
                 batch_s: float = 0.0) -> None:
        self.cfg = cfg
        self.pipeline = make_pipeline(cfg)
        self.counters = StageCounters()
        self._now_s = now_s
        self.log = log
        self.batch_s = float(batch_s)
        self._pending: list[Frame] = []
        self._pending_since = 0.0          # time.monotonic() when the oldest waiting frame arrived (see add)
        self._warned: set[Key] = set()
        self.pub_estimate = node.create_publisher(BearingEstimate, "bearing_estimate", PUBLISH_DEPTH)
        self.pub_bearing = node.create_publisher(BearingMsg, "bearing", 10)
        self.pub_status = node.create_publisher(CsiStatus, "bearing_status", 10)
        n_cal = len(cfg.calibrations) if cfg.calibrations is not None else 0
        log.info(f"in-process bearings: algorithm {cfg.algorithm}, array {cfg.array.name}, {n_cal} calibration(s), "
                 f"window {cfg.window}, batches of up to {self.batch_s:g} s")

    # --- batching: the receive loop adds what it drained and flushes when due ---------------------------------
    def add(self, frames: Sequence[Frame]) -> None:
        """Queue frames for the next batch. The batch is due ``batch_s`` after its oldest frame arrived (its stamp
        on the node clock), not after the receive loop drained it: frames drained after a wait are already that old."""
        if frames and not self._pending:
            age_s = self._now_s() - min(float(f.t) for f in frames)
            age_s = min(max(age_s, 0.0), self.batch_s) if math.isfinite(age_s) else 0.0
            self._pending_since = time.monotonic() - age_s
        self._pending.extend(frames)

    def wait_s(self) -> float | None:
        """How long the waiting frames may still wait for more, s (0: due now; None: nothing waits)."""
        if not self._pending:
            return None
        if len(self._pending) >= MAX_BATCH_FRAMES:
            return 0.0
        return max(0.0, self._pending_since + self.batch_s - time.monotonic())

    def flush(self) -> None:
        """Estimate and publish every waiting frame now."""
        frames, self._pending = self._pending, []
        self.process(frames)

    def process(self, frames: Sequence[Frame]) -> None:
        """Estimate a batch of frames and publish their bearings; every frame is counted once."""
        if not frames:
            return
        try:
            results: list[Bearing | Drop] = self.pipeline.process_batch(frames, with_profile=False)
        except Exception as exc:  # noqa: BLE001 - a pipeline bug must not stop reception; its frames are counted
            self.log.error(f"bearing stage failed on {len(frames)} frame(s): {type(exc).__name__}: {exc}")
            self.counters.record([(frame_key(f), "stage_error") for f in frames], self._now_s())
            return
        if len(results) != len(frames):   # the pipeline's contract: one result per frame
            self.log.error(f"bearing stage: {len(results)} results for {len(frames)} frames")
            self.counters.record([(frame_key(f), "stage_error") for f in frames], self._now_s())
            return
        self._log_calibration(frames)
        upstream = self.pub_bearing.get_subscription_count() > 0
        outcomes: list[tuple[Key, str | None]] = []
        oldest_t = math.inf
        failure = None
        for frame, res in zip(frames, results):
            key = frame_key(frame)
            if isinstance(res, Drop):
                outcomes.append((key, res.reason))
                continue
            if not (math.isfinite(res.aoa_rad) and math.isfinite(res.sigma_aoa_rad)):   # the pipeline ensures it
                outcomes.append((key, "nonfinite_estimate"))
                continue
            stamp = stamp_from_time(frame.t)
            frame_id = self.cfg.frame_id or key[0]
            try:
                # serialized here: rclpy's conversion of the message object costs several times more
                self.pub_estimate.publish(bearing_estimate_cdr(res, stamp, frame_id))
                if upstream:
                    header = Header(stamp=Time(sec=stamp[0], nanosec=stamp[1]), frame_id=frame_id)
                    self.pub_bearing.publish(bearing_to_upstream_msg(res, header, n_tx=int(frame.valid_tx.sum()),
                                                                     n_rx=int(frame.valid_rx.sum())))
            except Exception as exc:  # noqa: BLE001 - e.g. publishing during shutdown
                outcomes.append((key, "publish_failed"))
                failure = exc
                continue
            outcomes.append((key, None))
            oldest_t = min(oldest_t, float(frame.t))
        if failure is not None:
            self.log.warning(f"bearing publish failed: {failure}")
        t_done_s = self._now_s()
        self.counters.record(outcomes, t_done_s, t_done_s - oldest_t if oldest_t < math.inf else 0.0)

    def _log_calibration(self, frames: Sequence[Frame]) -> None:
        missing = self.pipeline.missing_calibrations
        for key in {frame_key(f) for f in frames} & missing - self._warned:
            if len(self._warned) >= 4 * MAX_STATUS_KEYS:     # bounded: a flood of keys must not grow it
                self._warned.clear()
            self._warned.add(key)
            self.log.warning(f"no calibration for rx_id={key[0]!r} chan={key[1]} bw={key[2]} MHz: bearings are "
                             "uncalibrated (run `wiros calibrate`)")
        while self.pipeline.newly_stale:
            k = self.pipeline.newly_stale.popleft()
            self.log.warning(f"calibration for rx_id={k[0]!r} chan={k[1]} bw={k[2]} MHz looks STALE: calibrated CSI "
                             "no longer fits the array after a gap in the stream (router reboot?); recalibrate "
                             "(`wiros calibrate`)")

    def publish_status(self, control_channel: int) -> None:
        """One ``bearing_status`` per receiver key seen (one with an empty key before any frame)."""
        now = self._now_s()
        rows, lag_s = self.counters.snapshot(now)
        store, monitor = self.pipeline.calibrations, self.pipeline.monitor
        for key, frames_in, bearings_out, drops, rate_hz in rows or [(("", 0, 0), 0, 0, {}, 0.0)]:
            m = CsiStatus()
            m.header.stamp = time_to_msg(now)
            m.header.frame_id = self.cfg.frame_id or key[0]
            m.rx_id, m.chan, m.bw = key[0], int(key[1]) & 0xFF, int(key[2]) & 0xFF
            m.control_channel = int(control_channel)
            m.datagrams_received, m.frames_published = frames_in, bearings_out
            m.drop_reasons = sorted(drops)
            m.drop_counts = [int(drops[r]) for r in m.drop_reasons]
            m.frame_rate_hz = float(rate_hz)
            m.lag_s = max(0.0, lag_s)
            loaded = store is not None and key[0] != "" and store.resolve(*key) is not None
            stale = loaded and monitor is not None and monitor.is_stale(key)
            m.calibration_loaded = bool(loaded)
            m.calibration_state = "stale" if stale else ("loaded" if loaded else "none")
            m.state = "streaming" if rate_hz > 0 else ("starting" if not frames_in else "stopped")
            m.message = "" if loaded or not frames_in else \
                f"no calibration for ({key[0]}, {key[1]}, {key[2]}): bearings uncalibrated"
            if stale:
                m.message = f"calibration for ({key[0]}, {key[1]}, {key[2]}) is stale (router reboot?): recalibrate"
            self.pub_status.publish(m)


__all__ = ["PARAMETERS", "PREFIX", "InProcessBearings", "KeyCounts", "StageCounters", "frame_key",
           "validate_stage_config"]
