"""IoT mapping on the simulator's `iot` scene geometry (3 devices in a 10 x 5 m room) with bearing errors at the
real data's level: the heavy-tailed model (~7° median, independent) and the real-error model fitted to the WiROS
recording (per-link bias, heavy tail, correlation over metres of travel; issue #15).

The CSI -> bearing pipeline of the simulator is not used here: the robot path and device bearings are generated from
the scene's geometry (wiros/sim/scenes/iot.yaml) plus an error model, by :mod:`iot_mapping.synthetic`.
"""

from __future__ import annotations

import csv
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from iot_mapping.mapper import MapperConfig, map_devices
from iot_mapping.synthetic import FAR_MAC, make_run, write_run
from wiros.cli import main as wiros_main
from wiros.errors import ParameterError

SCENE = Path(__file__).resolve().parents[1] / "wiros" / "sim" / "scenes" / "iot.yaml"
CHI2_2DOF_2SIGMA = 6.18            # truth inside the reported 2-sigma ellipse (95.45 %)


def _scenario(tmp_path, seed=0):
    """The heavy-tailed run of ``seed`` written as bearings/poses/truth CSVs; (robot_id, devices, median |err| deg)."""
    run = make_run(seed)
    write_run(run, tmp_path)
    return run.robot_id, run.devices, run.median_abs_error_deg


def _scores(run, devices) -> tuple[list[float], list[float]]:
    """Per room device: position error (inf when unresolved) and Mahalanobis² under the reported covariance."""
    by_mac = {d.mac: d for d in devices}
    errors, nees = [], []
    for mac, xy in run.devices.items():
        d = by_mac[mac]
        if d.status != "ok":
            errors.append(math.inf)
            nees.append(math.inf)
            continue
        e = np.array([d.x, d.y]) - xy
        errors.append(float(np.linalg.norm(e)))
        nees.append(float(e @ np.linalg.solve(d.cov, e)))
    return errors, nees


@pytest.mark.parametrize("seed", [0, 1])
def test_iot_map_median_error_and_unresolved(tmp_path, seed):
    robot_id, devices, median_err_deg = _scenario(tmp_path, seed)
    assert 6.0 <= median_err_deg <= 8.5                      # the real data's error level
    rc = wiros_main(["iot-map", "--poses", str(tmp_path / "poses.csv"), "--bearings", str(tmp_path / "bearings.csv"),
                     "--robot-id", robot_id, "--out", str(tmp_path / "devices.csv"),
                     "--report", str(tmp_path / "report.html"), "--truth", str(tmp_path / "truth.csv"),
                     "--scene", str(SCENE)])
    assert rc == 0
    with open(tmp_path / "devices.csv", newline="") as fh:
        rows = {r["mac"]: r for r in csv.DictReader(fh)}
    assert set(rows) == set(devices) | {FAR_MAC}
    assert rows[FAR_MAC]["status"] == "unresolved" and rows[FAR_MAC]["x"] == ""
    errors = []
    for mac, xy in devices.items():
        assert rows[mac]["status"] == "ok"
        est = np.array([float(rows[mac]["x"]), float(rows[mac]["y"])])
        errors.append(np.linalg.norm(est - xy))
        assert 0 < float(rows[mac]["sigma_x"]) < 1.0
    assert np.median(errors) <= 0.5
    html = (tmp_path / "report.html").read_text()
    assert "data:image/png;base64," in html and FAR_MAC in html


def test_bad_poses_file_is_a_typed_error(tmp_path):
    (tmp_path / "poses.csv").write_text("t,x,y\n0,1,2\n")
    (tmp_path / "b.csv").write_text("t,rx_id,txmac,chan,bw,rssi,aoa_deg,aod_deg,sigma_deg\n")
    rc = wiros_main(["iot-map", "--poses", str(tmp_path / "poses.csv"), "--bearings", str(tmp_path / "b.csv"),
                     "--robot-id", "r", "--out", str(tmp_path / "d.csv")])
    assert rc == 2


def test_synthetic_heavy_tailed_run_keeps_the_original_draws():
    # the values the test's own generator gave before it moved to iot_mapping.synthetic
    assert make_run(0).median_abs_error_deg == pytest.approx(7.207582744510889, abs=1e-12)
    assert make_run(1).median_abs_error_deg == pytest.approx(6.910386841663036, abs=1e-12)
    run = make_run(0, far_device=False)
    assert run.far_mac is None and {b.txmac for b in run.bearings} == set(run.devices)


