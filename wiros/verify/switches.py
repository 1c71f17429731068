"""Channel switching along a drive (WiROS paper Fig. 8b): channel segments, the AP locked on, switch downtime.

A receiver captures on one channel at a time, so a recording of a drive with automatic switching is a sequence of
*segments* of consecutive frames on one (centre channel, bandwidth). The AP the sensor was locked on in a segment is
the transmitter with the strongest mean RSSI there (ties: the most frames). A switch event is the boundary between
two segments; its downtime is, as in :class:`wiros.csi.switching.DowntimeMeter`, the time from the last frame on the
old channel to the first frame on the new one.

Memory is O(segments x transmitters heard), independent of the number of frames.
"""

from __future__ import annotations

from dataclasses import dataclass, field

MAX_MACS_PER_SEGMENT = 64


@dataclass
class Segment:
    chan: int
    bw_mhz: int
    t_first: float
    t_last: float
    n_frames: int = 0
    macs: dict[str, list[float]] = field(default_factory=dict)       # mac -> [n, Σ rssi, n with rssi]

    @property
    def locked_mac(self) -> str:
        def score(item):
            n, s, nr = item[1]
            return (s / nr if nr else -999.0, n)
        return max(self.macs.items(), key=score)[0] if self.macs else ""

    def mean_rssi(self, mac: str) -> float | None:
        n, s, nr = self.macs.get(mac, (0, 0.0, 0))
        return s / nr if nr else None


@dataclass
class SwitchEvent:
    t_last_old: float
    t_first_new: float
    from_chan: int
    to_chan: int
    from_mac: str
    to_mac: str

    @property
    def downtime_s(self) -> float:
        return self.t_first_new - self.t_last_old


class SwitchAccumulator:
    """Feed frames in time order with :meth:`add`; read :attr:`segments` and :meth:`events`."""

    def __init__(self) -> None:
        self.segments: list[Segment] = []
        self.out_of_order = 0

    def add(self, frame) -> None:
        t, chan, bw = float(frame.t), int(frame.chan), int(frame.bw_mhz)
        cur = self.segments[-1] if self.segments else None
        if cur is not None and t < cur.t_last:
            self.out_of_order += 1
        if cur is None or (cur.chan, cur.bw_mhz) != (chan, bw):
            cur = Segment(chan, bw, t, t)
            self.segments.append(cur)
        cur.t_last = max(cur.t_last, t)
        cur.n_frames += 1
        mac = str(frame.txmac).lower()
        stats = cur.macs.get(mac)
        if stats is None:
            if len(cur.macs) >= MAX_MACS_PER_SEGMENT:
                return
            stats = cur.macs[mac] = [0, 0.0, 0]
        stats[0] += 1
        if frame.rssi_dbm is not None:
            stats[1] += float(frame.rssi_dbm)
            stats[2] += 1

    def events(self) -> list[SwitchEvent]:
        return [SwitchEvent(a.t_last, b.t_first, a.chan, b.chan, a.locked_mac, b.locked_mac)
                for a, b in zip(self.segments, self.segments[1:])]


__all__ = ["Segment", "SwitchAccumulator", "SwitchEvent"]
