"""`wiros demo --quick` end to end (slow), and the demo's kidnap / scene derivation (fast, no ROS)."""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wiros.demo.scenario import DemoConfig, KidnapSpec, apply_kidnap, derive_scene

WIROS = str(Path(sys.executable).parent / "wiros")


def test_kidnap_teleports_truth_but_not_odometry(tmp_path):
    import yaml
    from wiros.sim import Scene, Simulator

    cfg = DemoConfig.load("slam")
    path = tmp_path / "scene.yaml"
    path.write_text(yaml.safe_dump(derive_scene(cfg, 3)))
    sim = Simulator(Scene.load(path), seed=1)
    before = sim.trajectory("robot").pose_at(np.array([9.9, 10.5]))
    apply_kidnap(sim, KidnapSpec("robot", 10.0, 60.0))
    truth = sim.trajectory("robot").pose_at(np.array([9.9, 10.0, 10.5]))
    assert np.allclose(truth[0], before[0], atol=1e-6)                  # untouched before the kidnap
    jump = np.hypot(*(truth[2, :2] - truth[0, :2]))
    assert jump > 20.0                                                  # teleported far away
    odom = sim.odometry("robot").pose_at(np.array([9.9, 10.5]))
    assert np.hypot(*(odom[1, :2] - odom[0, :2])) < 1.5                 # odometry keeps driving ~1.2 m (2 m/s)
    # the AP routers see the robot at its teleported position
    g = sim.ground_truth("ap1", "robot", 10.5)
    assert np.allclose(g.tx_pose[:2], truth[2, :2], atol=0.05)


def test_derived_scene_keeps_the_load_small():
    cfg = DemoConfig.load("slam")
    sc = derive_scene(cfg, 3)
    assert len(sc["aps"]) == 3 and all(a["bw_mhz"] == 20 and a["rate_hz"] == cfg.ap_rate_hz for a in sc["aps"])
    assert sc["robots"][0]["rate_hz"] == cfg.robot_rate_hz and sc["impairments"]["chain_offsets"] is False
    # the demo drives the scene's loop faster than the scene does; the rest of the trajectory is the scene's
    from wiros.demo.scenario import shipped_scene_path
    import yaml
    shipped = yaml.safe_load(shipped_scene_path("slam").read_text())["robots"][0]["trajectory"]
    assert cfg.robot_speed_mps == 2.0 and shipped["speed_mps"] == 1.0
    assert sc["robots"][0]["trajectory"] == {**shipped, "speed_mps": 2.0}


def test_robot_speed_is_validated(tmp_path):
    from wiros.errors import WirosError
    bad = tmp_path / "demo_x.yaml"
    bad.write_text("scene: slam\nrobot_speed_mps: -1.0\n")
    with pytest.raises(WirosError, match=r"demo_x.yaml: robot_speed_mps must be in \(0, 10\]"):
        DemoConfig.load("x", bad)


def test_bad_demo_config_names_the_file(tmp_path):
    from wiros.errors import WirosError
    bad = tmp_path / "demo_x.yaml"
    bad.write_text("bw_mhz: 20\nflux_capacitor: 1\n")
    with pytest.raises(WirosError, match=r"demo_x.yaml: unknown key\(s\) flux_capacitor"):
        DemoConfig.load("x", bad)


def _pids_with(marker: str) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit() and int(entry) != os.getpid():
            try:
                cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if marker in cmd:
                out.append(int(entry))
    return out


def _quick_demo(out: Path) -> subprocess.CompletedProcess:
    pytest.importorskip("rclpy")
    pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")
    r = subprocess.run([WIROS, "demo", "--quick", "--out", str(out), "--no-progress"], capture_output=True,
                       text=True, timeout=360)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return r


