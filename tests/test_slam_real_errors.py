"""SLAM under the real bearing-error model (issue #15): the office loop of :mod:`wiros_slam.synthetic` with bearings
from :meth:`wiros.sim.bearing_errors.BearingErrorModel.wiros_real` (per-link bias, heavy tails, errors correlated
over metres of travel, ULA folds and mirror flips; AoA only) and 6 unknown APs.

The back end gets the odometry sigmas of the simulated odometry (:func:`wiros_slam.synthetic.odometry_config`), as
bench/bench_slam_real_errors.py does; every other setting is the default. Each of these tests fails with
``SlamConfig.before_issue15()`` (bench/RESULTS.md "SLAM under real bearing errors (issue #15)").
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from wiros.convention import fold_to_front, wrap_angle
from wiros_slam import ApSpec, SlamBackend, SlamConfig
from wiros_slam.synthetic import SyntheticRun, ate_rmse_m, make_run, odometry_config

CHI2_2DOF_2SIGMA = 6.18


def _config() -> SlamConfig:
    return SlamConfig(**odometry_config())


def _backend(run: SyntheticRun, cfg: SlamConfig) -> SlamBackend:
    return SlamBackend([ApSpec(a.id, a.rx_id, a.mac, array_linear=a.array_linear) for a in run.aps], run.robot_id,
                       run.robot_mac, cfg)


def _drive(run: SyntheticRun, cfg: SlamConfig, bearings=None, fixes=None, until_s: float = np.inf) -> SlamBackend:
    """Feed odometry and bearings (default: the run's); ``fixes(t, backend)`` is called after every odometry sample."""
    be = _backend(run, cfg)
    bearings = run.bearings if bearings is None else bearings
    bi = 0
    for t, p in zip(run.odom.t, run.odom.poses):
        if t > until_s:
            break
        while bi < len(bearings) and bearings[bi].t <= t:
            be.add_bearing(bearings[bi])
            bi += 1
        be.add_odometry(float(t), *map(float, p))
        if fixes is not None:
            fixes(float(t), be)
    be.flush()
    return be


def _gain_and_ap_errors(run: SyntheticRun, be: SlamBackend) -> tuple[float, list[float]]:
    kt, kp = be.keyframes()
    est = be.ap_estimates()
    gain = ate_rmse_m(run.odom.t, run.odom.poses[:, :2], run.truth) / ate_rmse_m(kt, kp[:, :2], run.truth)
    return gain, [float(np.linalg.norm(est[a.id][0] - a.xy_m)) if a.id in est else np.inf for a in run.aps]


def _nees(err_xy: np.ndarray, cov_xy: np.ndarray) -> float:
    """Squared Mahalanobis distance of a 2-D error under its reported covariance."""
    return float(err_xy @ np.linalg.solve(cov_xy, err_xy))


@pytest.fixture(scope="module")
def one_lap_runs():
    """Seeds 0-2 (the seeds the settings were chosen on), one lap each: (run, backend)."""
    out = []
    for seed in (0, 1, 2):
        run = make_run(seed, errors="wiros_real")
        out.append((run, _drive(run, _config())))
    return out


@pytest.mark.slow
def test_slam_beats_odometry_6x_on_every_seed(one_lap_runs):
    """One lap, > 3 m of odometry drift, 6 unknown APs: ATE >= 6x better than odometry on every seed (before
    issue #15: 2.3x, 4.3x, 25x)."""
    for run, be in one_lap_runs:
        assert ate_rmse_m(run.odom.t, run.odom.poses[:, :2], run.truth) > 3.0
        gain, ap_err = _gain_and_ap_errors(run, be)
        assert be.stats["ap_initialised"] == 6
        assert gain >= 6.0, (gain, ap_err)
        assert max(ap_err) < 3.0, ap_err              # before: 8 m and 25 m (a wrong initialisation)


@pytest.mark.slow
def test_reported_covariances_are_honest(one_lap_runs):
    """The truth lies inside the reported 2-sigma ellipse for 80-98 % of the poses (every ~2 s), pooled over the
    seeds (before issue #15: 42 %). The APs are only 18 (one 2-sigma miss is 6 %): their normalised estimation error
    squared (NEES, expectation 2 in 2-D) must be within a factor 2 of its expectation (before: ~10⁴), and at least
    80 % of them inside their ellipse."""
    pose_in, pose_n, ap_nees = 0, 0, []
    for run, be in one_lap_runs:
        kt, kp = be.keyframes()
        picks = list(range(0, len(kt), 4))           # keyframes are ~0.5 m (1 s) apart
        truth = run.truth.pose_at(kt[picks])[:, :2]
        for k, g, c in zip(picks, truth, be.keyframe_position_covariances(picks)):
            pose_in += _nees(kp[k, :2] - g, c) <= CHI2_2DOF_2SIGMA
            pose_n += 1
        est = be.ap_estimates()
        ap_nees += [_nees(est[a.id][0] - a.xy_m, be.ap_position_covariance(a.id)) for a in run.aps]
    assert 0.80 <= pose_in / pose_n <= 0.98, (pose_in, pose_n)
    assert 1.0 <= np.mean(ap_nees) <= 4.0, np.round(ap_nees, 2)
    assert np.mean(np.array(ap_nees) <= CHI2_2DOF_2SIGMA) >= 0.80, np.round(ap_nees, 2)


@pytest.mark.slow
def test_ap_median_within_half_a_metre_on_two_laps():
    """Two laps: ATE >= 6x better than odometry and AP median <= 0.5 m (before: 0.82 m and 1.23 m). Seeds 0 and 2;
    seed 1 (0.90 m) and the held-out seeds 3 and 5 do not reach 0.5 m, nor does any seed but 4 on one lap: with
    these bearing errors even the true trajectory places the APs only to ~0.4-0.6 m (bench/RESULTS.md)."""
    for seed in (0, 2):
        run = make_run(seed, errors="wiros_real", loops=2)
        gain, ap_err = _gain_and_ap_errors(run, _drive(run, _config()))
        assert gain >= 6.0 and np.median(ap_err) <= 0.5, (seed, gain, ap_err)


def _biased(run: SyntheticRun, ap_index: int, bias_rad: float) -> list:
    """The run's bearings with every bearing of one AP (robot-side and AP-side) off by ``bias_rad``."""
    ap = run.aps[ap_index]
    out = []
    for b in run.bearings:
        if b.rx_id == run.robot_id and b.txmac == ap.mac:
            b = dataclasses.replace(b, aoa_rad=float(wrap_angle(b.aoa_rad + bias_rad)))
        elif b.rx_id == ap.rx_id:
            a = wrap_angle(b.aoa_rad + bias_rad)
            b = dataclasses.replace(b, aoa_rad=float(fold_to_front(a) if ap.array_linear else a))
        out.append(b)
    return out


@pytest.mark.slow
def test_a_biased_link_does_not_pull_the_map():
    """One AP's bearings 8° off for the whole run (AP 2, 4 m from the corridor) move that AP by <= 0.5 m and the
    trajectory and the other APs by <= 0.1 m; the map still beats odometry 6x (before: the AP moved 0.96 m)."""
    run = make_run(0, errors="wiros_real")
    clean = _drive(run, _config())
    biased = _drive(run, _config(), bearings=_biased(run, 2, np.deg2rad(8.0)))
    gain, _ = _gain_and_ap_errors(run, biased)
    assert gain >= 6.0
    e0, e1 = clean.ap_estimates(), biased.ap_estimates()
    pull = {a.id: float(np.linalg.norm(e0[a.id][0] - e1[a.id][0])) for a in run.aps}
    assert pull["ap2"] <= 0.5, pull
    assert max(v for k, v in pull.items() if k != "ap2") <= 0.1, pull
    (_, k0), (_, k1) = clean.keyframes(), biased.keyframes()
    assert np.sqrt(np.mean(np.sum((k0[:, :2] - k1[:, :2]) ** 2, axis=1))) <= 0.1


def _fix_source(run: SyntheticRun, window_s: tuple[float, float], offset_m, anchored: list):
    """5 Hz global fixes over ``window_s``, 0.5 s late: the truth + 0.5 m noise + ``offset_m(t)``; re-anchors go
    to ``anchored``."""
    rng = np.random.default_rng(7)
    state = {"next": window_s[0]}

    def offer(t: float, be: SlamBackend) -> None:
        tf = t - 0.5
        if not (window_s[0] <= tf < window_s[1]) or t < state["next"]:
            return
        state["next"] = t + 0.2
        xy = run.truth.pose_at(np.array([tf]))[0, :2] + rng.normal(0.0, 0.5, 2) + offset_m(tf)
        if be.offer_fix(tf, xy, np.eye(2) * 0.25, "tracking"):
            anchored.append(tf)
    return offer


@pytest.mark.slow
def test_a_burst_on_one_link_is_not_a_kidnap():
    """A reflection: for 3 s one link (AP 0's robot-side bearings) is 40° off, and the fix source, which uses that
    link too, jumps 8 m for the same 3 s. The fixes are far and consistent for longer than reanchor_hold_s, but the
    AP-side bearings still fit the map: no re-anchor (before: two, the second to undo the first)."""
    run = make_run(1, errors="wiros_real")
    burst = (45.0, 48.0)
    ap0 = run.aps[0]
    bearings = [dataclasses.replace(b, aoa_rad=float(wrap_angle(b.aoa_rad + np.deg2rad(40.0))))
                if b.rx_id == run.robot_id and b.txmac == ap0.mac and burst[0] <= b.t < burst[1] else b
                for b in run.bearings]
    anchored: list[float] = []
    fixes = _fix_source(run, (burst[0] - 10.0, burst[1] + 12.0),
                        lambda t: np.array([0.0, 8.0]) if burst[0] <= t < burst[1] else np.zeros(2), anchored)
    be = _drive(run, _config(), bearings=bearings, fixes=fixes, until_s=burst[1] + 15.0)
    assert anchored == [] and be.stats["reanchors"] == 0 and len(be.segments()) == 1, anchored
    assert be.stats["reanchors_vetoed"] >= 1
    assert be.stats["dropped_suspect"] == 0


@pytest.mark.slow
def test_a_real_kidnap_still_reanchors_with_mapped_aps():
    """The check of test_a_burst_on_one_link_is_not_a_kidnap does not block a kidnap: at t = 45 s the robot is
    carried 13 m (its odometry does not see it), the bearings and the fixes follow the truth: one re-anchor,
    within seconds."""
    run = make_run(1, errors="wiros_real")
    t_kidnap = 45.0
    jump = gtsam.Pose2(-12.0, 6.0, 0.0)
    poses = run.odom.poses.copy()
    for i in np.where(run.odom.t >= t_kidnap)[0]:
        p = jump.compose(gtsam.Pose2(*poses[i]))
        poses[i] = (p.x(), p.y(), p.theta())
    kidnapped = SyntheticRun(run.truth, dataclasses.replace(run.odom, poses=poses), run.bearings, run.aps)
    anchored: list[float] = []
    fixes = _fix_source(kidnapped, (t_kidnap - 10.0, t_kidnap + 12.0), lambda t: np.zeros(2), anchored)
    be = _drive(kidnapped, _config(), fixes=fixes, until_s=t_kidnap + 15.0)
    assert len(anchored) == 1 and t_kidnap < anchored[0] < t_kidnap + 5.0, anchored
    assert be.stats["reanchors_vetoed"] == 0
