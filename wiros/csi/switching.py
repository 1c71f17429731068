"""Automatic channel switching: follow the nearest (strongest) access point, without flapping.

:class:`ChannelSwitchPolicy` keeps a time-smoothed RSSI per known AP, fed by scans (every AP the router sees) and by
CSI frames (the APs heard on the current channel, which are fresher). It locks onto the strongest AP and switches
only when another AP is stronger by at least ``margin_db`` *and* the current lock is at least ``min_dwell_s`` old:
staying on the current AP is preferred, as in the WiROS paper. When the current AP has not been heard for
``stale_after_s`` it switches to the best remaining AP at once.

:class:`DowntimeMeter` measures the sensing downtime of a switch: from the last frame received on the old channel to
the first frame received on the new one (frames of the old channel still in flight after the request count as "last").
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Iterable

from wiros.csi.channels import centre_channel
from wiros.csi.scanner import AccessPoint
from wiros.errors import ParameterError


@dataclass(frozen=True)
class SwitchConfig:
    margin_db: float = 6.0        # a candidate must beat the current AP by this much
    min_dwell_s: float = 5.0      # minimum time on one AP before switching away
    stale_after_s: float = 10.0   # an AP not heard for this long is considered gone
    smoothing_tau_s: float = 1.0  # time constant of the RSSI low-pass filter
    bw_mhz: int | None = None     # capture bandwidth after a switch; None = the AP's bandwidth

    def validate(self) -> "SwitchConfig":
        if not (self.margin_db >= 0 and math.isfinite(self.margin_db)):
            raise ParameterError(f"switch margin_db must be >= 0, got {self.margin_db}")
        if not (self.min_dwell_s >= 0 and math.isfinite(self.min_dwell_s)):
            raise ParameterError(f"switch min_dwell_s must be >= 0, got {self.min_dwell_s}")
        if not self.stale_after_s > 0:
            raise ParameterError(f"switch stale_after_s must be > 0, got {self.stale_after_s}")
        if not self.smoothing_tau_s >= 0:
            raise ParameterError(f"switch smoothing_tau_s must be >= 0, got {self.smoothing_tau_s}")
        if self.bw_mhz not in (None, 20, 40, 80):
            raise ParameterError(f"switch bw_mhz must be 20, 40 or 80, got {self.bw_mhz}")
        return self


@dataclass
class TrackedAp:
    mac: str
    channel: int          # control channel
    bw_mhz: int
    rssi_dbm: float       # smoothed
    last_seen: float
    ssid: str = ""


@dataclass(frozen=True)
class SwitchDecision:
    target: TrackedAp
    from_channel: int | None    # control channel before the switch (None before the first lock)
    to_channel: int
    bw_mhz: int
    reason: str                 # "initial_lock" | "stronger_ap" | "current_lost"


class ChannelSwitchPolicy:
    """Pick the AP to capture from (see module docstring). Thread-safe."""

    def __init__(self, config: SwitchConfig = SwitchConfig(), max_aps: int = 512) -> None:
        self.config = config.validate()
        self.max_aps = int(max_aps)
        self._aps: dict[str, TrackedAp] = {}
        self._lock = threading.Lock()
        self.current: str | None = None
        self.current_channel: int | None = None
        self.locked_since: float | None = None

    def _update(self, mac: str, rssi_dbm: float, t: float, channel: int | None = None, bw: int | None = None,
                ssid: str | None = None) -> None:
        ap = self._aps.get(mac)
        if ap is None:
            if channel is None or bw is None:
                return
            if len(self._aps) >= self.max_aps:
                oldest = min(self._aps.values(), key=lambda a: a.last_seen)
                del self._aps[oldest.mac]
            self._aps[mac] = TrackedAp(mac, channel, bw, float(rssi_dbm), t, ssid or "")
            return
        dt = max(0.0, t - ap.last_seen)
        tau = self.config.smoothing_tau_s
        alpha = 1.0 if tau == 0 else 1.0 - math.exp(-dt / tau)
        alpha = max(alpha, 0.05)   # samples at the same instant still move the estimate a little
        ap.rssi_dbm += alpha * (float(rssi_dbm) - ap.rssi_dbm)
        ap.last_seen = max(ap.last_seen, t)
        if channel is not None:
            ap.channel = channel
        if bw is not None:
            ap.bw_mhz = bw
        if ssid:
            ap.ssid = ssid

    def observe_scan(self, aps: Iterable[AccessPoint], t: float) -> None:
        """Feed one scan's results, all taken at time ``t``."""
        with self._lock:
            for ap in aps:
                self._update(ap.mac, ap.rssi_dbm, t, ap.channel, ap.bw, ap.ssid)

    def observe_frame(self, mac: str, rssi_dbm: int | None, t: float) -> None:
        """Feed the RSSI of one CSI frame; only APs already known from a scan are tracked."""
        if rssi_dbm is None:
            return
        with self._lock:
            if mac in self._aps:
                self._update(mac, rssi_dbm, t)

    def aps(self, now: float) -> list[TrackedAp]:
        """Fresh APs, strongest first."""
        with self._lock:
            fresh = [a for a in self._aps.values() if now - a.last_seen <= self.config.stale_after_s]
        return sorted(fresh, key=lambda a: -a.rssi_dbm)

    def decide(self, now: float) -> SwitchDecision | None:
        """The switch to make now, or None to stay."""
        ranked = self.aps(now)
        if not ranked:
            return None
        best = ranked[0]
        cfg = self.config
        with self._lock:
            cur = self._aps.get(self.current) if self.current else None
        if cur is None and self.current is None:
            return self._decision(best, "initial_lock")
        if cur is None or now - cur.last_seen > cfg.stale_after_s:
            return None if best.mac == self.current else self._decision(best, "current_lost")
        if best.mac == cur.mac:
            return None
        dwell = now - (self.locked_since if self.locked_since is not None else now)
        if best.rssi_dbm >= cur.rssi_dbm + cfg.margin_db and dwell >= cfg.min_dwell_s:
            return self._decision(best, "stronger_ap")
        return None

    def _decision(self, ap: TrackedAp, reason: str) -> SwitchDecision:
        bw = self.config.bw_mhz or ap.bw_mhz
        if ap.channel <= 14:
            bw = min(bw, 40)
        return SwitchDecision(TrackedAp(**vars(ap)), self.current_channel, ap.channel, bw, reason)

    def commit(self, decision: SwitchDecision, t: float) -> None:
        """Record that ``decision`` was applied at ``t`` (starts the dwell timer)."""
        with self._lock:
            self.current = decision.target.mac
            self.current_channel = decision.to_channel
            self.locked_since = t


