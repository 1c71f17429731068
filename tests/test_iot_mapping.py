"""IoT mapping on the simulator's `iot` scene geometry with bearing errors at the real data's level (~7° median).

The CSI -> bearing pipeline of the simulator is not used here: the robot path and device bearings are generated from
the scene's geometry (wiros/sim/scenes/iot.yaml) plus a heavy-tailed error model.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from wiros.bearing.io import write_bearings_csv
from wiros.bearing.types import Bearing
from wiros.cli import main as wiros_main
from wiros.convention import local_bearing, wrap_angle

SCENE = Path(__file__).resolve().parents[1] / "wiros" / "sim" / "scenes" / "iot.yaml"
FAR_MAC = "02:00:00:00:02:99"


def _path(points, speed, dt):
    out = []
    t = 0.0
    for a, b in zip(points[:-1], points[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(int(np.linalg.norm(b - a) / (speed * dt)), 1)
        yaw = math.atan2(*(b - a)[::-1])
        for s in np.arange(n) / n:
            out.append((t, *(a + s * (b - a)), yaw))
            t += dt
    return np.array(out)


def _scenario(tmp_path, seed=0):
    scene = yaml.safe_load(SCENE.read_text())
    robot = scene["robots"][0]
    poses = _path(robot["trajectory"]["points"], robot["trajectory"]["speed_mps"], 0.1)
    rng = np.random.default_rng(seed)
    devices = {d["mac"].lower(): np.asarray(d["position"], float) for d in scene["devices"]}
    rows, errs = [], []
    for mac, xy in devices.items():
        truth = local_bearing(poses[:, 1:3], 0.0, xy) - poses[:, 3]
        e = np.where(rng.random(len(poses)) < 0.15, rng.uniform(-1, 1, len(poses)) * math.radians(60),
                     rng.normal(0, math.radians(9.0), len(poses)))
        errs.append(np.abs(e))
        for (t, *_), th in zip(poses, wrap_angle(truth + e)):
            rows.append(Bearing(t=t, rx_id=robot["rx_id"], txmac=mac, chan=36, bw_mhz=80, rssi_dbm=-50,
                                aoa_rad=float(th), sigma_aoa_rad=math.radians(7.0)))
    # A far device heard only on the first straight leg, almost along it: no parallax.
    first_leg = poses[poses[:, 2] == poses[0, 2]][:40]
    for t, x, y, yaw in first_leg:
        th = local_bearing(np.array([x, y]), yaw, np.array([40.0, 1.2])) + rng.normal(0, math.radians(5))
        rows.append(Bearing(t=t, rx_id=robot["rx_id"], txmac=FAR_MAC, chan=36, bw_mhz=80, rssi_dbm=-80,
                            aoa_rad=float(th), sigma_aoa_rad=math.radians(7.0)))
    rows.sort(key=lambda b: b.t)
    write_bearings_csv(tmp_path / "bearings.csv", rows)
    with open(tmp_path / "poses.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t", "x", "y", "yaw"])
        w.writerows(poses.tolist())
    with open(tmp_path / "truth.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mac", "x", "y"])
        w.writerows([[m, *xy] for m, xy in devices.items()])
    return robot["rx_id"], devices, float(np.degrees(np.median(np.concatenate(errs))))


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
