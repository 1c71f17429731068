"""The bearing-level error model (wiros.sim.bearing_errors): sampler statistics, determinism, validation, the
``wiros sim --bearing-errors`` output, and (when the shared data is present) reproduction of the real recording."""

import math
from pathlib import Path

import numpy as np
import pytest

from conftest import data_file
from wiros.bearing.io import read_bearings_csv
from wiros.cli import main
from wiros.errors import InputFileError, ParameterError
from wiros.sim.bearing_errors import BearingErrorModel, ou_unit
from wiros.sim.error_model_fit import replay
from wiros.sim.wiros_recording import acf_length_m, autocorrelation, error_statistics, load_wiros_recording


def _gaussian(**kw) -> BearingErrorModel:
    base = dict(bias_mean_deg=0.0, bias_std_deg=0.0, scale_log_std=0.0, slow_scale_deg=0.0, slow_dof=math.inf,
                slow_corr_length_m=1.0, fast_scale_deg=0.0, fast_dof=math.inf, fast_corr_length_m=0.0,
                mirror_max_prob=0.0, grid_points=0)
    return BearingErrorModel(**{**base, **kw})


def test_bias_spread_matches_parameter():
    model = _gaussian(bias_mean_deg=2.0, bias_std_deg=6.0, fast_scale_deg=1.0)
    rng = np.random.default_rng(1)
    d = np.linspace(0, 10, 200)
    medians = [np.median(np.rad2deg(model.sample(rng, d, np.zeros_like(d), linear=False))) for _ in range(600)]
    assert np.mean(medians) == pytest.approx(2.0, abs=0.7)
    assert np.std(medians) == pytest.approx(6.0, rel=0.1)


@pytest.mark.parametrize("length_m", [0.3, 2.0])
def test_correlation_length_matches_parameter(length_m):
    model = _gaussian(slow_scale_deg=5.0, slow_corr_length_m=length_m)
    rng = np.random.default_rng(2)
    d = np.arange(0, 150, 0.05)                        # the 5 cm grid of the autocorrelation estimate
    acfs = [autocorrelation(np.rad2deg(model.sample(rng, d, np.zeros_like(d), linear=False)), 200)
            for _ in range(40)]
    assert acf_length_m(np.mean(acfs, axis=0)) == pytest.approx(length_m, rel=0.15)


def test_ou_matches_recursion_on_irregular_steps():
    rng = np.random.default_rng(3)
    d = np.cumsum(rng.random(500) * 0.4)
    eps = rng.standard_normal(500)
    x = ou_unit(eps, d, 0.3)
    ref = np.empty(500)
    ref[0] = eps[0]
    for n in range(1, 500):
        a = math.exp(-(d[n] - d[n - 1]) / 0.3)
        ref[n] = a * ref[n - 1] + math.sqrt(1 - a * a) * eps[n]
    assert np.allclose(x, ref, atol=1e-10)


def test_tail_ratio_matches_student_t():
    dof, scale = 3.0, 4.0
    model = _gaussian(fast_scale_deg=scale, fast_dof=dof)
    rng = np.random.default_rng(4)
    d = np.arange(20000) * 0.01
    e = np.abs(np.concatenate([np.rad2deg(model.sample(rng, d, np.zeros_like(d), linear=False))
                               for _ in range(20)]))
    from scipy.stats import t as student_t
    expected = student_t.ppf(0.95, dof) / student_t.ppf(0.75, dof)       # p90 / median of |t|
    assert np.percentile(e, 90) / np.median(e) == pytest.approx(expected, rel=0.05)
    assert np.median(e) == pytest.approx(scale * student_t.ppf(0.75, dof), rel=0.05)


def test_mirror_and_fold_for_linear_arrays():
    model = _gaussian(mirror_max_prob=0.5, mirror_mid_deg=60.0, mirror_width_deg=0.01, mirror_corr_length_m=0.0,
                      fast_scale_deg=0.5)
    rng = np.random.default_rng(5)
    d = np.arange(4000) * 0.05
    meas = np.rad2deg(model.measure(rng, d, np.full(4000, math.radians(75.0)), linear=True))
    assert np.mean(np.abs(meas + 75.0) < 5) == pytest.approx(0.5, abs=0.05)
    assert np.all(np.abs(meas) <= 90.0)
    behind = np.rad2deg(model.measure(rng, d, np.full(4000, math.radians(150.0)), linear=True))
    assert np.median(behind) == pytest.approx(30.0, abs=1.0)                 # 150° reads as its front mirror 30°
    grid = _gaussian(grid_points=360, fast_scale_deg=3.0)
    g = np.rad2deg(grid.measure(rng, d, np.zeros(4000), linear=True))
    steps = (g + 90.0) / (180.0 / 359)
    assert np.allclose(steps, np.round(steps), atol=1e-6)


