"""Frames -> bearings: RSSI gating, preprocessing, calibration lookup, per-transmitter windows, estimation.

State is bounded: at most ``max_transmitters`` windows (least recently heard evicted), each a ring buffer of at most
``window`` frames no older than ``window_s`` (the P2SLAM-style reflection-suppressing time averaging), dropped after
``ttl_s`` of silence.

Windows and motion: a window assumes the bearing is constant over it. For a static receiver watching a robot (the
original WiROS setup) 10 frames / 2 s smear little; for a receiver *on* a turning robot they blur the bearing (a 5-frame
window cost aoa_only ~8° on the simulated drive), so ``wiros bearings`` defaults to 1 frame. Motion-compensated windows
(rotating each frame's steering by the odometry yaw change) are not implemented: the pipeline has no odometry input.

Sigma and bandwidth: the estimators' sigma model (``calibrated_sigma``) was fitted at 80 MHz. At lower bandwidth
reflections arriving within ~c/B of the direct path (15 m at 20 MHz) cannot be separated on the range axis and
bias the angle by a few degrees, coherently over seconds. The pipeline adds that unresolved-multipath floor in
quadrature, ``σ² = σ_est² + f(B)²``, with ``f`` from :data:`MULTIPATH_FLOOR_DEG` (20 MHz: self-calibrated on real
captures; 40 MHz: fitted by bench/bench_sigma_floor.py on simulated scenes with walls so that std(err/σ) ≈ 1;
``sigma_floor_deg`` overrides it, ``multipath_floor=False`` turns it off).

Every rejected frame is counted in ``drops`` by reason; nothing non-finite is ever returned.

Batches: :meth:`BearingPipeline.process_batch` takes many frames at once (a node's queue, a whole capture in
``wiros bearings``) and gives the same results as :meth:`~BearingPipeline.process` frame by frame. Preprocessing
(:func:`~wiros.bearing.preprocess_batch.preprocess_batch`) and the estimates
(:meth:`~wiros.bearing.algorithms.base.BearingEstimator.estimate_batch`) are vectorised over frames; the gating,
calibration monitor, per-transmitter windows and Bearing objects still come frame by frame, in order
(bench/RESULTS.md "Batched bearing estimation"). The batched steps allocate a few MB per chunk: a process that runs
them continuously should call :func:`wiros.bearing.heap.retain_freed_memory` at start-up (as it calls
:func:`wiros.bearing.blas.limit_blas_threads`), or every chunk pays its page faults again.

Chains and the array: only the CSI chains the array lists are used (``ArrayGeometry.chains``). A frame whose
received chains do not fit the array is reported once per (receiver, chain set) in ``warnings``: extra chains are
ignored; fewer than two usable chains is an ``array_mismatch`` drop.
"""

from __future__ import annotations

import math
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.bearing.algorithms import estimate_aod, make_estimator
from wiros.bearing.algorithms.base import Estimate, Grid
from wiros.bearing.calibration import Calibration, CalibrationStore
from wiros.bearing.errors import BearingError
from wiros.bearing.preprocess import Prepared, preprocess
from wiros.bearing.preprocess_batch import preprocess_batch
from wiros.bearing.types import Bearing, Drop
from wiros.csi.frames import Frame


# bandwidth (MHz) -> unresolved-multipath sigma floor (deg).
# 20 MHz: 13.0, from real captures (bench/bench_real.py, muTrack campaign, 3 RT-AC86U in a furnished room): the
#   scale at which the three routers' bearings of each point agree as a chi-square says (median chi2(1) = 0.455),
#   self-calibrated from the data without the surveyed truth; the simulator's scenes gave 6.2, half the real value
#   (bench/RESULTS.md "Real captures").
# 40 MHz: the robust fit (1.4826·MAD of err/σ = 1) of bench/bench_sigma_floor.py on the slam, kidnapped, iot and
#   enterprise scenes (bench/RESULTS.md "Bearing sigma floor vs bandwidth"); no real 40 MHz data yet.
# 80 MHz and up: none, the estimators' sigma model is fitted there (bench/RESULTS.md "Bearing estimators").
MULTIPATH_FLOOR_DEG: dict[int, float] = {20: 13.0, 40: 5.7, 80: 0.0, 160: 0.0}


