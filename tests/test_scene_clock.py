"""Issue #19: the demo's scene clock (shared simulated time that pauses while a consumer lags), ROS-free parts.

The clock file (wiros.sim.simclock) is read by the virtual routers and the simulated odometry; the pacer
(wiros.demo.pacing) decides when it runs. Timing here is bounded and generous: the assertions are on what a paused
clock must never do (advance, emit), not on scheduling.
"""

from __future__ import annotations

import socket
import struct
import time

import pytest

from wiros.demo.pacing import Pacer
from wiros.sim.simclock import CLOCK_FILE, SimClock, SimClockError, SimClockWriter


def test_clock_starts_paused_then_runs_at_its_rate_and_never_goes_back(tmp_path):
    w = SimClockWriter(tmp_path / CLOCK_FILE, epoch_unix_s=1000.0)
    r = SimClock.find(tmp_path)
    assert r is not None and r.epoch_unix_s == 1000.0 and r.rate == 0.0
    time.sleep(0.05)
    assert r.now_s() == 0.0 and r.stamp_s() == 1000.0          # paused at t = 0 until started
    w.set_rate(1.0)
    time.sleep(0.2)
    t1 = r.now_s()
    assert 0.15 <= t1 <= 5.0
    t_pause = w.set_rate(0.0)
    assert t_pause >= t1
    time.sleep(0.1)
    assert r.now_s() == pytest.approx(t_pause, abs=1e-9)      # frozen while paused
    w.set_rate(0.5)
    time.sleep(0.2)
    t2 = r.now_s()
    assert t_pause < t2 <= t_pause + 0.5 * 5.0                 # resumes from where it stopped, no jump
    assert w.paused_wall_s >= 0.09
    with pytest.raises(ValueError):
        w.set_rate(-1.0)


def test_clock_file_errors_are_typed(tmp_path):
    assert SimClock.find(tmp_path) is None                     # no clock: the scene runs on wall time
    with pytest.raises(SimClockError, match="no scene clock"):
        SimClock(tmp_path / "missing.bin")
    (tmp_path / "short.bin").write_bytes(b"\0" * 8)
    with pytest.raises(SimClockError, match="truncated"):
        SimClock(tmp_path / "short.bin")
    (tmp_path / "junk.bin").write_bytes(b"\1" * 64)
    with pytest.raises(SimClockError, match="not a scene clock"):
        SimClock(tmp_path / "junk.bin")


def test_a_reader_never_sees_a_half_written_update(tmp_path):
    w = SimClockWriter(tmp_path / CLOCK_FILE, epoch_unix_s=0.0, rate=1.0)
    r = SimClock(tmp_path / CLOCK_FILE)
    # an update in progress (odd sequence number): the reader retries, then reports the writer as stuck
    seq = struct.unpack_from("<Q", w._map, 8)[0]
    struct.pack_into("<Q", w._map, 8, seq + 1)
    with pytest.raises(SimClockError, match="never finished"):
        r.now_s()
    struct.pack_into("<Q", w._map, 8, seq + 2)
    assert r.now_s() >= 0.0


def test_a_reader_waits_for_a_writer_descheduled_mid_update(tmp_path):
    # the 2026-12-17 demo crash: under load the writer was preempted with the sequence odd and a reader gave up
    # after 1,000 immediate retries (well under a millisecond), killing the simulated odometry
    import threading

    w = SimClockWriter(tmp_path / CLOCK_FILE, epoch_unix_s=0.0, rate=1.0)
    r = SimClock(tmp_path / CLOCK_FILE)
    seq = struct.unpack_from("<Q", w._map, 8)[0]
    struct.pack_into("<Q", w._map, 8, seq + 1)
    finish = threading.Timer(0.2, lambda: struct.pack_into("<Q", w._map, 8, seq + 2))
    finish.start()
    t0 = time.monotonic()
    try:
        assert r.now_s() >= 0.0
    finally:
        finish.join()
    assert 0.15 <= time.monotonic() - t0 < 2.0


