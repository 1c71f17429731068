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
