"""Pipeline behaviour and bad input: every bad frame is a counted drop, never a NaN bearing."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from test_bearing_kit import calibration_scene, robot_frames
from wiros.arrays import rtac86u_ula
from wiros.bearing import ALGORITHMS, BearingPipeline, CalibrationStore, Drop, calibrate_wireless, preprocess
from wiros.bearing.errors import BadCsi
from wiros.convention import fold_to_front, wrap_angle

ARRAY = rtac86u_ula()


@pytest.fixture(scope="module")
def setup():
    sim = calibration_scene(seed=5)
    frames, truth = robot_frames(sim, 0.0, 10.0)
    cal, _ = calibrate_wireless([preprocess(f) for f in frames], truth, ARRAY, "127.0.0.2")
    test, test_truth = robot_frames(sim, 40.0, 42.0)
    return CalibrationStore([cal]), test, test_truth


@pytest.mark.parametrize("algo", ALGORITHMS)
def test_every_algorithm_after_calibration(setup, algo):
    store, frames, truth = setup
    pipe = BearingPipeline(ARRAY, algo, store, window=1)  # the robot turns: a window blurs
    out = pipe.run(frames)
    assert len(out) == len(frames) and all(b.calibrated for b in out)
    err = np.rad2deg(np.abs(wrap_angle(np.array([b.aoa_rad for b in out]) - fold_to_front(truth))))
    assert np.median(err) < 3.0
    assert all(np.isfinite(b.sigma_aoa_rad) and b.sigma_aoa_rad > 0 for b in out)
    assert all(abs(b.aoa_rad) <= np.pi / 2 + 1e-9 for b in out)        # ULA: front half-plane only


def _bad(frame, kind):
    f = copy.copy(frame)
    f.csi = np.array(frame.csi)
    if kind == "nan":
        f.csi[10, 1, 0] = np.nan
    elif kind == "zero":
        f.csi[:] = 0
    elif kind == "chains":
        f.csi[:, 1:, :] = 0
    elif kind == "bw":
        f.bw_mhz = 160
    return f


@pytest.mark.parametrize("kind,reason", [("nan", "nan_csi"), ("zero", "zero_csi"), ("chains", "missing_chains"),
                                         ("bw", "unknown_bw")])
def test_bad_input_is_a_counted_drop(setup, kind, reason):
    store, frames, _ = setup
    pipe = BearingPipeline(ARRAY, "fft", store)
    assert isinstance(pipe.process(_bad(frames[0], kind)), Drop)
    assert pipe.drops[reason] == 1
    with pytest.raises(BadCsi):
        preprocess(_bad(frames[0], kind))


def test_missing_chain_is_excluded_not_zero(setup):
    store, frames, truth = setup
    f = copy.copy(frames[0])
    f.csi = np.array(frames[0].csi)
    f.csi[:, 2, :] = 0
    p = preprocess(f)
    assert list(p.rx_chains) == [0, 1, 3]
    b = BearingPipeline(ARRAY, "fft", store).process(f)
    assert b is not None and np.rad2deg(abs(wrap_angle(b.aoa_rad - fold_to_front(truth[0])))) < 5


def test_rssi_gate_missing_calibration_and_bounded_state(setup):
    _, frames, _ = setup
    store = CalibrationStore()
    pipe = BearingPipeline(ARRAY, "fft", store, rssi_threshold_dbm=0.0)
    d = pipe.process(frames[0])
    assert isinstance(d, Drop) and d.reason == "low_rssi" and pipe.drops["low_rssi"] == 1
    pipe = BearingPipeline(ARRAY, "fft", store, require_calibration=True)
    d = pipe.process(frames[0])
    assert isinstance(d, Drop) and d.reason == "no_calibration" and pipe.drops["no_calibration"] == 1
    assert pipe.missing_calibrations == {("127.0.0.2", frames[0].chan, 80)}
    pipe = BearingPipeline(ARRAY, "aoa_only", None, max_transmitters=3, ttl_s=5.0)
    for i, f in enumerate(frames[:10]):
        g = copy.copy(f)
        g.txmac = f"02:00:00:00:00:{i:02x}"
        pipe.process(g)
    assert pipe.n_transmitters == 3
    late = copy.copy(frames[0])
    late.t = frames[0].t + 100.0
    pipe.process(late)
    assert pipe.n_transmitters == 1


def test_process_returns_a_typed_drop_and_takes_only_frames(setup):
    store, frames, _ = setup
    pipe = BearingPipeline(ARRAY, "fft", store)
    d = pipe.process(_bad(frames[0], "nan"))
    assert isinstance(d, Drop) and d.reason == "nan_csi" and "NaN" in d.message
    assert d.rx_id == frames[0].rx_id and d.txmac == frames[0].txmac and d.t == frames[0].t
    b = pipe.process(frames[1], with_profile=True)
    assert b.profile is not None and pipe.process(frames[2]).profile is None        # per call, not pipeline state
    with pytest.raises(TypeError, match="frame_from_sim"):
        pipe.process(object())