def test_deterministic_per_seed():
    model = BearingErrorModel.wiros_real()
    d = np.linspace(0, 30, 500)
    th = np.linspace(-1.2, 1.2, 500)
    a = model.sample(np.random.default_rng(7), d, th, linear=True)
    b = model.sample(np.random.default_rng(7), d, th, linear=True)
    c = model.sample(np.random.default_rng(8), d, th, linear=True)
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("bad", [dict(bias_std_deg=-1.0), dict(slow_corr_length_m=-0.1), dict(fast_dof=0.0),
                                 dict(mirror_max_prob=1.5), dict(mirror_width_deg=0.0), dict(grid_points=1),
                                 dict(slow_scale_deg=float("nan")), dict(bias_mean_deg=float("inf")),
                                 dict(grid_points=2.5), dict(fast_scale_deg="3")])
def test_bad_parameters_raise(bad):
    with pytest.raises(ParameterError):
        BearingErrorModel(**bad)


def test_bad_inputs_raise(tmp_path):
    model = BearingErrorModel.wiros_real()
    rng = np.random.default_rng(0)
    with pytest.raises(ParameterError):
        model.sample(rng, np.array([0.0, 1.0, 0.5]), np.zeros(3), linear=True)      # distance goes backwards
    with pytest.raises(ParameterError):
        model.sample(rng, np.zeros(3), np.zeros(4), linear=True)
    with pytest.raises(ParameterError):
        BearingErrorModel.from_dict({"bias_std": 3.0})
    with pytest.raises(InputFileError):
        BearingErrorModel.from_yaml(tmp_path / "missing.yaml")


def test_yaml_round_trip(tmp_path):
    model = BearingErrorModel.wiros_real()
    model.to_yaml(tmp_path / "m.yaml")
    assert BearingErrorModel.from_yaml(tmp_path / "m.yaml") == model
    assert BearingErrorModel.resolve(tmp_path / "m.yaml") == model == BearingErrorModel.resolve("wiros_real")
    inf_model = _gaussian(fast_scale_deg=1.0)
    inf_model.to_yaml(tmp_path / "g.yaml")
    assert BearingErrorModel.from_yaml(tmp_path / "g.yaml") == inf_model


def test_sim_cli_writes_model_bearings(tmp_path):
    out = tmp_path / "k"
    assert main(["sim", "kidnapped", "--out", str(out), "--duration", "3", "--seed", "1", "--no-progress",
                 "--bearing-errors", "wiros_real"]) == 0
    truths = sorted(out.glob("truth_*.csv"))
    assert truths
    sigma_deg = BearingErrorModel.wiros_real().sigma_deg("robust")
    for truth_path in truths:
        rx_id = truth_path.stem[len("truth_"):]
        truth = np.atleast_1d(np.genfromtxt(truth_path, delimiter=",", names=True, dtype=None, encoding=None))
        bearings = read_bearings_csv(out / f"bearings_model_{rx_id}.csv")
        assert len(bearings) == truth.size > 0
        assert {b.rx_id for b in bearings} == {rx_id}
        assert [b.seq for b in bearings] == [int(s) for s in truth["seq"]]
        assert np.allclose([b.t for b in bearings], truth["t"], atol=1e-6)
        assert all(b.sigma_aoa_deg == pytest.approx(sigma_deg, abs=1e-5) for b in bearings)
        err = np.rad2deg(np.angle(np.exp(1j * (np.array([b.aoa_rad for b in bearings]) - truth["aoa_rad"]))))
        assert 0 < np.median(np.abs(err)) < 60
    again = tmp_path / "k2"
    assert main(["sim", "kidnapped", "--out", str(again), "--duration", "3", "--seed", "1", "--no-progress",
                 "--bearing-errors", "wiros_real"]) == 0
    for p in out.glob("bearings_model_*.csv"):
        assert p.read_bytes() == (again / p.name).read_bytes()


def test_wiros_real_reproduces_recording():
    data_file("wiros_forward_localization/gnd/gnd_149.npz")
    data_file("wiros_forward_localization/pred/149-synced_aoa.npz")
    rec = load_wiros_recording(Path(data_file("wiros_forward_localization/gnd/gnd_149.npz")).parents[1])
    real = error_statistics(rec.true_rad, rec.pred_rad, rec.distance_m)
    model = BearingErrorModel.wiros_real()
    sims = [error_statistics(rec.true_rad, replay(model, rec, seed), rec.distance_m) for seed in range(16)]
    for key in ("median_deg", "p90_deg"):
        assert np.mean([s[key] for s in sims]) == pytest.approx(real[key], rel=0.2), key
    ratio = np.mean([s["acf_len_m"] for s in sims]) / real["acf_len_m"]
    assert 1 / 1.5 <= ratio <= 1.5
