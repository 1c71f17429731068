"""Issue #8: the live virtual router's memory must not grow when its emitter falls behind the scene clock.

Cause: the emitter asked the simulator for everything since its last tick in one call; on a starved machine the
backlog (and so every payload of it, held at once) grew with the lag, ~3.5 MB per second of lag at 200 frames/s
of a 4x4 80 MHz AP (bench/bench_router_memory.py, bench/RESULTS.md). These tests drive the real
:class:`wiros.sim.router.Emitter` with a scripted scene clock (no wall-clock dependence): each tick presents a
backlog, and tracemalloc measures the peak Python memory of that tick in the emitter thread.
"""

from __future__ import annotations

import socket
import threading
import tracemalloc
from pathlib import Path

import pytest

from wiros.csi.channels import encode_chanspec
from wiros.sim.router import Emitter
from wiros.sim.router_source import SimulatorSource
from wiros.sim.router_state import CsiParams, VirtualRouter

EMITTER_ADDRESS = "127.0.0.77"       # the emitter binds (address, 5500); a loopback address no other test uses
DATAGRAMS_PER_FRAME = 16             # 4x4 AP, all cores and streams
RATE_HZ = 200.0
BACKLOGS_S = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)   # scene seconds presented at each successive tick
# Measured per-tick peaks (MB) for backlogs 0.25 .. 8 s, before the fix: 7.3, 6.0, 7.7, 11.6, 19.2, 34.1 (~3.7 MB
# per second of backlog: every payload of it alive at once); with it: 7.3, then 5.1 for every backlog (one 0.25 s
# window, 800 datagrams of 1,042 B, plus the simulator's batch temporaries). The first tick also builds the
# simulator's caches, so the bounds apply from the second tick on, halfway between the two behaviours.
MAX_TICK_PEAK_MB = 12.0              # any tick after the first
MAX_PEAK_GROWTH_MB = 3.0             # peak of the 8 s tick minus the peak of the 0.5 s tick (before: 28 MB)


def scene_yaml() -> str:
    return "\n".join([
        "name: router-memory-test",
        "walls:",
        "  - {polygon: [[0, 0], [8, 0], [8, 6], [0, 6]], reflection: -0.3}",
        "aps:",
        '  - {id: ap, mac: "02:00:00:00:01:01", position: [4, 4], array: square_0019, channel: 36, bw_mhz: 80, '
        f"rate_hz: {RATE_HZ}, ssid: mem}}",
        "robots:",
        '  - {id: r1, mac: "02:00:00:00:00:01", array: rtac86u_ula, rx_id: 127.0.0.2, '
        "trajectory: {type: static, pose: [2.0, 1.0, 90]}}",
        ""])


class ScriptedClock:
    """The emitter's scene clock: returns ``times`` one per call (then the last forever). The emitter calls it once
    at start and then at the start of every tick, so from the third call on it records the tracemalloc peak since
    the previous call: the peak of the tick that emitted ``times[k] - times[k - 1]``, k = 1, 2, ..."""

    def __init__(self, times: list[float]) -> None:
        self.times = list(times)
        self.calls = 0
        self.tick_peaks_mb: list[float] = []
        self.done = threading.Event()
        self._base = 0

    def __call__(self) -> float:
        if tracemalloc.is_tracing():
            current, peak = tracemalloc.get_traced_memory()
            if self.calls > 1 and not self.done.is_set():
                self.tick_peaks_mb.append((peak - self._base) / 1e6)
            tracemalloc.reset_peak()
            self._base = current
        i = min(self.calls, len(self.times) - 1)
        self.calls += 1
        if self.calls > len(self.times):
            self.done.set()
        return self.times[i]


@pytest.fixture
def sink():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()
    s.close()


