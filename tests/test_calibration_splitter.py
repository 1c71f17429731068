"""Splitter (cabled, static) calibration: an equal-length splitter feeds one signal to all chains; per-chain phase
offsets and cable delays are recovered, a bad tap is down-weighted, the correction fixes over-the-air bearings."""

from __future__ import annotations

import numpy as np
import pytest

from wiros.arrays import rtac86u_ula
from wiros.bearing import make_estimator
from wiros.bearing.calibration import calibrate_splitter
from wiros.bearing.errors import CalibrationError
from wiros.bearing.preprocess import Prepared, apply_calibration, remove_sto, subcarrier_plan
from wiros.convention import fold_to_front, steering_vector, wrap_angle
from wiros.csi.channels import channel_frequency_hz

ARRAY = rtac86u_ula()
CHAN = 42
PHASE_RAD = np.array([0.0, 1.9, -2.4, 0.7])          # true per-chain offsets (chain 0 = reference)
DELAY_S = np.array([0.0, 0.35e-9, -0.2e-9, 0.6e-9])  # true cable-delay differences


def _hardware(freqs_bb: np.ndarray) -> np.ndarray:
    return np.exp(1j * PHASE_RAD[None, :] - 2j * np.pi * np.outer(freqs_bb, DELAY_S))     # (K, M)


def _packets(n: int, seed: int, aoa_rad: float | None = None, snr_db: float = 25.0) -> list[Prepared]:
    """Splitter frames (aoa None: identical signal on every chain) or over-the-air LoS frames at aoa_rad; each with a
    random common phase, delay (CFO/STO residue) and gain, through the same chain hardware."""
    rng = np.random.default_rng(seed)
    plan = subcarrier_plan(80)
    bb = plan.baseband_hz
    freqs = channel_frequency_hz(CHAN) + bb
    hw = _hardware(bb)
    geo = np.ones_like(hw) if aoa_rad is None else steering_vector(ARRAY.positions_m, aoa_rad, freqs)
    out = []
    for i in range(n):
        common = rng.uniform(0.5, 2) * np.exp(1j * rng.uniform(-np.pi, np.pi)
                                              - 2j * np.pi * bb * rng.uniform(-3e-9, 3e-9))
        h = common[:, None] * geo * hw
        s = 10 ** (-snr_db / 20) * np.sqrt(np.mean(np.abs(h) ** 2))
        h = h + s * (rng.standard_normal(h.shape) + 1j * rng.standard_normal(h.shape)) / np.sqrt(2)
        h, _ = remove_sto(h[:, :, None], plan.k)                       # as preprocess() does
        out.append(Prepared(h, np.arange(4), np.arange(1), CHAN, 80, freqs, bb, t=0.02 * i))
    return out


def _relative_error_deg(cal) -> np.ndarray:
    truth = np.conj(_hardware(subcarrier_plan(80).baseband_hz))          # ideal correction, chain 0 reference
    return np.rad2deg(np.abs(np.angle(cal.correction * np.conj(truth))))


@pytest.mark.parametrize("model", ["per_subcarrier", "linear"])
def test_splitter_recovers_phase_and_delay(model):
    cal, report = calibrate_splitter(_packets(60, seed=1), ARRAY, rx_id="127.0.1.1", model=model)
    assert cal.key == ("127.0.1.1", CHAN, 80) and cal.method.startswith("splitter/")
    err = _relative_error_deg(cal)
    assert np.median(err) < 0.5 and np.max(err) < (3.0 if model == "per_subcarrier" else 1.0)
    assert np.allclose(np.abs(cal.correction), 1.0)
    np.testing.assert_allclose(wrap_angle(report.chain_phase_rad - PHASE_RAD)[1:], 0, atol=np.deg2rad(1.0))
    np.testing.assert_allclose(report.chain_delay_s[1:] - DELAY_S[1:], 0, atol=0.05e-9)


def test_splitter_downweights_a_corrupted_minority():
    packets = _packets(60, seed=2)
    rng = np.random.default_rng(5)
    for p in packets[:8]:                              # e.g. frames from another transmitter leaking in
        p.csi = p.csi * np.exp(1j * rng.uniform(-np.pi, np.pi, (1, 4, 1)))
    cal, report = calibrate_splitter(packets, ARRAY)
    assert np.median(_relative_error_deg(cal)) < 1.0
    assert report.downweighted_fraction >= 0.1


def test_splitter_correction_fixes_over_the_air_bearings():
    cal, _ = calibrate_splitter(_packets(40, seed=3), ARRAY, model="linear")
    est = make_estimator("full_svd", ARRAY)
    for aoa_deg in (-50.0, -10.0, 25.0, 60.0):
        aoa = np.deg2rad(aoa_deg)
        air = _packets(5, seed=int(aoa_deg) + 200, aoa_rad=aoa)
        raw = [est.estimate(p, with_profile=False).aoa_rad for p in air]
        fixed = [est.estimate(apply_calibration(p, cal), with_profile=False).aoa_rad for p in air]
        assert np.max(np.abs(np.rad2deg(wrap_angle(np.array(fixed) - fold_to_front(aoa))))) < 1.0
        assert np.median(np.abs(np.rad2deg(wrap_angle(np.array(raw) - fold_to_front(aoa))))) > 5.0


def test_splitter_needs_frames():
    with pytest.raises(CalibrationError):
        calibrate_splitter([], ARRAY)
