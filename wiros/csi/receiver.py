"""ROS-free CSI receiver core: UDP source + MAC filter + counters, used by the CSI node and the tests.

Thread model: one thread calls :meth:`CsiReceiver.poll`; other threads may call :meth:`stats`,
:meth:`set_mac_filter` and :meth:`set_expected_channel` at any time.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

from wiros.csi.frames import Frame
from wiros.csi.macfilter import MacFilter
from wiros.csi.source import UdpSource


@dataclass(frozen=True)
class ReceiverStats:
    """A snapshot of the receiver counters."""

    datagrams_received: int
    frames_emitted: int
    drops: dict[str, int] = field(default_factory=dict)   # reason -> count (decode reasons, foreign_source, ...)
    frame_rate_hz: float = 0.0
    chan: int = 0                  # centre channel of the latest frame (or the configured one before any frame)
    control_channel: int = 0       # configured control channel (0 when unknown)
    bw_mhz: int = 0
    kernel_drops: int | None = None
    rcvbuf_bytes: int = 0
    last_frame_t: float | None = None


class CsiReceiver:
    """Reads frames from a :class:`UdpSource`, applies the software MAC filter and keeps counters."""

    def __init__(self, source: UdpSource, mac_filter: MacFilter | str = "", rate_window_s: float = 2.0) -> None:
        self.source = source
        self._filter = mac_filter if isinstance(mac_filter, MacFilter) else MacFilter.parse(mac_filter)
        self.source.accept_mac = self._accept_mac
        self.rate_window_s = float(rate_window_s)
        self._lock = threading.Lock()
        self._frames_emitted = 0
        self._recent: deque[float] = deque(maxlen=10_000)
        self._chan = 0
        self._control = 0
        self._bw = 0
        self._last_t: float | None = None
        self._datagrams = 0
        self._drops: dict[str, int] = {}

    @property
    def mac_filter(self) -> MacFilter:
        return self._filter

    def set_mac_filter(self, mac_filter: MacFilter | str) -> None:
        """Replace the software filter (parse errors raise :class:`ParameterError` and keep the old one)."""
        self._filter = mac_filter if isinstance(mac_filter, MacFilter) else MacFilter.parse(mac_filter)

    def set_expected_channel(self, control_channel: int, bw_mhz: int) -> None:
        with self._lock:
            self._control, self._bw = int(control_channel), int(bw_mhz)

    def _accept_mac(self, mac: str) -> bool:
        return self._filter.matches(mac)

    def poll(self, timeout_s: float = 0.1) -> list[Frame]:
        """Wait up to ``timeout_s``; returns the frames that passed the filter."""
        frames = self.source.read(timeout_s)
        with self._lock:
            # snapshot here: the source's counters are only touched by this thread
            self._datagrams = self.source.datagrams_received
            self._drops = dict(self.source.drops)
            for f in frames:
                self._frames_emitted += 1
                self._recent.append(f.t)
                self._chan, self._bw, self._last_t = f.chan, f.bw_mhz, f.t
        return frames

    def flush(self) -> list[Frame]:
        frames = self.source.flush()
        with self._lock:
            self._frames_emitted += len(frames)
        return frames

    def stats(self, now: float | None = None) -> ReceiverStats:
        """Counters now; the frame rate counts frames stamped in the last ``rate_window_s`` before ``now``."""
        now = time.time() if now is None else now
        with self._lock:
            recent = [t for t in self._recent if now - self.rate_window_s <= t <= now]
            rate = len(recent) / self.rate_window_s
            return ReceiverStats(self._datagrams, self._frames_emitted, dict(self._drops), rate,
                                 self._chan, self._control, self._bw or 0, self.source.kernel_drops(),
                                 self.source.rcvbuf_bytes, self._last_t)

    def close(self) -> None:
        self.source.close()