def test_pacer_pauses_on_a_lagging_consumer_and_resumes_when_it_caught_up():
    p = Pacer(high_s=0.5, low_s=0.15, stale_s=3.0, max_pause_s=15.0)
    p.report("bearing_ap1", 0.1, wall_s=0.0)
    assert p.should_run(0.0)
    p.report("recorder", 0.8, wall_s=0.1)
    assert not p.should_run(0.1) and p.paused and p.stats.pauses == 1
    assert p.worst(0.1) == (0.8, "recorder")
    p.report("recorder", 0.3, wall_s=0.3)                      # between the thresholds: stay paused (hysteresis)
    assert not p.should_run(0.3)
    p.report("recorder", 0.05, wall_s=0.6)
    assert p.should_run(0.6) and not p.paused
    assert p.stats.paused_wall_s == pytest.approx(0.5) and p.stats.timeouts == 0
    assert p.stats.worst_lag_s == pytest.approx(0.8)


def test_pacer_ignores_stale_reports_and_bounds_a_pause():
    p = Pacer(high_s=0.5, low_s=0.15, stale_s=3.0, max_pause_s=10.0)
    p.report("dead_node", 5.0, wall_s=0.0)
    assert not p.should_run(1.0)
    assert p.should_run(3.5)                                   # its report went stale: it no longer holds the clock
    p.report("stuck_node", 5.0, wall_s=4.0)
    assert not p.should_run(4.0)
    for t in (5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0):
        p.report("stuck_node", 5.0, wall_s=t)
        assert not p.should_run(t)
    p.report("stuck_node", 5.0, wall_s=14.0)
    assert p.should_run(14.0) and p.stats.timeouts == 1       # no pause outlasts max_pause_s
    p.report("x", float("nan"), wall_s=15.0)                   # nothing measured counts as no lag
    assert p.worst(15.0)[0] == 5.0
    with pytest.raises(ValueError):
        Pacer(high_s=0.1, low_s=0.2)


def scene_yaml() -> str:
    return "\n".join([
        "name: scene-clock-test",
        "walls:",
        "  - {polygon: [[0, 0], [8, 0], [8, 6], [0, 6]], reflection: -0.3}",
        "aps:",
        '  - {id: ap, mac: "02:00:00:00:01:01", position: [4, 4], array: rtac86u_ula, channel: 36, bw_mhz: 20, '
        "rate_hz: 100, ssid: clk}",
        "robots:",
        '  - {id: r1, mac: "02:00:00:00:00:01", array: rtac86u_ula, rx_id: 127.0.0.2, '
        "trajectory: {type: static, pose: [2.0, 1.0, 90]}}",
        ""])


def test_a_router_emits_nothing_while_the_scene_clock_is_paused(tmp_path):
    from wiros.csi.channels import encode_chanspec
    from wiros.sim.router import Emitter
    from wiros.sim.router_source import SimulatorSource
    from wiros.sim.router_state import CsiParams, VirtualRouter
    scene = tmp_path / "scene.yaml"
    scene.write_text(scene_yaml())
    source = SimulatorSource(scene, seed=1)
    router = VirtualRouter("r1", source)
    router.reload_firmware()
    router.set_csi_params("eth6", CsiParams(encode_chanspec(36, 20)))
    writer = SimClockWriter(tmp_path / CLOCK_FILE, epoch_unix_s=time.time())
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(0.05)
    emitter = Emitter(router, "127.0.0.78", sink.getsockname(), epoch_unix_s=0.0, tick_s=0.01,
                      sim_clock=SimClock(tmp_path / CLOCK_FILE)).start()

    def drain(for_s: float) -> int:
        n, end = 0, time.monotonic() + for_s
        while time.monotonic() < end:
            try:
                sink.recv(4096)
                n += 1
            except TimeoutError:
                pass
        return n
    try:
        assert drain(0.4) == 0 and emitter.sent == 0            # paused at t = 0: nothing
        writer.set_rate(1.0)
        end, got = time.monotonic() + 30.0, 0                  # the first window also builds the simulator's caches
        while not got and time.monotonic() < end:
            got = drain(0.3)
        assert got > 0
        t_pause = writer.set_rate(0.0)
        # a late emitter still sends the frames of before the pause, then nothing more
        end = time.monotonic() + 30.0
        while time.monotonic() < end and drain(0.3) > 0:
            pass
        sent = emitter.sent
        assert drain(0.4) == 0 and emitter.sent == sent
        frames = [x for x in source.sim.transmissions(0.0, t_pause) if x[1] == "ap"]
        assert sent > 0 and frames and sent % len(frames) == 0, (sent, len(frames))   # exactly [0, t_pause)
    finally:
        emitter.close()
        sink.close()


