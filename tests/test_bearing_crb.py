"""Line of sight without reflections: the best estimators reach the Cramér–Rao bound of wiros.sim.crb (RMSE over
Monte-Carlo packets within 1.5x of sqrt(CRB)), and their per-bearing sigma is the CRB there (calibrated, not a
constant)."""

from __future__ import annotations

import numpy as np
import pytest

from wiros.arrays import rtac86u_ula
from wiros.bearing import make_estimator
from wiros.bearing.pipeline import DEFAULT_ALGORITHM
from wiros.bearing.preprocess import Prepared, subcarrier_plan
from wiros.convention import steering_vector, wrap_angle
from wiros.csi.channels import channel_frequency_hz
from wiros.sim.crb import aoa_crb_rad2

ARRAY = rtac86u_ula()
CHAN = 155
SNR_DB = 0.0                      # per antenna and subcarrier: "moderate" (the array/band gain is ~30 dB)
N_PACKETS = 200


def _los_packets(aoa_rad: float, snr_db: float, n: int, seed: int) -> list[Prepared]:
    """Single-path CSI: random per-packet gain/phase and delay (as after STO removal), white noise at snr_db."""
    rng = np.random.default_rng(seed)
    plan = subcarrier_plan(80)
    freqs = channel_frequency_hz(CHAN) + plan.baseband_hz
    a = steering_vector(ARRAY.positions_m, aoa_rad, freqs)               # (K, M)
    sigma = 10 ** (-snr_db / 20)
    out = []
    for i in range(n):
        tau = rng.uniform(-5e-9, 5e-9)
        beta = np.exp(1j * rng.uniform(-np.pi, np.pi)) * np.exp(-2j * np.pi * plan.baseband_hz * tau)
        h = beta[:, None] * a
        noise = sigma * (rng.standard_normal(h.shape) + 1j * rng.standard_normal(h.shape)) / np.sqrt(2)
        out.append(Prepared((h + noise)[:, :, None], np.arange(4), np.arange(1), CHAN, 80, freqs,
                            plan.baseband_hz, t=0.05 * i, calibrated=True))
    return out


@pytest.mark.parametrize("aoa_deg", [-40.0, 10.0, 35.0])
@pytest.mark.parametrize("algo", sorted({DEFAULT_ALGORITHM, "aoa_only"}))
def test_rmse_within_1p5_of_crb(algo, aoa_deg):
    aoa = np.deg2rad(aoa_deg)
    packets = _los_packets(aoa, SNR_DB, N_PACKETS, seed=int(aoa_deg) + 100)
    est = make_estimator(algo, ARRAY)
    out = [est.estimate(p, with_profile=False) for p in packets]
    err = wrap_angle(np.array([e.aoa_rad for e in out]) - aoa)
    rmse = float(np.sqrt(np.mean(err ** 2)))
    bound = float(np.sqrt(aoa_crb_rad2(ARRAY, aoa, packets[0].freqs_hz, SNR_DB, 1)))
    assert bound > np.deg2rad(0.05)                                    # the test is not trivially loose
    assert rmse <= 1.5 * bound, f"{algo}: rmse {np.rad2deg(rmse):.3f} deg vs CRB {np.rad2deg(bound):.3f} deg"
    assert abs(float(np.mean(err))) < 0.5 * bound                      # no bias beyond noise
    sig = np.array([e.sigma_aoa_rad for e in out])
    assert 0.6 * bound < np.median(sig) < 1.6 * bound                  # sigma = the CRB in clean line of sight
    z = err / sig
    assert 0.6 < float(np.std(z)) < 1.5


def test_error_scales_with_snr_like_the_bound():
    """10 dB more SNR: the bound drops by sqrt(10); so does the measured RMSE (not a fixed grid/bias floor)."""
    est = make_estimator(DEFAULT_ALGORITHM, ARRAY)
    aoa = np.deg2rad(20.0)
    rmse = []
    for snr in (-5.0, 5.0):
        packets = _los_packets(aoa, snr, 150, seed=7)
        err = wrap_angle(np.array([est.estimate(p, with_profile=False).aoa_rad for p in packets]) - aoa)
        rmse.append(float(np.sqrt(np.mean(err ** 2))))
    assert 2.0 < rmse[0] / rmse[1] < 5.0
