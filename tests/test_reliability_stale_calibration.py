"""Stale calibration after a router reboot (wiros.bearing.stale): the simulator re-draws the receiver's hardware
offsets (``Simulator.reset``, what a virtual-router reboot does); the monitor inside the BearingPipeline must flag the
key after the gap, and must not flag it without a re-draw (same gap, same calibration)."""

from __future__ import annotations

import numpy as np
import pytest

from test_bearing_kit import calibration_scene, robot_frames
from wiros.arrays import rtac86u_ula
from wiros.bearing.calibration import CalibrationStore, calibrate_wireless
from wiros.bearing.pipeline import BearingPipeline
from wiros.bearing.preprocess import preprocess
from wiros.bearing.stale import CalibrationMonitor, steering_fit

ARRAY = rtac86u_ula()
RX = "127.0.0.2"


def _frames(sim, t0, t1):
    frames, _ = robot_frames(sim, t0, t1)
    for f in frames:
        f.rx_id = RX
    return frames


@pytest.fixture(scope="module")
def calibrated():
    sim = calibration_scene(seed=3)
    frames, truth = robot_frames(sim, 0.0, 10.0)
    cal, _ = calibrate_wireless([preprocess(f) for f in frames], truth, ARRAY, RX)
    return sim, cal


def _pipeline(cal):
    store = CalibrationStore()
    store.add(cal)
    return BearingPipeline(ARRAY, "fft", store, window=1, monitor=CalibrationMonitor(ARRAY, min_gap_s=1.0))


def test_steering_fit_separates_good_and_redrawn_offsets(calibrated):
    sim, cal = calibrated
    good = [steering_fit(preprocess(f, cal), ARRAY) for f in _frames(sim, 10.0, 12.0)]
    assert np.median(good) > 0.99
    uncal = [steering_fit(preprocess(f), ARRAY) for f in _frames(sim, 12.0, 13.0)]
    assert np.median(uncal) < 0.9


def test_no_stale_flag_across_a_gap_without_reboot(calibrated):
    sim, cal = calibrated
    pipe = _pipeline(cal)
    pipe.run(_frames(sim, 10.0, 14.0))
    pipe.run(_frames(sim, 20.0, 26.0))                       # 6 s gap, same hardware
    key = (RX, 155, 80)
    assert pipe.monitor.state(key) == "ok" and not pipe.newly_stale


def test_reboot_redraw_flags_stale_after_the_gap():
    detected, qs = 0, []
    for seed in range(10, 18):
        sim = calibration_scene(seed=seed)
        frames, truth = robot_frames(sim, 0.0, 8.0)
        cal, _ = calibrate_wireless([preprocess(f) for f in frames], truth, ARRAY, RX)
        pipe = _pipeline(cal)
        pipe.run(_frames(sim, 10.0, 14.0))
        key = (RX, 155, 80)
        assert pipe.monitor.state(key) == "ok"
        sim.reset("robot")                                   # reboot: new offsets, stream gap of 4 s
        after = _frames(sim, 18.0, 24.0)
        qs.append(float(np.median([steering_fit(preprocess(f, cal), ARRAY) for f in after[:20]])))
        pipe.run(after)
        if pipe.monitor.is_stale(key):
            detected += 1
            assert list(pipe.newly_stale) == [key]
    # a re-draw nearly consistent with a plane wave is undetectable; most are caught (documented rate)
    assert detected >= 6, (detected, qs)


def test_monitor_state_is_bounded():
    mon = CalibrationMonitor(ARRAY, max_keys=8)
    sim = calibration_scene(seed=4)
    frames = _frames(sim, 0.0, 0.5)
    p = preprocess(frames[0])
    for i in range(100):
        mon.observe((f"10.0.{i // 250}.{i % 250}", 155, 80), p)
    assert mon.n_keys == 8
