"""Kidnap detection and re-localization in track mode on the simulator's `kidnapped` scene geometry.

The robot drives the scene's loop; at ``T_KIDNAP_S`` it is teleported half a loop away. AP-side bearings are generated
from the geometry (4 APs, 20 Hz each, with arrival jitter) plus a realistic heavy-tailed, time-correlated error
(AR(1) Gaussian core + 15 % uniform outliers over ±60°: ~7° median like the real WiROS data). The CSI pipeline of the
simulator is not used here. Track mode must report the kidnap (lost) within a bounded time, re-localize within a
bounded time, and be accurate before and after.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kidnapped.aps import AccessPoint
from kidnapped.config import LocalizerConfig
from kidnapped.snapshot import BearingArrays
from kidnapped.track import track_batch
from wiros.convention import local_bearing, wrap_angle
from wiros.sim.motion import waypoint_trajectory
from wiros.sim.scene import Scene

DURATION_S = 120.0
T_KIDNAP_S = 60.0
DETECT_WITHIN_S = 5.0          # lost reported at most this long after the teleport
RELOCALIZE_WITHIN_S = 6.0      # tracking again (from a snapshot fix) at most this long after the teleport
SETTLE_S = 3.0                 # after re-initialisation, errors are judged from this long on


def _scenario(seed: int):
    scene = Scene.load("kidnapped")
    robot = scene.robots[0]
    spec = robot.trajectory
    traj = waypoint_trajectory(np.asarray(spec["points"], float), spec["speed_mps"], 2 * DURATION_S, loop=True)
    # Teleport: after T_KIDNAP_S the robot is where it would have been half a loop (~8 m of path) later.
    loop_s = traj.length_m / spec["speed_mps"] / 2.0 / 2.0
    rng = np.random.default_rng(seed)
    aps = [AccessPoint(r.id, r.rx_id or r.id, r.mac, (r.pose[0], r.pose[1]), math.radians(r.pose[2]),
                       r.array.is_linear) for r in scene.aps]
    rows = []
    for i, ap in enumerate(aps):
        t = np.sort(rng.uniform(0.0, DURATION_S, int(DURATION_S * 20)))
        shift = np.where(t >= T_KIDNAP_S, loop_s, 0.0)
        xy = traj.pose_at(t + shift)[:, :2]
        truth = local_bearing(np.asarray(ap.xy_m), ap.yaw_rad, xy)
        core = np.zeros(len(t))
        for k in range(1, len(t)):                       # AR(1): errors persist over a few updates (multipath)
            core[k] = 0.7 * core[k - 1] + math.sqrt(1 - 0.49) * rng.normal(0.0, math.radians(9.0))
        outlier = rng.random(len(t)) < 0.15
        err = np.where(outlier, rng.uniform(-1.0, 1.0, len(t)) * math.radians(60.0), core)
        rows.append(np.c_[t, np.full(len(t), i), wrap_angle(truth + err), np.full(len(t), math.radians(7.0)),
                          np.abs(err), xy])
    arr = np.concatenate(rows)
    arr = arr[np.argsort(arr[:, 0])]
    b = BearingArrays(arr[:, 0], arr[:, 1].astype(int), arr[:, 2], arr[:, 3])
    truth_at = lambda tt: traj.pose_at(tt + np.where(tt >= T_KIDNAP_S, loop_s, 0.0))[:, :2]  # noqa: E731
    jump_m = float(np.linalg.norm(traj.pose_at(T_KIDNAP_S + loop_s)[:2] - traj.pose_at(T_KIDNAP_S)[:2]))
    return aps, b, truth_at, float(np.degrees(np.median(arr[:, 4]))), jump_m


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_track_detects_kidnap_and_relocalizes(seed):
    aps, b, truth_at, median_err_deg, jump_m = _scenario(seed)
    assert 5.5 <= median_err_deg <= 9.0                 # the real data's error level
    assert jump_m > 3.0                                  # a real teleport, not a small slip
    r = track_batch(aps, b, LocalizerConfig())
    e = np.linalg.norm(r.xy - truth_at(r.t), axis=1)

    before = r.t < T_KIDNAP_S
    assert not [t for t in r.lost_times if t < T_KIDNAP_S], "false kidnap alarm before the teleport"
    assert np.median(e[before & (r.t > 5.0)]) < 0.8
    lost = [t for t in r.lost_times if t >= T_KIDNAP_S]
    assert lost and lost[0] - T_KIDNAP_S <= DETECT_WITHIN_S, f"kidnap not detected in time: {r.lost_times}"
    reinit = [t for t in r.reinit_times if t >= lost[0]]
    assert reinit and reinit[0] - T_KIDNAP_S <= RELOCALIZE_WITHIN_S, f"not re-localized in time: {r.reinit_times}"
    after = r.t >= reinit[0] + SETTLE_S
    assert after.sum() > 0.9 * (DURATION_S - reinit[0] - SETTLE_S) / LocalizerConfig().keyframe_s
    assert np.median(e[after]) < 0.8                   # measured 0.47-0.63 m (seeds 0-2)
    assert np.percentile(e[after], 95) < 2.5           # measured 0.8-1.3 m
    # no output while lost: nothing stamped between the detection and the re-initialisation
    assert not np.any((r.t > lost[0]) & (r.t < reinit[0]))


def test_no_kidnap_no_alarm():
    aps, b, truth_at, _, _ = _scenario(3)
    keep = b.t < T_KIDNAP_S
    b = BearingArrays(b.t[keep], b.ap_index[keep], b.aoa_rad[keep], b.sigma_rad[keep])
    r = track_batch(aps, b, LocalizerConfig())
    assert r.lost_times == [] and r.reinit_times == []
    assert np.median(np.linalg.norm(r.xy - truth_at(r.t), axis=1)) < 0.8


def _inside_2sigma(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    z = np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov), err)
    return z <= 6.18                                   # chi-square, 2 dof, 2 sigma (95.45 %)


def test_real_error_model_fixes_and_honest_covariances():
    """Issue #15 on the bearing-level model of the real WiROS errors (per-link bias, heavy tail, errors persisting
    over metres): snapshot fixes that average each AP's recent bearings without counting them as independent, and
    covariances that hold the truth as often as they say (80-98 % inside 2 sigma). Before: snapshot medians
    0.98 / 0.56 / 0.62 m, coverage 0.76 (snapshot) and 0.42 (track: the smoother counted every bearing as
    independent)."""
    from kidnapped.synthetic import make_run

    from kidnapped.snapshot import snapshot_batch

    cfg = LocalizerConfig()
    snap_in, track_in, snap_med = [], [], []
    for seed in (0, 1, 2):
        r = make_run(seed, errors="wiros_real", t_kidnap_s=1e9)
        ep = np.arange(2.0, 120.0, 0.5)
        s = snapshot_batch(r.aps, r.bearings, ep, cfg)
        ok = np.isfinite(s.xy[:, 0])
        e = s.xy[ok] - r.truth_xy(ep[ok])
        snap_med.append(float(np.median(np.linalg.norm(e, axis=1))))
        snap_in.append(_inside_2sigma(e, s.cov[ok]))
        tr = track_batch(r.aps, r.bearings, cfg)
        m = tr.t > 5.0
        track_in.append(_inside_2sigma(tr.xy[m] - r.truth_xy(tr.t[m]), tr.cov[m]))
    assert max(snap_med) <= 0.85, snap_med              # measured 0.79 / 0.48 / 0.57
    for name, inside in (("snapshot", snap_in), ("track", track_in)):
        cover = float(np.mean(np.concatenate(inside)))
        assert 0.80 <= cover <= 0.98, f"{name} 2-sigma coverage {cover:.2f}"


def test_a_biased_link_does_not_pull_the_fixes():
    """Issue #15: one AP's bearings off by 8° for the whole run (a mis-surveyed yaw, or a reflection that persists)
    must not pull the localizer past its targets: snapshot median <= 0.8 m, track median <= 0.6 m. Before (each AP's
    latest bearing alone): snapshot 0.89 / 0.79 / 0.83 m on seeds 0-2 with the bias; now 0.46-0.49 m."""
    from kidnapped.snapshot import snapshot_batch
    from kidnapped.synthetic import make_run

    cfg = LocalizerConfig()
    for seed in (0, 1, 2):
        r = make_run(seed, t_kidnap_s=1e9)
        b = r.bearings
        biased = BearingArrays(b.t, b.ap_index, np.where(b.ap_index == 0, b.aoa_rad + math.radians(8.0), b.aoa_rad),
                               b.sigma_rad)
        ep = np.arange(2.0, 120.0, 0.5)
        s = snapshot_batch(r.aps, biased, ep, cfg)
        ok = np.isfinite(s.xy[:, 0])
        assert np.median(np.linalg.norm(s.xy[ok] - r.truth_xy(ep[ok]), axis=1)) <= 0.8
        tr = track_batch(r.aps, biased, cfg)
        m = tr.t > 5.0
        assert np.median(np.linalg.norm(tr.xy[m] - r.truth_xy(tr.t[m]), axis=1)) <= 0.6
        assert tr.lost_times == []


def test_track_with_odometry_averages_persistent_errors():
    """Issue #15, track mode with wheel odometry (kidnapped.track, `wiros localize --odom`): on the real-error model
    the odometry lets the track average AoA errors that persist for metres. Without odometry the track medians are
    0.99 / 0.52 / 0.53 m on seeds 0-2 (target <= 0.6 m); with it 0.33 / 0.26 / 0.41 m, no false "lost", and the
    2-sigma coverage stays in 0.80-0.98+ (the packaged odometry sigmas are looser than this simulated odometry)."""
    from kidnapped.synthetic import make_run

    cfg = LocalizerConfig()
    inside = []
    for seed in (0, 1, 2):
        r = make_run(seed, errors="wiros_real", t_kidnap_s=1e9)
        assert r.odom is not None
        tr = track_batch(r.aps, r.bearings, cfg, r.odom)
        m = tr.t > 5.0
        e = tr.xy[m] - r.truth_xy(tr.t[m])
        assert np.median(np.linalg.norm(e, axis=1)) <= 0.5, seed
        assert tr.lost_times == [], seed
        inside.append(_inside_2sigma(e, tr.cov[m]))
        # the heading too (AP-side bearings alone do not see it): known once the odometry frame is fitted
        known = m & np.isfinite(tr.yaw)
        assert known.sum() > 0.8 * m.sum(), seed
        d = r.truth_xy(tr.t[known] + 0.05) - r.truth_xy(tr.t[known] - 0.05)
        yaw_err = np.remainder(tr.yaw[known] - np.arctan2(d[:, 1], d[:, 0]) + np.pi, 2 * np.pi) - np.pi
        assert np.degrees(np.median(np.abs(yaw_err))) < 10.0, seed
        assert np.mean(np.abs(yaw_err) <= 2 * np.sqrt(tr.yaw_var[known])) >= 0.8, seed
    assert 0.80 <= float(np.mean(np.concatenate(inside))) <= 1.0


@pytest.mark.parametrize("seed", [0, 1])
def test_track_with_odometry_still_detects_a_kidnap(seed):
    """The odometry does not see a teleport (it keeps integrating the wheels): the bearings must still declare the
    track lost and the track re-start from a snapshot fix, then re-fit the odometry's heading."""
    from kidnapped.synthetic import make_run

    r = make_run(seed, errors="wiros_real")               # teleported at 60 s
    assert r.jump_m > 3.0 and r.odom is not None
    tr = track_batch(r.aps, r.bearings, LocalizerConfig(), r.odom)
    e = np.linalg.norm(tr.xy - r.truth_xy(tr.t), axis=1)
    assert not [t for t in tr.lost_times if t < r.t_kidnap_s]
    lost = [t for t in tr.lost_times if t >= r.t_kidnap_s]
    assert lost and lost[0] - r.t_kidnap_s <= DETECT_WITHIN_S, tr.lost_times
    after = tr.t > r.t_kidnap_s + 15.0
    assert np.median(e[after]) < 0.8                       # measured 0.67 / 0.50 m (without odometry 0.86 / 0.62)


