"""Streaming front end of the localizer for the ROS node (ROS-free, so it is tested without rclpy).

:class:`OnlineLocalizer` takes AP-side bearings one by one (any order within ``keyframe_s``), drops sample-and-hold
repeats (the same AP re-sending the same source frame's estimate: equal ``seq`` and equal angle, counted in
``n_repeats``), and on :meth:`advance` closes keyframes up to the newest stamp minus one keyframe of slack. Each closed
keyframe runs the same code as the batch CLI: a snapshot fix (:func:`kidnapped.snapshot.snapshot_batch` on the recent
window, its bearings corrected by the per-link bias calibrated so far, :class:`kidnapped.linkbias.LinkBiasCalibrator`,
when the mode's ``link_bias`` says so) and, in track mode, :class:`kidnapped.track.TrackLocalizer`. Outputs are :class:`Output` rows, each keyframe
at most once (track mode: its smoothed estimate ``output_lag_s`` later). Wheel odometry (:meth:`OnlineLocalizer.add_odometry`)
joins track mode's keyframes (:mod:`kidnapped.track`); once any came, a keyframe waits until the odometry covers it,
for at most ``ODOM_WAIT_S`` of newer bearings (then it coasts).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from wiros.errors import ParameterError
from kidnapped.aps import AccessPoint
from kidnapped.config import LocalizerConfig
from kidnapped.linkbias import LinkBiasCalibrator
from kidnapped.snapshot import BearingArrays, snapshot_batch
from kidnapped.track import Odometry, TrackLocalizer

STATUSES = ("waiting", "tracking", "lost")
#: how far (s) the bearings may run ahead of the odometry before a keyframe closes without it
ODOM_WAIT_S = 0.5
#: odometry kept (s)
ODOM_HISTORY_S = 30.0


@dataclass
class Output:
    """One fix: stamp ``t`` (s), ``xy`` (m, map frame), 2x2 ``cov`` (m^2), the status after it, and the robot's
    heading ``yaw_rad`` with its variance (rad²) when known (track mode with odometry), else None / π²."""

    t: float
    xy: np.ndarray
    cov: np.ndarray
    status: str
    yaw_rad: float | None = None
    yaw_var: float = math.pi ** 2


class OnlineLocalizer:
    """Snapshot or track localizer fed bearing by bearing (see the module docs)."""

    def __init__(self, aps: list[AccessPoint], mode: str, cfg: LocalizerConfig | None = None) -> None:
        if mode not in ("snapshot", "track"):
            raise ParameterError(f"mode must be snapshot or track, got {mode!r}")
        self.aps, self.mode, self.cfg = aps, mode, cfg or LocalizerConfig()
        self.by_rx = {a.rx_id: i for i, a in enumerate(aps)}
        self.buf: deque = deque()                 # (t, ap, aoa, sigma), time order not guaranteed
        self.last: dict[int, tuple[int, float]] = {}
        self.tracker = TrackLocalizer(aps, self.cfg) if mode == "track" else None
        self.snapshot_cfg = self.cfg.track_snapshots() if self.tracker is not None else self.cfg
        mode_cfg = self.cfg.for_mode(mode)        # link_bias (snapshot) or track_link_bias (track)
        self.link_bias = LinkBiasCalibrator(aps, mode_cfg) if mode_cfg.link_bias == "calibrate" else None
        self.next_kf: float | None = None
        self.newest_t = -math.inf
        self.last_out_t = -math.inf
        self.status = "waiting"
        self.n_repeats = self.n_unknown_rx = self.n_bad = self.n_late = 0
        self.odom: deque = deque()                # (t, x, y, yaw), time order
        self.n_odom_bad = 0

    def add_odometry(self, t: float, x: float, y: float, yaw: float) -> bool:
        """Queue one odometry pose (odometry frame); False (and counted) if not finite or older than the last."""
        if not all(map(math.isfinite, (t, x, y, yaw))) or (self.odom and t < self.odom[-1][0]):
            self.n_odom_bad += 1
            return False
        self.odom.append((float(t), float(x), float(y), float(yaw)))
        while self.odom and self.odom[0][0] < t - ODOM_HISTORY_S:
            self.odom.popleft()
        return True

    def _odom_at(self, t: float) -> np.ndarray | None:
        """The odometry at ``t`` from the two samples around it (searched from the newest: keyframes are recent)."""
        rows = self.odom
        if not rows or not rows[0][0] <= t <= rows[-1][0]:
            return None
        j = len(rows) - 1
        while j > 0 and rows[j - 1][0] > t:
            j -= 1
        pair = np.array([rows[max(j - 1, 0)], rows[j]], dtype=float)
        return Odometry(pair[:, 0], pair[:, 1:4]).at(t)

    def add(self, t: float, rx_id: str, aoa_rad: float, sigma_rad: float, seq: int | None = None) -> bool:
        """Queue one AP-side bearing; False (and counted) if dropped."""
        ap = self.by_rx.get(rx_id)
        if ap is None:
            self.n_unknown_rx += 1
            return False
        return self.add_index(t, ap, aoa_rad, sigma_rad, seq)

    def add_index(self, t: float, ap: int, aoa_rad: float, sigma_rad: float, seq: int | None = None) -> bool:
        """As :meth:`add`, with the AP given by its index in the APS list."""
        if not (0 <= ap < len(self.aps)) or not all(map(math.isfinite, (t, aoa_rad, sigma_rad))) or sigma_rad <= 0:
            self.n_bad += 1
            return False
        if seq is not None and self.last.get(ap) == (int(seq), float(aoa_rad)):
            self.n_repeats += 1
            return False
        if self.next_kf is not None and t <= self.next_kf - self.cfg.keyframe_s:
            self.n_late += 1                      # its keyframe is already closed
            return False
        if seq is not None:
            self.last[ap] = (int(seq), float(aoa_rad))
        self.buf.append((float(t), int(ap), float(aoa_rad), float(sigma_rad)))
        self.newest_t = max(self.newest_t, float(t))
        if self.next_kf is None:
            self.next_kf = float(t) + self.cfg.keyframe_s
        return True

    def _arrays(self, t_max: float) -> BearingArrays:
        rows = sorted(r for r in self.buf if r[0] <= t_max)
        arr = np.array(rows, dtype=float).reshape(-1, 4)
        return BearingArrays(arr[:, 0], arr[:, 1].astype(int), arr[:, 2], arr[:, 3])

    def advance(self) -> list[Output]:
        """Close every keyframe that is at least one keyframe older than the newest bearing; return new fixes."""
        out: list[Output] = []
        cfg = self.cfg
        while self.next_kf is not None and self.next_kf + cfg.keyframe_s <= self.newest_t:
            t = self.next_kf
            if self.tracker is not None and self.odom and self.odom[-1][0] < t \
                    and self.newest_t - t < ODOM_WAIT_S + cfg.keyframe_s:
                break                             # the odometry has not reached this keyframe yet
            self.next_kf += cfg.keyframe_s
            while self.buf and self.buf[0][0] < t - max(cfg.window_s, cfg.keyframe_s) - 1.0:
                self.buf.popleft()
            b = self._arrays(t)
            if self.link_bias is not None:        # as calibrate_bearings, online: correct by the estimate so far,
                new_b = b.t > t - cfg.keyframe_s  # then feed the keyframe's bearings (time order: late ones dropped)
                self.link_bias.add(b.t[new_b], b.ap_index[new_b], b.aoa_rad[new_b], b.sigma_rad[new_b])
                b = BearingArrays(b.t, b.ap_index, b.aoa_rad - self.link_bias.bias_rad[b.ap_index], b.sigma_rad)
                self.link_bias.advance(t)
            snap = snapshot_batch(self.aps, b, np.array([t]), self.snapshot_cfg)
            ok = snap.n_aps[0] >= cfg.min_aps and np.all(np.isfinite(snap.xy[0]))
            if self.tracker is None:
                if ok:
                    sigma2 = float(snap.sigma_xy[0]) ** 2
                    self.status = "tracking"
                    out.append(Output(t, snap.xy[0].copy(), np.eye(2) * sigma2, self.status))
                elif self.status != "waiting":
                    self.status = "lost"
                continue
            new = b.t > t - cfg.keyframe_s
            self.tracker.add_keyframe(t, b.ap_index[new], b.aoa_rad[new], b.sigma_rad[new],
                                      snap.xy[0] if ok else None, float(snap.sigma_xy[0]),
                                      snap.cov[0] if ok else None, self._odom_at(t))
            if self.tracker.lost:
                if self.status == "tracking":
                    self.status = "lost"
                continue
            self.status = "tracking"
            r = self.tracker.lagged()
            if r is not None and r[0] > self.last_out_t:
                self.last_out_t = r[0]
                head = self.tracker.heading(self.tracker.lagged_k)
                out.append(Output(r[0], np.asarray(r[1]).copy(), np.asarray(r[2]).copy(), self.status,
                                  *(head if head is not None else (None, math.pi ** 2))))
        return out


__all__ = ["OnlineLocalizer", "Output", "STATUSES"]