@pytest.fixture(scope="module")
def quick_demo(tmp_path_factory):
    """One quick demo run (seed of the demo config), shared by the tests below: (out dir, completed process)."""
    out = tmp_path_factory.mktemp("quick_demo") / "out"
    return out, _quick_demo(out)


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.timeout(400)
def test_quick_demo_end_to_end(quick_demo):
    out, r = quick_demo
    d = out / "slam"
    html = (d / "report.html").read_text()
    from wiros.demo.report import SECTIONS
    for sec in SECTIONS:
        assert f'id="{sec}"' in html, sec
    import matplotlib.image as mpimg
    for img in re.findall(r'src="([^"]+)"', html):
        # a drawn image, not a blank one: a small but smooth channel image can compress below 500 bytes, so the
        # check is on the pixels (several distinct colours), not on the file size
        px = mpimg.imread(d / img)
        assert px.ndim == 3 and min(px.shape[:2]) >= 8, (img, px.shape)
        assert len(np.unique(px.reshape(-1, px.shape[2]), axis=0)) >= 4, img
    assert "floorplan.png" in html and "bearing_cdf.png" in html and "_profile_image.png" in html
    s = json.loads((d / "summary.json").read_text())
    assert s["failure"] is None
    # the recorder loses nothing (#19): every published frame and bearing is in the report
    assert s["frames_published"] > 30 and s["frames_recorded"] == s["frames_published"], s
    assert s["bearings_published"] > 10 and s["bearings_recorded"] == s["bearings_published"], s
    assert {c["criterion"]: c for c in s["acceptance"]}["published CSI frames and bearings the report used"][
        "verdict"] == "pass"
    assert all(code in (0, -2) for code in s["processes_exit_codes"].values()), s["processes_exit_codes"]
    live = [v for k, v in s.items() if k.startswith("bearing_median_err_deg") and "live" in k]
    assert live and all(math.isfinite(v) and 0 <= v < 30 for v in live), live
    if "slam_ate_pre_kidnap_m" in s:
        assert math.isfinite(s["slam_ate_pre_kidnap_m"]) and 0 <= s["slam_ate_pre_kidnap_m"] < 5.0
    assert "SLAM ATE" in r.stdout and "no process left behind" in r.stdout
    # the same run replayed offline under the real-error model (#15 item 4): every recorded bearing redrawn
    assert 0 < s["real_model_bearings"] <= s["bearings_recorded"], s
    assert 1.0 < s["real_model_bearing_median_err_deg"] < 30.0, s
    assert "replayed offline under the wiros_real bearing-error model" in r.stdout
    checks = {c["criterion"]: c for c in s["acceptance"]}
    assert checks["CSI drops (excluding MAC-filtered)"]["verdict"] == ("pass" if s["csi_drops"] == 0 else "FAIL")
    assert all(c["verdict"] in ("pass", "FAIL", "other scene: met", "other scene: not met")
               or c["verdict"].startswith("n/a: ") for c in checks.values())
    assert "acceptance criteria" in r.stdout
    # nothing of the graph survives: no process mentions the run directory, every UDP/SSH port is free again
    assert _pids_with(str(d / "run")) == []
    import socket
    import yaml
    launch = yaml.safe_load((d / "launch.yaml").read_text())
    for p in launch["processes"]:
        if p["name"].startswith("router_"):
            a = p["args"]
            addr, ssh_port = a[a.index("--address") + 1], int(a[a.index("--ssh-port") + 1])
            udp = int(a[a.index("--udp-dest") + 1].rsplit(":", 1)[1])
            with socket.socket() as t:
                t.bind((addr, ssh_port))
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as u:
                u.bind(("127.0.0.1", udp))


def test_acceptance_checks_follow_the_issue_thresholds():
    from wiros.demo.report import acceptance_checks

    def verdicts(**summary):
        return {name: verdict for name, _, _, verdict in acceptance_checks(summary)}

    aoa, gain, ap, dev, loc, rel, drops = ("median AoA error, live bearing nodes (deg)",
                                           "odometry / SLAM ATE before the kidnap, optimised path (x)",
                                           "AP position error, median (m)", "IoT device error, median (m)",
                                           "localizer error before the kidnap, median (m)",
                                           "re-localized after the kidnap (s)", "CSI drops (excluding MAC-filtered)")
    good = {"bearing_median_err_deg[rx_svd (bearing_node, live)]": 2.2, "odometry_ate_pre_kidnap_m": 4.0,
            "slam_path_gain_pre_kidnap_x": 7.0, "ap_error_median_m": 0.4, "device_error_median_m": 0.45,
            "localizer_error_pre_kidnap_m": 0.7, "reloc_time_s": 5.0, "csi_drops": 0}
    bad = {"bearing_median_err_deg[rx_svd (bearing_node, live)]": 3.5, "odometry_ate_pre_kidnap_m": 4.0,
           "slam_path_gain_pre_kidnap_x": 5.0, "ap_error_median_m": 0.6, "device_error_median_m": 0.55,
           "localizer_error_pre_kidnap_m": 0.9, "reloc_time_s": math.nan, "csi_drops": 3}
    # on the slam scene its own criteria decide; those set on other scenes (or on the real data) are for reference
    v = verdicts(scene="slam", **good)
    assert len(v) == 7 and v[gain] == v[ap] == v[rel] == v[drops] == "pass", v
    assert v[aoa] == v[dev] == v[loc] == "other scene: met", v
    v = verdicts(scene="slam", **bad)
    assert v[gain] == v[ap] == v[drops] == "FAIL" and v[rel].startswith("n/a: never"), v
    assert v[aoa] == v[dev] == v[loc] == "other scene: not met", v
    # each scene's own criterion applies there
    assert verdicts(scene="iot", **bad)[dev] == "FAIL" and verdicts(scene="iot", **good)[dev] == "pass"
    assert verdicts(scene="calibration", **bad)[aoa] == "FAIL" and verdicts(scene="iot", **bad)[gain] == \
        "other scene: not met"
    # too short a drive to show the ATE gain: not a pass, not a failure; a gain that is met anyway passes
    short = verdicts(scene="slam", odometry_ate_pre_kidnap_m=0.3, slam_path_gain_pre_kidnap_x=1.2, csi_drops=0)
    assert short[gain].startswith("n/a: odometry drifted only 0.30 m") and "wiros demo slam" in short[gain]
    # ... on any scene: a run that cannot show a criterion says why, wherever the criterion was set
    office = verdicts(scene="demo_office", odometry_ate_pre_kidnap_m=0.3, slam_path_gain_pre_kidnap_x=1.2, csi_drops=0)
    assert office[gain] == short[gain]
    online = verdicts(scene="slam", odometry_ate_pre_kidnap_m=0.3, slam_ate_pre_kidnap_m=0.04,
                      slam_gain_pre_kidnap_x=7.5, csi_drops=0)
    assert online["odometry / SLAM ATE before the kidnap, online poses (x)"] == "pass"