def test_odometry_heading_fit_and_interpolation():
    from kidnapped.track import Odometry, fit_heading
    from wiros.factors.noise import MAX_CORRELATED_COUNT, correlated_count

    rng = np.random.default_rng(0)
    odom_xy = np.c_[np.linspace(0.0, 3.0, 30), 0.5 * np.sin(np.linspace(0.0, 3.0, 30))]
    phi = math.radians(-130.0)
    rot = np.array([[math.cos(phi), -math.sin(phi)], [math.sin(phi), math.cos(phi)]])
    fixes = odom_xy @ rot.T + np.array([4.0, 2.0]) + rng.normal(0.0, 0.2, odom_xy.shape)
    fixes[3] += np.array([6.0, -5.0])                      # one outlying fix
    got = fit_heading(fixes, odom_xy, 0.2)
    assert got is not None
    assert abs(math.remainder(got[0] - phi, 2 * math.pi)) < math.radians(4.0)
    assert got[1] >= math.radians(5.0)
    assert fit_heading(fixes, np.zeros_like(odom_xy), 0.2) is None        # no extent: no heading
    od = Odometry(np.array([0.0, 1.0, 2.0, 10.0]), np.array([[0, 0, 3.0], [1, 0, -3.0], [2, 0, -3.0], [3, 0, 0]]))
    p = od.at(0.5, max_gap_s=2.0)
    assert p is not None and p[0] == pytest.approx(0.5)
    assert abs(math.remainder(p[2] - math.pi, 2 * math.pi)) < 0.2       # yaw interpolated across +-pi
    assert od.at(-1.0) is None and od.at(11.0) is None and od.at(5.0, max_gap_s=2.0) is None   # outside; a gap
    assert od.at(0.5) is None and od.at(2.0) is not None    # 1 s between samples is a gap at the default 0.5 s
    with pytest.raises(ValueError):
        Odometry(np.zeros(3), np.zeros((2, 3)))
    assert correlated_count(math.inf, 3.3, 0.5) == 1.0 and correlated_count(0.1, 3.3, 0.0) == 1.0
    assert correlated_count(0.0, 3.3, 0.5) == MAX_CORRELATED_COUNT and correlated_count(0.1, 0.0, 0.5) == 1.0
    assert correlated_count(0.1, 3.3, 0.5) == pytest.approx(0.5 + 0.5 * (1 + math.exp(-0.1 / 3.3)) /
                                                            (1 - math.exp(-0.1 / 3.3)))


