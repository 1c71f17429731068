"""``wiros verify`` end to end on simulator recordings, checked against the simulator's ground truth.

One report from one manifest holding (a) a long static pair with thermal phase drift (scene verify_static), (b)
calibration and test runs on three channels with a router reset between (Simulator API), (c) one pass down the
enterprise corridor with the receiver retuned by the channel-switch policy (a rosbag2 of rf_msgs/Wifi).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from wiros.bearing.algorithms import ALGORITHMS
from wiros.cli import main
from wiros.sim.scenarios import generate
from wiros.verify.simdata import calibration_resets, enterprise_drive

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]

STATIC_S = 1200.0          # 20 simulated minutes at 2 Hz
RETUNE_S = 0.3


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    root = tmp_path_factory.mktemp("verify")
    static = root / "static"
    generate("verify_static", static, duration_s=STATIC_S, seed=4)
    cal = calibration_resets(root / "cal", seed=3)
    drive = enterprise_drive(root / "drive", retune_s=RETUNE_S)
    manifest = yaml.safe_load(cal["manifest"].read_text())
    runs = [{**r, "file": str(root / "cal" / r["file"])} for r in manifest["runs"]]
    runs.append({"file": str(static / "capture.pcap"), "role": "stability", "poses": str(static / "poses.csv")})
    runs.append({"file": str(drive["bag"]), "role": "drive", "poses": str(root / "drive" / "poses.csv")})
    doc = {"poses": str(root / "cal" / "poses.csv"), "tx": cal["tx"], "mac": manifest["mac"],
           "aps": str(root / "drive" / "aps.yaml"), "runs": runs}
    (root / "runs.yaml").write_text(yaml.safe_dump(doc))
    out = root / "report"
    rc = main(["verify", "--manifest", str(root / "runs.yaml"), "--array", str(root / "cal" / "array.yaml"),
               "--out", str(out), "--no-progress"])
    summary = json.loads((out / "summary.json").read_text())
    truth = yaml.safe_load((static / "truth.yaml").read_text())["offsets"][0]
    return rc, out, summary, truth, cal, drive


def _png_ok(path):
    data = path.read_bytes()
    return data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_every_section_renders_with_figures_from_the_run(verified):
    rc, out, summary, *_ = verified
    assert rc == 0
    assert summary["sections"] == {"stability": True, "calibration": True, "accuracy": True, "switching": True}
    assert summary["warnings"] == []
    html = (out / "report.html").read_text()
    for section, names in summary["figures"].items():
        assert names, section
        for name in names:
            assert _png_ok(out / name), name
            assert f'src="{name}"' in html
    assert "Not rendered" not in html


def test_measured_drift_matches_simulated_drift(verified):
    _, _, summary, truth, *_ = verified
    (stab,) = summary["stability"]
    assert stab["n_frames"] == int(STATIC_S * 2) and stab["duration_s"] > 0.99 * STATIC_S
    assert stab["n_bins"] <= 512                                   # bounded bins over 20 minutes
    true_deg_h = np.rad2deg(np.array(truth["drift_rad_s"])) * 3600.0
    ref = stab["reference_chain"]
    chains = {c["chain"]: c for c in stab["chains"]}
    assert sorted(chains) == [c for c in range(4) if c != ref]
    for c, got in chains.items():
        want = true_deg_h[c] - true_deg_h[ref]
        assert abs(got["drift_deg_per_hour"] - want) <= max(0.1 * abs(want), 0.5), (c, got, want)
        assert 0 < got["jitter_deg"] < 2.0
    assert max(abs(true_deg_h[c] - true_deg_h[ref]) for c in chains) > 5.0   # the drift is there to be measured


def test_calibration_restores_every_channel_and_reset(verified):
    _, _, summary, _, cal, _ = verified
    c = summary["calibration"]
    assert len(c["per_run"]) == 6
    assert set(c["per_channel"]) == {"42/80", "58/80", "106/80"} and set(c["per_reset"]) == {"0", "1"}
    for r in c["per_run"]:
        assert r["calibration_source"].startswith("calibration run cal_ch")
        assert f"reset {r['reset']}" in r["calibration_source"]
        assert r["calibrated"]["n"] >= 90
        assert r["calibrated"]["median_deg"] <= 3.0, r
        assert r["uncalibrated"]["median_deg"] > max(10.0, 5 * r["calibrated"]["median_deg"]), r
    for group in list(c["per_channel"].values()) + list(c["per_reset"].values()):
        assert group["calibrated"]["median_deg"] <= 3.0
        assert group["uncalibrated"]["median_deg"] > 10.0


def test_accuracy_covers_every_algorithm(verified):
    _, _, summary, *_ = verified
    acc = summary["accuracy"]
    assert set(acc["algorithms"]) == set(ALGORITHMS)
    assert acc["rssi_threshold_dbm"] == -65.0 and acc["n_calibrated"] == acc["n_frames"] > 100
    for name, a in acc["algorithms"].items():
        assert a["n"] > 0.9 * acc["n_frames"], name
        assert a["ms_per_packet"] > 0
    assert acc["algorithms"]["full_svd"]["median_deg"] <= 3.0


def test_switch_events_match_the_simulated_drive(verified):
    _, _, summary, _, _, drive = verified
    (sw,) = summary["switching"]
    truth = drive["switches"]
    assert len(truth) >= 3
    assert sw["n_switches"] == len(truth)
    t, chan = drive["frame_t"], drive["frame_chan"]
    for got, want in zip(sw["switches"], truth):
        assert got["to_mac"] == want["target_mac"]
        last_old = t[t < want["t_request"]].max()
        first_new = t[t >= want["t_request"]].min()
        assert got["t_last_old"] == pytest.approx(last_old, abs=1e-6)
        assert got["t_first_new"] == pytest.approx(first_new, abs=1e-6)
        assert got["downtime_s"] >= RETUNE_S
        assert chan[t == first_new][0] == got["to_chan"]
    assert [s["locked_mac"] for s in sw["segments"][1:]] == [w["target_mac"] for w in truth]
