"""`wiros calibrate` and `wiros bearings` end to end on `wiros sim calibration` output, with held-out evaluation:
calibrate on the first part of the drive, estimate bearings on the rest and compare with the truth CSV."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import yaml

from wiros.bearing import read_bearings_csv
from wiros.bearing.calibration import load_calibration
from wiros.cli import main
from wiros.convention import fold_to_front, wrap_angle

DURATION_S = 24.0
CAL_END_S = 12.0


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    out = tmp_path_factory.mktemp("simcal")
    assert main(["sim", "calibration", "--duration", str(DURATION_S), "--out", str(out), "--no-progress"]) == 0
    radios = yaml.safe_load((out / "truth.yaml").read_text())["radios"]
    beacon = [r for r in radios if r["id"] == "beacon"][0]
    cap = yaml.safe_load((out / "captures.yaml").read_text())["captures"][0]
    return out, beacon, cap


def _truth(path):
    with open(path) as fh:
        rows = list(csv.DictReader(fh))
    return np.array([float(r["t"]) for r in rows]), np.array([float(r["aoa_rad"]) for r in rows])


def _held_out_errors_deg(out, bearings_csv):
    t_true, aoa_true = _truth(next(out.glob("truth_*.csv")))
    bearings = read_bearings_csv(bearings_csv)
    assert bearings, "no bearings written"
    t = np.array([b.t for b in bearings])
    assert t.min() >= CAL_END_S                                        # only the held-out part was estimated
    idx = np.clip(np.searchsorted(t_true, t), 0, t_true.size - 1)
    assert np.all(np.abs(t_true[idx] - t) < 1e-3)                      # matched to the truth rows
    err = wrap_angle(np.array([b.aoa_rad for b in bearings]) - fold_to_front(aoa_true[idx]))
    return np.rad2deg(np.abs(err)), bearings


def test_calibrate_then_bearings_on_held_out_part(drive, tmp_path, capsys):
    out, beacon, cap = drive
    x, y = beacon["position"]
    cal_path = tmp_path / "cal.wcal.npz"
    rc = main(["calibrate", str(out / "capture.pcap"), "--poses", str(out / "poses.csv"), "--tx", str(x), str(y),
               "--array", str(out / "array_robot.yaml"), "--end-s", str(CAL_END_S), "--out", str(cal_path)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "deg ->" in printed
    cal = load_calibration(cal_path)
    assert cal.key == (cap["rx_id"], cap["centre_channel"], cap["bw_mhz"])
    assert cal.stats["n_frames"] > 100
    assert (tmp_path / "cal_error.png").is_file()

    calibrated = tmp_path / "calibrated.csv"
    assert main(["bearings", str(out / "capture.pcap"), "--array", str(out / "array_robot.yaml"),
                 "--calibration", str(cal_path), "--start-s", str(CAL_END_S), "--out", str(calibrated)]) == 0
    raw = tmp_path / "raw.csv"
    assert main(["bearings", str(out / "capture.pcap"), "--array", str(out / "array_robot.yaml"),
                 "--start-s", str(CAL_END_S), "--out", str(raw)]) == 0
    captured = capsys.readouterr()
    assert "no calibration" in captured.err                            # the uncalibrated run warns

    err_cal, bearings = _held_out_errors_deg(out, calibrated)
    err_raw, _ = _held_out_errors_deg(out, raw)
    assert all(b.calibrated for b in bearings) and all(b.algorithm == "full_svd" for b in bearings)
    assert len(bearings) > 0.8 * cap["frames"] * (DURATION_S - CAL_END_S) / DURATION_S
    assert np.median(err_raw) > 10.0                                    # uncalibrated: badly wrong
    assert np.median(err_cal) < 2.0 and np.percentile(err_cal, 90) < 6.0
    sig = np.array([b.sigma_aoa_deg for b in bearings])
    assert np.all(np.isfinite(sig)) and np.all(sig > 0)


def test_calibrate_rejects_a_window_without_frames(drive, tmp_path, capsys):
    out, beacon, _ = drive
    x, y = beacon["position"]
    rc = main(["calibrate", str(out / "capture.pcap"), "--poses", str(out / "poses.csv"), "--tx", str(x), str(y),
               "--array", str(out / "array_robot.yaml"), "--start-s", "1000", "--out", str(tmp_path / "c.wcal.npz")])
    assert rc != 0
    assert "no frames" in capsys.readouterr().err
    assert not (tmp_path / "c.wcal.npz").exists()
