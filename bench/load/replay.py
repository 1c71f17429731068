"""A CSI source for the virtual router that replays pre-generated datagrams from memory (``--source
bench.load.replay:make_source``): the channel simulator runs once for ``LOOP_S`` seconds per tuning, then the same
payloads are served cyclically at their original times (shifted by whole loops). Costs a memory copy per datagram
instead of a simulation, so the load bench can reach rates a live simulation cannot on this machine."""

from __future__ import annotations

import bisect
import threading
from typing import Any, Sequence

from wiros.sim.router_source import SimulatorSource

LOOP_S = 1.0


class ReplaySource:
    """:class:`wiros.sim.router_state.CsiSource` serving a recorded loop of the simulator's output (see module doc)."""

    def __init__(self, scene: Any, seed: int = 0) -> None:
        self.inner = SimulatorSource(scene, seed)
        self._loops: dict[tuple, tuple[list[float], list[bytes]]] = {}
        self._lock = threading.Lock()

    def canonical_id(self, receiver_id: str) -> str:
        return self.inner.canonical_id(receiver_id)

    def _loop(self, receiver_id: str, params) -> tuple[list[float], list[bytes]]:
        key = (receiver_id, params.chanspec, params.core_mask, params.nss_mask)
        with self._lock:
            if key not in self._loops:
                out = self.inner.datagrams(receiver_id, params, 0.0, LOOP_S, ())
                self._loops[key] = ([t for t, _ in out], [p for _, p in out])
            return self._loops[key]

    def datagrams(self, receiver_id: str, params, t0_s: float, t1_s: float,
                  beacons: Sequence = ()) -> list[tuple[float, bytes]]:
        times, payloads = self._loop(receiver_id, params)
        out: list[tuple[float, bytes]] = []
        if not times or t1_s <= t0_s:
            return out
        k = int(t0_s // LOOP_S)
        while k * LOOP_S < t1_s:
            base = k * LOOP_S
            lo = bisect.bisect_left(times, t0_s - base)
            hi = bisect.bisect_left(times, t1_s - base)
            out.extend((base + times[i], payloads[i]) for i in range(lo, hi))
            k += 1
        return out

    def scan(self, receiver_id: str, band_ghz: float, t_s: float):
        return self.inner.scan(receiver_id, band_ghz, t_s)

    def redraw_hardware(self, receiver_id: str) -> None:
        self.inner.redraw_hardware(receiver_id)
        with self._lock:
            self._loops.clear()

    def hardware_state(self, receiver_id: str) -> dict:
        return self.inner.hardware_state(receiver_id)


def make_source(scene: Any, seed: int = 0) -> ReplaySource:
    return ReplaySource(scene, seed)