def test_real_errors_every_device_within_1m_with_honest_covariance():
    """Issue #15 on the real-error model, seeds 0-9: median <= 0.3 m and every device within 1 m on every seed; the
    truth inside the reported 2-sigma ellipse for 80-98 % of the devices (today's code: 23 %, its covariances count
    correlated bearings as independent); the far device without parallax stays unresolved."""
    nees_all = []
    for seed in range(10):
        run = make_run(seed, "wiros_real")
        devices = map_devices(run.poses, run.bearings, run.robot_id, MapperConfig())
        errors, nees = _scores(run, devices)
        assert np.median(errors) <= 0.3, (seed, errors)
        assert max(errors) <= 1.0, (seed, errors)
        assert {d.mac: d.status for d in devices}[FAR_MAC] == "unresolved", seed
        nees_all += nees
    nees_all = np.array(nees_all)
    coverage = float(np.mean(nees_all <= CHI2_2DOF_2SIGMA))
    assert 0.80 <= coverage <= 0.98, (coverage, nees_all.round(2))
    assert 1.0 <= float(np.mean(nees_all)) <= 4.0, nees_all.round(2)       # NEES within 2x of its expectation 2


@pytest.mark.parametrize("offset_deg", [8.0, -8.0])
def test_biased_link_does_not_pull_its_fix(offset_deg):
    """One device's bearings offset by 8° for the whole run (beside the model's own per-link biases): its fix stays
    within 1 m (today's code: up to 1.76 m) and is still trusted."""
    for seed in range(5):
        run = make_run(seed, "wiros_real", far_device=False)
        for mac, xy in run.devices.items():
            shifted = [replace(b, aoa_rad=b.aoa_rad + math.radians(offset_deg)) if b.txmac == mac else b
                       for b in run.bearings]
            d = {d.mac: d for d in map_devices(run.poses, shifted, run.robot_id, MapperConfig())}[mac]
            assert d.status == "ok", (seed, mac)
            assert math.hypot(d.x - xy[0], d.y - xy[1]) <= 1.0, (seed, mac, d.x, d.y)


def test_heavy_tailed_covariance_is_not_overconfident():
    """The independent heavy-tailed model: still a few centimetres, and the covariance no longer too small
    (today's code: 53 % inside the 2-sigma ellipse; the bearings' reported 7° is below their real spread)."""
    nees_all, errors_all = [], []
    for seed in range(10):
        run = make_run(seed)
        errors, nees = _scores(run, map_devices(run.poses, run.bearings, run.robot_id, MapperConfig()))
        errors_all += errors
        nees_all += nees
    assert np.median(errors_all) <= 0.1 and max(errors_all) <= 0.3
    assert np.mean(np.array(nees_all) <= CHI2_2DOF_2SIGMA) >= 0.9


def test_bearings_that_locate_nothing_leave_the_device_unresolved():
    # uniformly random bearings (an uncalibrated array): the learnt scatter is far above max_bearing_sigma_deg
    run = make_run(0, far_device=False)
    rng = np.random.default_rng(3)
    noise = [replace(b, aoa_rad=float(rng.uniform(-math.pi, math.pi))) for b in run.bearings]
    assert all(d.status == "unresolved" for d in map_devices(run.poses, noise, run.robot_id, MapperConfig()))


def test_exp_kernel_form_matches_the_dense_sum():
    from iot_mapping.mapper import exp_kernel_form

    rng = np.random.default_rng(1)
    d = np.sort(rng.uniform(0.0, 200.0, 400))
    d[50:60] = d[50]                                     # a robot standing still
    v = rng.normal(size=(400, 3))
    for length in (0.05, 3.0, 500.0):
        dense = v.T @ np.exp(-np.abs(d[:, None] - d[None, :]) / length) @ v
        assert np.allclose(exp_kernel_form(v, d, length), dense, rtol=1e-9, atol=1e-8)
    assert np.allclose(exp_kernel_form(v, d, 0.0), v.T @ v)


@pytest.mark.parametrize("bad", [{"robust": "l2"}, {"link_bias_sigma_deg": -1.0}, {"error_corr_fraction": 1.5},
                                 {"error_corr_length_m": float("nan")}, {"pose_sigma_m": -0.1}])
def test_bad_mapper_parameters_are_typed_errors(bad):
    with pytest.raises(ParameterError):
        MapperConfig.from_dict(bad)
