"""Wireless calibration on the simulator: recovers the per-chain offsets, fixes bearings, survives a router reset;
calibration files are validated."""

from __future__ import annotations

import numpy as np
import pytest

from test_bearing_kit import calibration_scene, robot_frames
from wiros.arrays import rtac86u_ula
from wiros.bearing.algorithms import make_estimator
from wiros.bearing.calibration import (CalibrationStore, calibrate_wireless, levenberg_marquardt, load_calibration,
                                       loss, closed_form, save_calibration)
from wiros.bearing.errors import CalibrationFileError, CalibrationMismatch
from wiros.bearing.preprocess import preprocess
from wiros.convention import fold_to_front, wrap_angle

ARRAY = rtac86u_ula()
RX = "127.0.0.2"


def _calibrate(sim, t0, t1, **kw):
    frames, truth = robot_frames(sim, t0, t1)
    return calibrate_wireless([preprocess(f) for f in frames], truth, ARRAY, RX, **kw)


def _median_error_deg(sim, cal, t0, t1, algo="music"):
    est = make_estimator(algo, ARRAY)
    frames, truth = robot_frames(sim, t0, t1)
    err = [wrap_angle(est.estimate(preprocess(f, cal)).aoa_rad - fold_to_front(t)) for f, t in zip(frames, truth)]
    return float(np.rad2deg(np.median(np.abs(err))))


def _relative_error_deg(sim, cal, freqs):
    f = sim.true_offsets("robot").factor(freqs)
    truth = np.conj(f * np.conj(f[:, :1]))                      # the ideal correction, chain 0 as reference
    return np.rad2deg(np.abs(np.angle(cal.correction * np.conj(truth))))


@pytest.fixture(scope="module")
def sim():
    return calibration_scene(seed=3)


def test_calibration_recovers_chain_offsets_and_fixes_bearings(sim):
    cal, report = _calibrate(sim, 0.0, 20.0)
    freqs = preprocess(sim.frames("robot", 0.0, 0.1)[0]).freqs_hz
    assert np.median(_relative_error_deg(sim, cal, freqs)) < 1.5
    assert report.loss_closed_form < 0.05
    assert _median_error_deg(sim, None, 60.0, 66.0) > 10.0          # uncalibrated: badly wrong
    assert _median_error_deg(sim, cal, 60.0, 66.0) <= 3.0           # held-out positions


def test_router_reset_then_recalibration(sim):
    cal, _ = _calibrate(sim, 0.0, 15.0)
    sim.reset("robot")
    assert _median_error_deg(sim, cal, 70.0, 75.0, "fft") > 5.0     # stale calibration no longer fits
    cal2, _ = _calibrate(sim, 80.0, 95.0)
    assert _median_error_deg(sim, cal2, 100.0, 105.0, "fft") <= 3.0


def test_lm_reaches_the_closed_form_optimum():
    rng = np.random.default_rng(1)
    u0 = np.exp(1j * rng.uniform(-np.pi, np.pi, 40)) * (1 + 0.1 * rng.standard_normal(40))
    u0 /= np.linalg.norm(u0)
    phi_cf = closed_form(u0)
    phi_lm, _, _ = levenberg_marquardt(u0, np.zeros(40))
    assert loss(phi_cf, u0) <= loss(phi_lm, u0) + 1e-9
    assert loss(phi_lm, u0) < loss(np.ones(40), u0)


def test_files_round_trip_and_validation(sim, tmp_path):
    cal, _ = _calibrate(sim, 0.0, 5.0)
    path = save_calibration(cal, tmp_path)
    back = load_calibration(path, expect_key=cal.key)
    assert np.allclose(back.correction, cal.correction) and back.key == cal.key
    assert back.array is not None and back.array.n_antennas == 4
    with pytest.raises(CalibrationFileError, match="expected"):
        load_calibration(path, expect_key=(RX, 42, 80))
    raw = bytearray(path.read_bytes())
    raw[-200] ^= 0xFF
    bad = tmp_path / "bad.wcal.npz"
    bad.write_bytes(bytes(raw))
    with pytest.raises(CalibrationFileError):
        load_calibration(bad)
    (tmp_path / "junk.wcal.npz").write_text("hello")
    with pytest.raises(CalibrationFileError, match="junk"):
        load_calibration(tmp_path / "junk.wcal.npz")
    store = CalibrationStore([cal])
    assert store.resolve(RX, cal.chan, 80) is cal
    assert store.resolve(RX, cal.chan, 40) is None and (RX, cal.chan, 40) in store.missing


def test_calibration_for_wrong_key_is_rejected(sim):
    cal, _ = _calibrate(sim, 0.0, 3.0)
    frame = sim.frames("robot", 10.0, 10.2)[0]
    frame.rx_id = "127.0.0.9"
    with pytest.raises(CalibrationMismatch):
        preprocess(frame, cal)