# Same seed, same outcome (#19): what two quick runs must agree on, whatever the machine's load. The scene clock
# makes the frames, the scans and channel decisions and every bearing value identical; the CSI nodes stamp frames
# on arrival (a /clock message every 20 ms, and emitters catch up to 0.2 s), so stamps, and through them the apps'
# outputs, may differ by those tens of milliseconds.
SAME_SEED_TOLERANCE = {
    "live bearing median error": 0.25,                 # deg
    "odometry ATE before the kidnap": 0.01,            # m (odometry is sampled on a grid of scene time)
    # m, or 20% of the larger: in 8 s on a straight corridor the fixes are ill-conditioned (~4 m off), and there
    # millisecond stamp differences move the median by up to 0.57 m (measured beside a one-core hog)
    "localizer median error before the kidnap": 0.5,   # (or the larger reported 1-sigma median of the two:
    # 2026-12-17 in CI, 3.38 vs 4.31 m apart by more than 20 %)
    # m, when both runs map APs, or the larger reported 1-sigma of the two: in 8 s one or two APs enter the map
    # with ~0.5 m sigma, and the bearings that arrive in a different millisecond move them within it (2026-12-17:
    # 0.16 and 0.42 m off at 0.54 and 0.60 m reported sigma)
    "AP median error": 0.25,
}                                                      # and frames / bearings per receiver: equal within 1% + 2


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.timeout(400)
def test_quick_demo_same_seed_same_outcome(quick_demo, tmp_path):
    out1, _ = quick_demo
    out2 = tmp_path / "out"
    _quick_demo(out2)
    a, b = (json.loads((o / "slam" / "summary.json").read_text()) for o in (out1, out2))
    assert a["frames_published_by_receiver"].keys() == b["frames_published_by_receiver"].keys()
    for key in ("frames_published_by_receiver", "bearings_by_receiver"):
        for rx, n in a[key].items():
            assert abs(n - b[key][rx]) <= 2 + 0.01 * n, (key, rx, a[key], b[key])
    live = [k for k in a if k.startswith("bearing_median_err_deg") and "live" in k]
    assert live and all(abs(a[k] - b[k]) <= SAME_SEED_TOLERANCE["live bearing median error"] for k in live)
    tol = SAME_SEED_TOLERANCE
    for key, name in (("odometry_ate_pre_kidnap_m", "odometry ATE before the kidnap"),
                      ("localizer_error_pre_kidnap_m", "localizer median error before the kidnap"),
                      ("ap_error_median_m", "AP median error")):
        if key in a or key != "ap_error_median_m":
            assert key in a and key in b, key
            bound = tol[name]
            if key == "localizer_error_pre_kidnap_m":
                bound = max(bound, 0.2 * max(a[key], b[key]), a.get("localizer_sigma_pre_kidnap_m", 0.0),
                            b.get("localizer_sigma_pre_kidnap_m", 0.0))
            elif key == "ap_error_median_m":
                bound = max(bound, a["ap_sigma_median_m"], b["ap_sigma_median_m"])
            assert abs(a[key] - b[key]) <= bound, (key, a[key], b[key], bound)
    assert a["channel_switches"] == b["channel_switches"]