def run_emitter(router, sink, times: list[float], **kw) -> tuple[Emitter, ScriptedClock]:
    """Start an emitter on ``router`` whose scene clock is ``times``; return it closed once the script ran."""
    emitter = Emitter(router, EMITTER_ADDRESS, sink, epoch_unix_s=0.0, tick_s=0.001, **kw)
    clock = ScriptedClock(times)
    emitter.sim_time = clock
    emitter.start()
    try:
        assert clock.done.wait(120), "the emitter did not get through its scripted ticks"
    finally:
        emitter.close()
    return emitter, clock


def test_emitter_memory_stays_flat_as_the_backlog_grows(tmp_path, sink):
    scene = tmp_path / "scene.yaml"
    scene.write_text(scene_yaml())
    source = SimulatorSource(scene, seed=1)
    router = VirtualRouter("r1", source)
    router.reload_firmware()
    router.set_csi_params("eth6", CsiParams(encode_chanspec(36, 80)))
    times = [0.0]
    for b in BACKLOGS_S:
        times.append(times[-1] + b)
    was_tracing = tracemalloc.is_tracing()
    if not was_tracing:
        tracemalloc.start(1)
    try:
        emitter, clock = run_emitter(router, sink, times, max_lag_s=60.0)
    finally:
        if not was_tracing:
            tracemalloc.stop()
    # every frame of [0, end) sent exactly once: chunking neither loses nor repeats datagrams
    frames = [x for x in source.sim.transmissions(0.0, times[-1]) if x[1] == "ap"]
    assert emitter.sent == DATAGRAMS_PER_FRAME * len(frames) > 0
    assert emitter.skips == 0 and emitter.skipped_s == 0.0
    peaks = dict(zip(BACKLOGS_S, clock.tick_peaks_mb))
    assert len(peaks) == len(BACKLOGS_S), clock.tick_peaks_mb
    assert max(p for b, p in peaks.items() if b != BACKLOGS_S[0]) < MAX_TICK_PEAK_MB, peaks
    assert peaks[8.0] - peaks[0.5] < MAX_PEAK_GROWTH_MB, peaks


class RecordingRouter:
    """Stands in for :class:`VirtualRouter`: records the windows asked for, one 8-byte payload per window."""

    router_id = "fake"

    def __init__(self) -> None:
        self.windows: list[tuple[float, float]] = []

    def emitted_datagrams(self, t0: float, t1: float, beacons=()) -> list[tuple[float, bytes]]:
        self.windows.append((t0, t1))
        return [(t0, b"datagram")]


def test_emitter_asks_bounded_windows_and_drops_a_backlog_beyond_max_lag(sink):
    router = RecordingRouter()
    # ticks: start at 10, then a 3 s backlog (within the 5 s lag bound), then a 100 s one (dropped), then 0.5 s
    emitter, _ = run_emitter(router, sink, [10.0, 13.0, 113.0, 113.5], window_s=0.25, max_lag_s=5.0)
    w = router.windows
    assert all(0 < t1 - t0 <= 0.25 + 1e-12 for t0, t1 in w), w
    assert w[0][0] == 10.0 and w[-1][1] == 113.5
    gaps = [(a1, b0) for (_, a1), (b0, _) in zip(w, w[1:]) if a1 != b0]
    assert gaps == [(13.0, 113.0)]                       # windows tile exactly, except the dropped backlog
    assert emitter.skips == 1 and emitter.skipped_s == pytest.approx(100.0)
    assert emitter.sent == len(w) == 12 + 2


def test_emitter_rejects_unbounded_settings(sink):
    router = RecordingRouter()
    with pytest.raises(ValueError):
        Emitter(router, EMITTER_ADDRESS, sink, epoch_unix_s=0.0, window_s=0.0)
    with pytest.raises(ValueError):
        Emitter(router, EMITTER_ADDRESS, sink, epoch_unix_s=0.0, max_lag_s=float("inf"))


if __name__ == "__main__":   # pragma: no cover
    raise SystemExit(pytest.main([str(Path(__file__)), "-q"]))
