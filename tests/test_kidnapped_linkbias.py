"""Per-link bias calibration of the kidnapped localizer (kidnapped.linkbias, issue #15 item 2)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kidnapped.config import LocalizerConfig
from kidnapped.linkbias import LinkBiasCalibrator, calibrate_bearings
from kidnapped.snapshot import BearingArrays, snapshot_batch
from kidnapped.synthetic import make_run
from wiros.errors import ParameterError


def _biased(b: BearingArrays, ap: int, bias_deg: float) -> BearingArrays:
    return BearingArrays(b.t, b.ap_index, np.where(b.ap_index == ap, b.aoa_rad + math.radians(bias_deg), b.aoa_rad),
                         b.sigma_rad)


def test_recovers_a_constant_link_bias():
    """One AP off by 8 deg for the whole run (heavy-tailed, otherwise unbiased errors): after the run the calibrator
    holds about +8 deg for that AP and about 0 for the others."""
    r = make_run(0, t_kidnap_s=1e9)
    b = _biased(r.bearings, 1, 8.0)
    cal = LinkBiasCalibrator(r.aps, LocalizerConfig())
    cal.add(b.t, b.ap_index, b.aoa_rad, b.sigma_rad)
    assert cal.advance(float(b.t[-1]))
    est = np.degrees(cal.bias_rad)
    assert abs(est[1] - 8.0) < 2.5, est
    assert np.all(np.abs(np.delete(est, 1)) < 2.5), est
    assert np.all(cal.bias_sigma_rad > 0) and np.all(np.degrees(cal.bias_sigma_rad) < 6.0)


def test_correction_is_causal_and_off_switch():
    r = make_run(1, t_kidnap_s=1e9)
    b = _biased(r.bearings, 0, 8.0)
    cfg = LocalizerConfig()
    out = calibrate_bearings(r.aps, b, cfg)
    # nothing is corrected before the first update with enough epochs
    early = b.t < b.t[0] + cfg.link_bias_min_epochs * cfg.link_bias_epoch_s
    np.testing.assert_array_equal(out.aoa_rad[early], b.aoa_rad[early])
    assert np.abs(out.aoa_rad - b.aoa_rad).max() > math.radians(3.0)
    # the corrections of the first 60 s do not depend on the bearings after them
    cut = b.t < 60.0
    head = calibrate_bearings(r.aps, BearingArrays(b.t[cut], b.ap_index[cut], b.aoa_rad[cut], b.sigma_rad[cut]), cfg)
    np.testing.assert_allclose(head.aoa_rad, out.aoa_rad[cut])
    assert calibrate_bearings(r.aps, b, LocalizerConfig(link_bias="none")) is b
    with pytest.raises(ParameterError):
        LocalizerConfig(link_bias="constant")
    assert LocalizerConfig().for_mode("track").link_bias == LocalizerConfig().track_link_bias


def _snapshot_median(r, b: BearingArrays, cfg: LocalizerConfig) -> float:
    ep = np.arange(2.0, 120.0, 0.5)
    s = snapshot_batch(r.aps, b, ep, cfg)
    ok = np.isfinite(s.xy[:, 0])
    return float(np.median(np.linalg.norm(s.xy[ok] - r.truth_xy(ep[ok]), axis=1)))


def test_real_error_model_snapshot_gains_from_the_calibration():
    """The real-error model's worst development seeds (links off by up to 13 deg): the calibrated snapshot is better
    than the uncalibrated one (measured 0.86 -> 0.82 m, 1.03 -> 0.85 m)."""
    cfg = LocalizerConfig()
    for seed in (3, 4):
        r = make_run(seed, errors="wiros_real", t_kidnap_s=1e9)
        raw = _snapshot_median(r, r.bearings, cfg)
        cal = _snapshot_median(r, calibrate_bearings(r.aps, r.bearings, cfg), cfg)
        assert cal <= raw - 0.03, (seed, raw, cal)
        assert cal <= 0.9, (seed, cal)


def test_online_snapshot_calibrates_like_the_batch_path():
    """The node's streaming localizer (kidnapped.online) applies the same calibration in snapshot mode: with one AP
    8 deg off, its fixes after the first minute are better calibrated than not, and track mode (track_link_bias
    none) builds no calibrator."""
    from kidnapped.online import OnlineLocalizer

    r = make_run(2, t_kidnap_s=1e9)
    b = _biased(r.bearings, 2, 8.0)

    def late_median(cfg: LocalizerConfig) -> float:
        loc = OnlineLocalizer(r.aps, "snapshot", cfg)
        out = []
        for t, a, z, s in zip(b.t, b.ap_index, b.aoa_rad, b.sigma_rad):
            loc.add_index(float(t), int(a), float(z), float(s))
            out += loc.advance()
        t = np.array([o.t for o in out])
        xy = np.array([o.xy for o in out])
        late = t > 60.0
        return float(np.median(np.linalg.norm(xy[late] - r.truth_xy(t[late]), axis=1)))

    raw, cal = late_median(LocalizerConfig(link_bias="none")), late_median(LocalizerConfig())
    assert cal < raw - 0.03, (raw, cal)
    assert OnlineLocalizer(r.aps, "track", LocalizerConfig()).link_bias is None


def test_epoch_summary_of_bearings_across_the_branch_cut():
    """An AP whose bearings straddle +-pi (behind a square array) gets the circular median, not ~0."""
    r = make_run(0, t_kidnap_s=1e9)
    cal = LinkBiasCalibrator(r.aps, LocalizerConfig())
    z = np.array([math.pi - 0.02, -math.pi + 0.01, math.pi - 0.01])
    cal.add(np.array([0.1, 0.2, 0.3]), np.zeros(3, int), z, np.full(3, 0.1))
    cal.add(np.array([0.1, 0.2, 0.3]) + 0.001, np.full(3, 1), np.zeros(3), np.full(3, 0.1))
    cal.add(np.array([0.1, 0.2, 0.3]) + 0.002, np.full(3, 2), np.zeros(3), np.full(3, 0.1))
    cal.advance(2.0)
    assert abs(abs(cal._aoa[0][0]) - (math.pi - 0.01)) < 1e-9, cal._aoa[0]