def _export_run(run, out_dir):
    """A synthetic run as the CLI's inputs: aps.yaml, bearings.csv, odom.csv."""
    from kidnapped.aps import write_aps
    from wiros.bearing.io import write_bearings_csv
    from wiros.bearing.types import Bearing
    from wiros.poses import write_pose_csv

    write_aps(out_dir / "aps.yaml", run.aps, array="square_0019")
    b = run.bearings
    rows = [Bearing(t=float(t), rx_id=run.aps[int(i)].rx_id, txmac="02:00:00:00:00:77", chan=36, bw_mhz=80,
                    rssi_dbm=-60.0, aoa_rad=float(z), sigma_aoa_rad=float(s))
            for t, i, z, s in zip(b.t, b.ap_index, b.aoa_rad, b.sigma_rad)]
    write_bearings_csv(out_dir / "bearings.csv", rows)
    write_pose_csv(out_dir / "odom.csv", run.odom.t, run.odom.poses)


def test_cli_localize_track_with_odometry(tmp_path, capsys):
    from kidnapped.solver import read_fixes_csv
    from kidnapped.synthetic import make_run
    from wiros.cli import main as wiros_main

    run = make_run(0, errors="wiros_real", t_kidnap_s=1e9)
    _export_run(run, tmp_path)
    medians = {}
    for name, extra in (("none", []), ("odom", ["--odom", str(tmp_path / "odom.csv")])):
        out = tmp_path / f"fixes_{name}.csv"
        assert wiros_main(["localize", "--aps", str(tmp_path / "aps.yaml"), "--bearings", str(tmp_path / "bearings.csv"),
                           "--mode", "track", "--out", str(out), *extra]) == 0
        fixes = read_fixes_csv(out)
        fixes = fixes[fixes[:, 0] > 5.0]
        medians[name] = float(np.median(np.linalg.norm(fixes[:, 1:3] - run.truth_xy(fixes[:, 0]), axis=1)))
        known_yaw = float(np.mean(np.isfinite(fixes[:, 3])))    # FIXES yaw: from the odometry track only here
        assert known_yaw > 0.9 if name == "odom" else known_yaw == 0.0, (name, known_yaw)
    assert "track, odometry" in capsys.readouterr().out
    assert medians["odom"] <= 0.5 < medians["none"], medians       # measured 0.33 against 0.99 m
    rc = wiros_main(["localize", "--aps", str(tmp_path / "aps.yaml"), "--bearings", str(tmp_path / "bearings.csv"),
                     "--mode", "snapshot", "--odom", str(tmp_path / "odom.csv"), "--out", str(tmp_path / "x.csv")])
    assert rc != 0 and "track mode only" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_online_localizer_with_odometry_matches_the_batch_track():
    """The node's streaming front end, fed bearings and odometry interleaved in time as topics would bring them
    (odometry at 50 Hz, a little behind the bearings), tracks as the batch does; bad odometry is counted."""
    from kidnapped.online import OnlineLocalizer
    from kidnapped.synthetic import make_run

    run = make_run(0, errors="wiros_real", duration_s=60.0, t_kidnap_s=1e9)
    assert run.odom is not None
    loc = OnlineLocalizer(run.aps, "track")
    assert not loc.add_odometry(0.0, math.nan, 0.0, 0.0)
    b, od = run.bearings, run.odom
    events = sorted([(float(t), 0, i) for i, t in enumerate(b.t)] + [(float(t) + 0.03, 1, i) for i, t in enumerate(od.t)])
    outs = []
    for _, kind, i in events:
        if kind == 0:
            loc.add(float(b.t[i]), run.aps[int(b.ap_index[i])].rx_id, float(b.aoa_rad[i]), float(b.sigma_rad[i]))
            outs.extend(loc.advance())
        else:
            loc.add_odometry(float(od.t[i]), *map(float, od.poses[i]))
    assert not loc.add_odometry(1.0, 0.0, 0.0, 0.0)        # older than the last: counted
    assert loc.n_odom_bad == 2
    assert loc.tracker is not None and loc.tracker.odom_mode and loc.tracker.n_odom_gaps == 0
    t = np.array([o.t for o in outs])
    xy = np.array([o.xy for o in outs])
    m = t > 5.0
    online = float(np.median(np.linalg.norm(xy[m] - run.truth_xy(t[m]), axis=1)))
    batch = track_batch(run.aps, b, LocalizerConfig(), od)
    mb = batch.t > 5.0
    offline = float(np.median(np.linalg.norm(batch.xy[mb] - run.truth_xy(batch.t[mb]), axis=1)))
    assert online <= 0.5 and abs(online - offline) < 0.1, (online, offline)
    late = [o for o in outs if o.t > 20.0]
    assert late and all(o.yaw_rad is not None and o.yaw_var < 0.1 for o in late)     # the heading, for initialpose