@dataclass(frozen=True)
class SwitchRecord:
    from_channel: int | None     # control channels
    to_channel: int
    target_mac: str
    reason: str
    t_request: float
    t_last_old: float | None     # last frame on the old channel (None when nothing was heard before)
    t_first_new: float | None    # first frame on the new channel (None when it never came: failed)
    downtime_s: float | None


class DowntimeMeter:
    """Measure switch downtime from the frame stream (see module docstring). Thread-safe.

    Call :meth:`frame` for every received frame (``chan`` = centre channel as in the datagram), :meth:`begin`
    just before the router is reconfigured, and :meth:`expire` periodically to give up on a switch that never
    produced a frame.
    """

    def __init__(self, timeout_s: float = 10.0) -> None:
        self.timeout_s = float(timeout_s)
        self._lock = threading.Lock()
        self._last_t: float | None = None
        self._last_chan: int | None = None
        self._pending: dict | None = None

    def begin(self, from_channel: int | None, to_channel: int, bw_mhz: int, target_mac: str, reason: str,
              t_request: float) -> None:
        with self._lock:
            old_centre = self._last_chan
            self._pending = dict(from_channel=from_channel, to_channel=to_channel, target_mac=target_mac,
                                 reason=reason, t_request=t_request, t_last_old=self._last_t,
                                 old_centre=old_centre, new_centre=centre_channel(to_channel, bw_mhz))

    @property
    def pending(self) -> bool:
        return self._pending is not None

    def frame(self, t: float, chan: int) -> SwitchRecord | None:
        with self._lock:
            p = self._pending
            self._last_t, self._last_chan = t, chan
            if p is None:
                return None
            if chan != p["new_centre"]:
                if chan == p["old_centre"]:
                    p["t_last_old"] = t if p["t_last_old"] is None else max(p["t_last_old"], t)
                return None
            self._pending = None
        start = p["t_last_old"] if p["t_last_old"] is not None else p["t_request"]
        return SwitchRecord(p["from_channel"], p["to_channel"], p["target_mac"], p["reason"], p["t_request"],
                            p["t_last_old"], t, max(0.0, t - start))

    def expire(self, now: float) -> SwitchRecord | None:
        with self._lock:
            p = self._pending
            if p is None or now - p["t_request"] < self.timeout_s:
                return None
            self._pending = None
        return SwitchRecord(p["from_channel"], p["to_channel"], p["target_mac"], p["reason"], p["t_request"],
                            p["t_last_old"], None, None)