def multipath_floor_rad(bw_mhz: int) -> float:
    """The sigma floor of :data:`MULTIPATH_FLOOR_DEG` at ``bw_mhz`` (the nearest listed bandwidth below it)."""
    keys = sorted(MULTIPATH_FLOOR_DEG)
    k = max([b for b in keys if b <= int(bw_mhz)], default=keys[0])
    return float(np.deg2rad(MULTIPATH_FLOOR_DEG[k]))


DEFAULT_ALGORITHM = "full_svd"   # best measured (bench/RESULTS.md "Bearing estimators"): accurate, direct-path
                                # selection on the range axis, benefits from windows, ~0.5 ms/frame


@dataclass
class _TxState:
    frames: deque
    last_t: float


class BearingPipeline:
    """Consume :class:`~wiros.csi.frames.Frame` objects, emit a :class:`Bearing` or a typed :class:`Drop` per frame
    (simulated frames: :func:`wiros.sim.frames.frame_from_sim`).

    ``calibrations``: a :class:`CalibrationStore` (or None: uncalibrated). ``require_calibration``: drop frames whose
    key has no calibration (counted as ``no_calibration``) instead of estimating uncalibrated bearings.
    ``tx_array``: geometry of MIMO transmitters, enables AoD for algorithms that do not estimate it themselves.
    ``monitor``: a :class:`~wiros.bearing.stale.CalibrationMonitor` watching calibrated frames for a router reboot.
    """

    def __init__(self, array: ArrayGeometry, algorithm: str = DEFAULT_ALGORITHM,
                 calibrations: CalibrationStore | None = None,
                 rssi_threshold_dbm: float = -65.0, window: int = 10, window_s: float = 2.0,
                 max_transmitters: int = 256, ttl_s: float = 30.0, tx_array: ArrayGeometry | None = None,
                 grid: Grid | None = None, with_profile: bool = False, require_calibration: bool = False,
                 monitor=None, multipath_floor: bool = True, sigma_floor_deg: float | None = None,
                 **estimator_options) -> None:
        self.array = array
        self.algorithm = algorithm
        if algorithm == "aod" and tx_array is not None:
            estimator_options["tx_array"] = tx_array
        self.estimator = make_estimator(algorithm, array, grid=grid, **estimator_options)
        self.calibrations = calibrations
        self.rssi_threshold_dbm = float(rssi_threshold_dbm)
        self.window = max(1, int(window))
        self.window_s = float(window_s)
        self.max_transmitters = max(1, int(max_transmitters))
        self.ttl_s = float(ttl_s)
        self.tx_array = tx_array
        self.with_profile = bool(with_profile)
        self.require_calibration = bool(require_calibration)
        self.multipath_floor = bool(multipath_floor)   # add MULTIPATH_FLOOR_DEG[bw] to sigma in quadrature
        self.sigma_floor_rad = None if sigma_floor_deg is None else float(np.deg2rad(sigma_floor_deg))   # override
        self.monitor = monitor           # optional wiros.bearing.stale.CalibrationMonitor, fed calibrated frames
        self.newly_stale: deque = deque(maxlen=64)   # keys the monitor flagged stale (callers pop them)
        self.drops: Counter = Counter()
        self.warnings: list[str] = []      # one line per distinct chain/array mismatch (bounded)
        self._rx_allowed = array.usable_chains(max(4, array.n_chain_slots))
        self._chain_sets_seen: set[tuple[str, tuple[int, ...]]] = set()
        self._chains_checked: set[tuple] = set()        # (rx_id, valid mask) already through _check_chains
        self._floor_by_bw: dict[int, float] = {}          # multipath_floor_rad, per bandwidth
        self.n_in = 0
        self.n_out = 0
        self._state: OrderedDict[tuple[str, str], _TxState] = OrderedDict()
        self._oldest_t = math.inf        # a lower bound of every window's last_t: no expiry scan within ttl_s of it

    @property
    def missing_calibrations(self) -> set:
        return set() if self.calibrations is None else set(self.calibrations.missing)

    def _drop(self, frame: Frame, reason: str, message: str = "") -> Drop:
        self.drops[reason] += 1
        return Drop(reason, message, float(frame.t), str(frame.rx_id), str(frame.txmac).lower())

    def _check_chains(self, rx_id: str, frame: Frame) -> None:
        """Warn once per (receiver, received chain set) that does not fit the array's chains."""
        valid = np.asarray(frame.valid, bool)
        memo = (rx_id, valid.shape, valid.tobytes())
        if memo in self._chains_checked:             # same outcome as last time: nothing to add
            return
        received = tuple(int(c) for c in np.flatnonzero(valid.any(axis=1)))
        if len(self._chains_checked) < 256:
            self._chains_checked.add(memo)
        key = (rx_id, received)
        if key in self._chain_sets_seen or len(self._chain_sets_seen) > 64:
            return
        self._chain_sets_seen.add(key)
        extra = sorted(set(received) - set(self.array.chains))
        if not extra:
            return
        usable = sorted(set(received) & set(self.array.chains))
        what = (f"using chains {usable}, ignoring {extra}" if len(usable) >= 2 else
                "fewer than two chains in common: its frames are dropped as array_mismatch")
        self.warnings.append(f"receiver {rx_id or '(no rx_id)'}: frames on chains {list(received)} do not fit "
                             f"array {self.array.name!r} (chains {list(self.array.chains)}); {what}")

    def _expire(self, now: float) -> None:
        if not now - self._oldest_t > self.ttl_s:      # no window can be older than ttl_s (also for NaN times)
            return
        for key in [k for k, s in self._state.items() if now - s.last_t > self.ttl_s]:
            del self._state[key]
        self._oldest_t = min((s.last_t for s in self._state.values() if s.last_t == s.last_t), default=math.inf)

    def _window_for(self, key: tuple[str, str], p: Prepared) -> list[Prepared]:
        state = self._state.pop(key, None)
        if state is None:
            state = _TxState(deque(maxlen=self.window), p.t)
        if state.frames and p.t < state.frames[-1].t:
            state.frames.clear()                                       # time went backwards (new recording)
        state.frames.append(p)
        state.last_t = p.t
        if p.t < self._oldest_t:
            self._oldest_t = p.t
        while state.frames and p.t - state.frames[0].t > self.window_s:
            state.frames.popleft()
        self._state[key] = state
        while len(self._state) > self.max_transmitters:
            self._state.popitem(last=False)
        return list(state.frames)

    def process(self, frame: Frame, with_profile: bool | None = None) -> Bearing | Drop:
        """One frame in; a :class:`Bearing` out, or a :class:`Drop` naming the reason (also counted in ``drops``).
        ``with_profile``: attach the estimator's profile to the bearing (None: the pipeline's default)."""
        if not isinstance(frame, Frame):
            raise TypeError(f"BearingPipeline.process takes a wiros.csi.frames.Frame, got {type(frame).__name__} "
                            f"(simulated frames: wiros.sim.frames.frame_from_sim)")
        with_profile = self.with_profile if with_profile is None else bool(with_profile)
        staged = self._admit(frame)
        if isinstance(staged, Drop):
            return staged
        p, window = staged
        try:
            est = self.estimator.estimate(window, with_profile=with_profile)
        except BearingError as exc:
            return self._drop(frame, getattr(exc, "reason", "error"), str(exc))
        return self._emit(frame, p, window, est)

    def process_batch(self, frames: Sequence[Frame], *, with_profile: bool | None = None) -> list[Bearing | Drop]:
        """Many frames in (what a node found queued, or a whole capture); one :class:`Bearing` or :class:`Drop` per
        frame out, in input order, equal to calling :meth:`process` on each in turn (up to rounding:
        tests/test_bearing_batch.py checks AoA and relative sigma within 1e-7 and identical drops).

        The RSSI/calibration gate runs first for every frame, then the preprocessing of all gated frames at once
        (:func:`~wiros.bearing.preprocess_batch.preprocess_batch`); the calibration monitor and the per-transmitter
        windows then see the frames one by one, in order, exactly as in :meth:`process` (so every frame sees the
        window it would have seen); the estimates of all admitted frames are computed at once by
        :meth:`BearingEstimator.estimate_batch`, vectorised over frames by the estimators that implement it. A
        malformed frame becomes its counted :class:`Drop` without affecting its neighbours. Raises TypeError,
        before touching any state, when an item is not a :class:`~wiros.csi.frames.Frame`; any other exception
        (not bad input: a bug) is raised at its frame, after the frames before it were processed."""
        frames = list(frames)
        for frame in frames:
            if not isinstance(frame, Frame):
                raise TypeError(f"BearingPipeline.process_batch takes wiros.csi.frames.Frame objects, got "
                                f"{type(frame).__name__} (simulated frames: wiros.sim.frames.frame_from_sim)")
        with_profile = self.with_profile if with_profile is None else bool(with_profile)
        gates: list = []
        for frame in frames:
            try:
                gates.append(self._gate(frame))
            except Exception as exc:        # noqa: BLE001  (raised at its frame below)
                gates.append(exc)
        todo = [i for i, g in enumerate(gates) if not isinstance(g, (tuple, Exception))]
        prepared: list = [None] * len(frames)
        for i, prep in zip(todo, preprocess_batch([frames[i] for i in todo], [gates[i] for i in todo],
                                                  rx_allowed=self._rx_allowed)):
            prepared[i] = prep
        out: list[Bearing | Drop | None] = [None] * len(frames)
        admitted: list[int] = []
        staged: list[tuple[Prepared, list[Prepared]]] = []
        for i, frame in enumerate(frames):
            self.n_in += 1
            self._expire(float(frame.t))
            gate = gates[i]
            if isinstance(gate, Exception):
                raise gate
            if isinstance(gate, tuple):
                out[i] = self._drop(frame, *gate)
                continue
            rx_id = str(frame.rx_id)
            self._check_chains(rx_id, frame)
            res = self._stage(frame, rx_id, prepared[i])
            if isinstance(res, Drop):
                out[i] = res
            else:
                admitted.append(i)
                staged.append(res)
        results = self.estimator.estimate_batch([w for _, w in staged], with_profile=with_profile) if staged else []
        for i, (p, window), est in zip(admitted, staged, results):
            frame = frames[i]
            if isinstance(est, BearingError):
                out[i] = self._drop(frame, getattr(est, "reason", "error"), str(est))
            else:
                out[i] = self._emit(frame, p, window, est)
        return out      # type: ignore[return-value]  # every slot is filled above

    def _admit(self, frame: Frame) -> Drop | tuple[Prepared, list[Prepared]]:
        """The per-frame stage before estimation: count the frame, expire silent transmitters, gate on RSSI and
        calibration, preprocess, feed the calibration monitor and add the frame to its transmitter's window.
        Returns the frame's :class:`Drop`, or (prepared frame, its window snapshot)."""
        self.n_in += 1
        t = float(frame.t)
        self._expire(t)
        gate = self._gate(frame)
        if isinstance(gate, tuple):
            return self._drop(frame, *gate)
        rx_id = str(frame.rx_id)
        self._check_chains(rx_id, frame)
        p: Prepared | BearingError
        try:
            p = preprocess(frame, gate, rx_allowed=self._rx_allowed)
        except BearingError as exc:
            p = exc
        return self._stage(frame, rx_id, p)

    def _gate(self, frame: Frame) -> tuple[str, str] | Calibration | None:
        """RSSI and calibration gate of a frame: its drop (reason, message), or its calibration (None: none)."""
        rssi = frame.rssi_dbm
        if rssi is not None and math.isfinite(rssi) and rssi < self.rssi_threshold_dbm:
            return "low_rssi", f"RSSI {rssi} dBm below {self.rssi_threshold_dbm:g}"
        if self.calibrations is None:
            return None
        rx_id = str(frame.rx_id)
        cal = self.calibrations.resolve(rx_id, int(frame.chan), int(frame.bw_mhz))
        if cal is None and self.require_calibration:
            return "no_calibration", f"no calibration for {(rx_id, frame.chan, frame.bw_mhz)}"
        return cal

    def _stage(self, frame: Frame, rx_id: str,
               p: Prepared | Exception) -> Drop | tuple[Prepared, list[Prepared]]:
        """A preprocessed frame (or its preprocessing error) into the monitor and its transmitter's window."""
        try:
            if isinstance(p, Exception):
                if isinstance(p, BearingError) and getattr(p, "reason", "") == "missing_chains" \
                        and self._fits_without_mask(frame):
                    p.reason = "array_mismatch"
                raise p
            if self.monitor is not None and p.calibrated:
                key = (rx_id, int(frame.chan), int(frame.bw_mhz))
                if self.monitor.observe(key, p):
                    self.newly_stale.append(key)
        except BearingError as exc:
            return self._drop(frame, getattr(exc, "reason", "error"), str(exc))
        return p, self._window_for((rx_id, str(frame.txmac)), p)

    def _emit(self, frame: Frame, p: Prepared, window: list[Prepared], est: Estimate) -> Bearing | Drop:
        """The per-frame stage after estimation: AoD from a MIMO transmitter, finiteness, the multipath sigma
        floor; the frame's :class:`Bearing` (or its :class:`Drop`)."""
        try:
            aod, sigma_aod = est.aod_rad, est.sigma_aod_rad
            if aod is None and self.tx_array is not None and est.range_m is not None:
                out = estimate_aod(window[-1:], est.aoa_rad, est.range_m, self.array.positions_for(p.rx_chains),
                                   self.tx_array)
                if out is not None:
                    aod, sigma_aod = out[0], out[1]
        except BearingError as exc:
            return self._drop(frame, getattr(exc, "reason", "error"), str(exc))
        if not (math.isfinite(est.aoa_rad) and math.isfinite(est.sigma_aoa_rad)):
            return self._drop(frame, "nonfinite_estimate", "the estimator returned a non-finite angle or sigma")
        self.n_out += 1
        sigma = float(est.sigma_aoa_rad)
        if self.multipath_floor:
            floor = self.sigma_floor_rad
            if floor is None:
                bw = int(frame.bw_mhz)
                floor = self._floor_by_bw.get(bw)
                if floor is None:
                    floor = self._floor_by_bw[bw] = multipath_floor_rad(bw)
            sigma = float(min(np.pi, np.hypot(sigma, floor)))
        rssi_dbm = frame.rssi_dbm
        rssi = float("nan") if rssi_dbm is None or not math.isfinite(rssi_dbm) else float(rssi_dbm)
        return Bearing(float(frame.t), str(frame.rx_id), str(frame.txmac).lower(), int(frame.chan),
                       int(frame.bw_mhz), rssi, float(est.aoa_rad), aod, sigma, sigma_aod, self.algorithm,
                       p.calibrated, int(frame.seq), est.profile)

    @staticmethod
    def _fits_without_mask(frame: Frame) -> bool:
        """True when the frame has two usable chains before the array's chain mask (then a lack of chains is the
        array's, an ``array_mismatch``); zero chains count as missing, as in preprocessing."""
        usable = np.asarray(frame.valid, bool) & np.any(np.asarray(frame.csi) != 0, axis=0)
        return int(usable.any(axis=1).sum()) >= 2

    def run(self, frames) -> list[Bearing]:
        """Process an iterable of frames; returns the bearings produced (drops are counted in ``drops``)."""
        return [b for b in map(self.process, frames) if isinstance(b, Bearing)]

    @property
    def n_transmitters(self) -> int:
        return len(self._state)


__all__ = ["DEFAULT_ALGORITHM", "MULTIPATH_FLOOR_DEG", "BearingPipeline", "multipath_floor_rad"]