def test_a_router_command_holds_the_clock_at_once_until_it_ends():
    p = Pacer(high_s=0.5, low_s=0.15, stale_s=3.0, max_pause_s=10.0)
    p.report("/robot/status|127.0.0.2", 0.0, wall_s=0.0, hold=True)     # a scan starts: no hysteresis, stop now
    assert not p.should_run(0.0) and p.stats.holds == 1
    assert p.holders(0.5) == ["/robot/status|127.0.0.2"]
    p.report("/ap1/bearing_status|127.0.1.1|36|20", 0.05, wall_s=0.6)
    assert not p.should_run(0.6)                                        # still held
    p.report("/robot/status|127.0.0.2", 0.0, wall_s=1.0, hold=False)    # the scan is over
    assert p.should_run(1.0) and p.stats.timeouts == 0
    p.report("/robot/status|127.0.0.2", 0.0, wall_s=2.0, hold=True)     # a command that never reports its end
    assert not p.should_run(2.0)
    assert p.should_run(5.5)                                            # its hold went stale: the scene goes on


def test_the_clock_stops_exactly_at_its_end(tmp_path):
    w = SimClockWriter(tmp_path / CLOCK_FILE, epoch_unix_s=50.0, rate=20.0, end_s=1.0)
    r = SimClock(tmp_path / CLOCK_FILE)
    time.sleep(0.2)                                            # 4 s of scene time at rate 20, capped at 1 s
    assert r.now_s() == 1.0 and r.stamp_s() == 51.0 and r.end_s == 1.0
    assert w.set_rate(1.0) == 1.0 and r.now_s() == 1.0


def test_an_emitter_behind_the_scene_clock_says_so_until_it_caught_up(tmp_path):
    from wiros.sim.beacons import BeaconRegistry
    from wiros.sim.router import Emitter
    from wiros.sim.router_source import SimulatorSource
    from wiros.sim.router_state import VirtualRouter
    scene = tmp_path / "scene.yaml"
    scene.write_text(scene_yaml())
    registry = BeaconRegistry(tmp_path / "registry")
    writer = SimClockWriter(registry.dir / CLOCK_FILE, epoch_unix_s=0.0)
    router = VirtualRouter("r1", SimulatorSource(scene, seed=1))
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    emitter = Emitter(router, "127.0.0.79", sink.getsockname(), epoch_unix_s=0.0, registry=registry,
                      sim_clock=SimClock(registry.dir / CLOCK_FILE))
    flag = registry.dir / "lag.r1"
    try:
        emitter.lag_s = 0.5                                    # a tick that found it 0.5 s behind
        emitter._report_lag()
        assert flag.exists()
        emitter.lag_s = 0.1                                    # between the thresholds: still behind
        emitter._report_lag()
        assert flag.exists()
        emitter.lag_s = 0.02
        emitter._report_lag()
        assert not flag.exists()
        assert registry.beacons() == []                        # the flag is not mistaken for a beacon entry
    finally:
        emitter.close()
        sink.close()
        writer.close()
