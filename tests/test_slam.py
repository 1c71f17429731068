"""Tests of the SLAM app (wiros_slam): back end, AP initialisation, IO and the ``wiros slam`` CLI.

The headline test uses :mod:`wiros_slam.synthetic`: an office loop of 200 m with 6 APs (4 square arrays, 2 linear
RT-AC86U arrays with the mirror ambiguity), drifting wheel odometry from :func:`wiros.sim.motion.odometry`, and
bearings generated from the ground-truth geometry plus a heavy-tailed error (Gaussian core σ = 9.2° + 10 % uniform
outliers; median |error| about 7° as in the real WiROS data). The bearings do NOT come from the CSI pipeline.
ATE is the RMSE of keyframe positions against ground truth with NO alignment: the map frame is fixed at the first
odometry pose, which the simulator starts at the true first pose.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from wiros.bearing.io import write_bearings_csv
from wiros.bearing.types import Bearing
from wiros.errors import InputFileError, ParameterError
from wiros_slam import ApSpec, SlamBackend, SlamConfig, read_aps_yaml, read_odom_csv
from wiros_slam.apinit import init_ap_pose
from wiros_slam.synthetic import aligned_errors_m, ate_rmse_m, make_run, rigid_alignment_2d, true_bearing_errors


def _drive(run, cfg=None, priors=False):
    aps = [ApSpec(a.id, a.rx_id, a.mac, xy_m=a.xy_m if priors else None, yaw_rad=a.yaw_rad if priors else None,
                  array_linear=a.array_linear) for a in run.aps]
    be = SlamBackend(aps, run.robot_id, run.robot_mac, cfg or SlamConfig())
    bi = 0
    for t, p in zip(run.odom.t, run.odom.poses):
        while bi < len(run.bearings) and run.bearings[bi].t <= t:
            be.add_bearing(run.bearings[bi])
            bi += 1
        be.add_odometry(float(t), *map(float, p))
    be.flush()
    return be


def _score(run, be):
    kt, kp = be.keyframes()
    ate = ate_rmse_m(kt, kp[:, :2], run.truth)
    ate_odom = ate_rmse_m(run.odom.t, run.odom.poses[:, :2], run.truth)
    est = be.ap_estimates()
    ap_err = [float(np.linalg.norm(est[a.id][0] - a.xy_m)) if a.id in est else math.inf for a in run.aps]
    return ate, ate_odom, ap_err


@pytest.mark.slow
def test_p2slam_claim_on_office_loop():
    """ATE >= 6x better than odometry and AP positions within 0.5 m (median), bearing noise as large as real data."""
    ratios, ap_errs = [], []
    for seed in range(4):
        run = make_run(seed)
        err = true_bearing_errors(run)
        assert 6.0 < np.rad2deg(np.median(err)) < 8.0           # as large as the real WiROS data (7.4° pooled)
        assert np.mean(err > np.deg2rad(30.0)) > 0.07            # heavy tail
        assert run.truth.length_m > 190.0
        be = _drive(run)
        ate, ate_odom, ap_err = _score(run, be)
        assert ate_odom > 3.0                                    # the odometry really drifts
        assert be.stats["gated"] > 0 and be.stats["ap_initialised"] == 6
        ratios.append(ate_odom / ate)
        ap_errs += ap_err
        print(f"seed {seed}: ATE {ate:.2f} m, odometry {ate_odom:.2f} m, ratio {ate_odom / ate:.1f}, "
              f"AP errors {np.round(ap_err, 2)}")
    assert min(ratios) >= 6.0                                    # every seed, not just on average
    assert np.median(ap_errs) < 0.5


def test_known_aps_give_near_truth():
    run = make_run(0)
    ate, ate_odom, ap_err = _score(run, _drive(run, SlamConfig(use_ap_priors=True), priors=True))
    assert ate < 0.3 and ate_odom / ate > 20 and max(ap_err) < 0.5


def test_gauge_is_first_odometry_pose_and_first_sight_is_well_posed():
    """One bearing pair to a new AP must not make iSAM2 throw; the AP waits for parallax; x0 = odometry origin."""
    ap = ApSpec("ap0", "ap0", "02:00:00:00:00:01")
    be = SlamBackend([ap], "robot", "02:00:00:00:00:99")
    be.add_odometry(0.0, 1.0, 2.0, 0.3)
    be.add_bearing(Bearing(0.0, "robot", ap.mac, 36, 80, -50.0, 0.5, sigma_aoa_rad=0.1))
    be.add_bearing(Bearing(0.0, "ap0", "02:00:00:00:00:99", 36, 80, -50.0, -0.5, sigma_aoa_rad=0.1))
    be.add_odometry(1.0, 2.0, 2.0, 0.3)
    be.flush()
    t, poses = be.keyframes()
    np.testing.assert_allclose(poses[0], [1.0, 2.0, 0.3], atol=1e-6)
    assert be.ap_estimates() == {} and be.stats["buffered"] == 2


def test_bad_and_unmatched_bearings_are_counted_not_fatal():
    ap = ApSpec("ap0", "ap0", "02:00:00:00:00:01")
    be = SlamBackend([ap], "robot", "02:00:00:00:00:99", SlamConfig(min_rssi_dbm=-80.0))
    be.add_odometry(0.0, 0.0, 0.0, 0.0)
    be.add_bearing(Bearing(0.0, "someone", "aa:bb:cc:dd:ee:ff", 36, 80, -50.0, 0.1))
    be.add_bearing(Bearing(0.0, "robot", ap.mac, 36, 80, -90.0, 0.1))
    be.add_bearing(Bearing(0.0, "robot", ap.mac, 36, 80, -50.0, float("nan")))
    be.add_odometry(float("nan"), 0.0, 0.0, 0.0)
    assert be.stats["dropped_unmatched"] == 1 and be.stats["dropped_rssi"] == 1
    assert be.stats["dropped_bad_value"] == 2
    with pytest.raises(ParameterError):
        SlamConfig(robust="l3")


def test_ap_init_with_outliers_and_linear_twins():
    rng = np.random.default_rng(3)
    ap_xy, ap_yaw = np.array([5.0, 8.0]), 0.7
    pts = np.column_stack([np.linspace(-5, 15, 60), rng.normal(0, 0.5, 60)])
    d = ap_xy[None] - pts
    rdir = np.arctan2(d[:, 1], d[:, 0]) + rng.normal(0, 0.1, 60)
    rdir[::10] = rng.uniform(-np.pi, np.pi, 6)
    loc = np.arctan2(-d[:, 1], -d[:, 0]) - ap_yaw + rng.normal(0, 0.1, 60)
    from wiros.convention import fold_to_front, wrap_angle
    loc = fold_to_front(wrap_angle(loc))
    res = init_ap_pose(pts, rdir, np.full(60, 0.1), pts, loc, np.full(60, 0.1), ap_array_linear=True)
    assert res is not None
    assert np.linalg.norm(res.xy_m - ap_xy) < 0.6
    assert abs(wrap_angle(res.yaw_rad - ap_yaw)) < np.deg2rad(6)
    assert res.n_inliers >= 48 and res.parallax_rad > np.deg2rad(60)


def test_io_round_trip_and_errors(tmp_path):
    (tmp_path / "odom.csv").write_text("t,x,y,yaw\n1,0,0,0\n0,1,1,0.5\n")
    odom = read_odom_csv(tmp_path / "odom.csv")
    assert odom.shape == (2, 4) and odom[0, 0] == 0.0
    (tmp_path / "bad.csv").write_text("t,x,y\n0,1,2\n")
    with pytest.raises(InputFileError):
        read_odom_csv(tmp_path / "bad.csv")
    (tmp_path / "aps.yaml").write_text(yaml.safe_dump({"aps": [
        {"id": "a", "rx_id": "ra", "mac": "02:00:00:00:00:0A", "position": [1, 2], "yaw_deg": 90, "array": "rtac86u_ula"},
        {"id": "b", "mac": "02:00:00:00:00:0b", "array": "square_0019"}]}))
    aps = read_aps_yaml(tmp_path / "aps.yaml")
    assert aps[0].mac == "02:00:00:00:00:0a" and aps[0].array_linear and not aps[1].array_linear
    assert aps[0].yaw_rad == pytest.approx(math.pi / 2) and aps[1].xy_m is None and aps[1].rx_id == "b"
    (tmp_path / "bad.yaml").write_text("aps: 3\n")
    with pytest.raises(InputFileError):
        read_aps_yaml(tmp_path / "bad.yaml")


@pytest.mark.slow
def test_cli_end_to_end(tmp_path):
    from wiros.cli import main
    from wiros.sim.motion import write_pose_csv

    run = make_run(1)
    write_pose_csv(tmp_path / "odom.csv", run.odom.t, run.odom.poses)
    write_bearings_csv(tmp_path / "bearings.csv", run.bearings)
    (tmp_path / "aps.yaml").write_text(yaml.safe_dump({"aps": [
        {"id": a.id, "rx_id": a.rx_id, "mac": a.mac, "array": "rtac86u_ula" if a.array_linear else "square_0019"}
        for a in run.aps]}))
    rc = main(["slam", "--odom", str(tmp_path / "odom.csv"), "--bearings", str(tmp_path / "bearings.csv"),
               "--aps", str(tmp_path / "aps.yaml"), "--robot-id", run.robot_id, "--robot-mac", run.robot_mac,
               "--out", str(tmp_path / "traj.csv"), "--aps-out", str(tmp_path / "aps_est.yaml"), "--no-progress"])
    assert rc == 0
    traj = np.loadtxt(tmp_path / "traj.csv", delimiter=",", skiprows=1)
    ate = ate_rmse_m(traj[:, 0], traj[:, 1:3], run.truth)
    assert ate * 4 < ate_rmse_m(run.odom.t, run.odom.poses[:, :2], run.truth)
    est = yaml.safe_load((tmp_path / "aps_est.yaml").read_text())["aps"]
    truth = {a.id: a.xy_m for a in run.aps}
    errs = [np.linalg.norm(np.array(e["position"]) - truth[e["id"]]) for e in est]
    assert np.median(errs) < 0.75 and all("sigma_xy_m" in e for e in est)
    rc = main(["slam", "--odom", str(tmp_path / "missing.csv"), "--bearings", str(tmp_path / "bearings.csv"),
               "--aps", str(tmp_path / "aps.yaml"), "--robot-id", "robot", "--out", str(tmp_path / "x.csv")])
    assert rc == 2


def test_packaged_yaml_matches_the_dataclass_defaults():
    """wiros/config/slam_node.yaml documents the defaults: it must not drift from SlamConfig."""
    import dataclasses

    from wiros_slam.config import load_config

    cfg, node = load_config()
    ref = SlamConfig()
    for f in dataclasses.fields(SlamConfig):
        a, b = getattr(cfg, f.name), getattr(ref, f.name)
        if isinstance(b, float):
            assert a == pytest.approx(b, rel=1e-4), f.name
        else:
            assert a == b, f.name
    assert node["odom_topic"] and node["bearing_topics"]


def test_heading_bias_is_estimated():
    run = make_run(1)
    be = _drive(run)
    from wiros.sim.motion import OdometryNoise

    true_bias = OdometryNoise().heading_bias_rad_per_m       # what make_run's odometry uses
    assert true_bias > 0
    assert be.heading_bias_rad_per_m() == pytest.approx(true_bias, abs=0.4 * true_bias)


def test_bearings_from_sim_truth_classifies_both_sides(tmp_path):
    from wiros_slam.synthetic import bearings_from_sim_truth

    (tmp_path / "truth_robot.csv").write_text("t,tx_mac,seq,aoa_rad,aod_rad,distance_m\n"
                                              + "".join(f"{i * 0.1},02:00:00:00:01:01,{i},0.5,1.0,5\n" for i in range(200)))
    (tmp_path / "truth_ap1.csv").write_text("t,tx_mac,seq,aoa_rad,aod_rad,distance_m\n"
                                            + "".join(f"{i * 0.1},02:00:00:00:00:01,{i},-0.5,0.2,5\n" for i in range(200))
                                            + "0.0,02:00:00:00:01:02,0,0.0,0.0,9\n")   # another AP: not the robot
    b = bearings_from_sim_truth(str(tmp_path), "robot", "02:00:00:00:00:01", seed=1)
    assert len(b) == 400 and all(x.aod_rad is not None for x in b)
    rob = np.array([x.aoa_rad for x in b if x.rx_id == "robot"])
    err = np.abs(rob - 0.5)
    assert 0.05 < np.median(err) < 0.2 and np.mean(err > 0.5) > 0.03      # ~7° median with a heavy tail
    assert {x.txmac for x in b if x.rx_id == "ap1"} == {"02:00:00:00:00:01"}


@pytest.mark.slow
def test_temporally_correlated_errors_with_inflated_sigma():
    """Real AoA errors persist for seconds (multipath moves slowly); i.i.d. noise is optimistic. With an AR(1) core
    (2 s correlation time) and sigmas inflated 2x (bearing_sigma_scale), SLAM must still beat odometry >= 5x and keep
    every AP within 3 m. (With bearing_sigma_scale = 1 one AP of seed 3 diverges: see the report.)"""
    for seed in (0, 2, 3):
        run = make_run(seed, error_corr_time_s=2.0)
        ate, ate_odom, ap_err = _score(run, _drive(run, SlamConfig(bearing_sigma_scale=2.0)))
        assert ate_odom / ate >= 5.0 and max(ap_err) < 3.0, (seed, ate, ate_odom, ap_err)


def test_bearing_min_interval_thins_each_link_separately():
    from wiros.bearing.types import Bearing

    aps = [ApSpec("ap0", "ap0", "02:00:00:00:00:01"), ApSpec("ap1", "ap1", "02:00:00:00:00:02")]

    def feed(interval_s: float) -> dict:
        be = SlamBackend(aps, "robot", "02:00:00:00:00:99", SlamConfig(bearing_min_interval_s=interval_s))
        be.add_odometry(0.0, 0.0, 0.0, 0.0)
        for k in range(150):                      # 10 s at 15 Hz on each of three links
            t = k / 15.0
            for rx, tx in (("robot", "02:00:00:00:00:01"), ("robot", "02:00:00:00:00:02"),
                           ("ap0", "02:00:00:00:00:99")):
                be.add_bearing(Bearing(t, rx, tx, 36, 20, -50.0, 0.1))
        return be.stats

    every = feed(0.0)
    assert every["thinned"] == 0 and every["bearings_in"] == 450
    assert feed(1.0 / 15.0)["thinned"] == 0        # a stream at exactly 1/interval keeps every sample
    half = feed(0.5)
    kept_per_link = 150 - half["thinned"] / 3
    assert half["thinned"] % 3 == 0                # the same on every link: links do not share a clock
    assert kept_per_link == math.ceil(150 / math.ceil(0.5 * 15))   # at 15 Hz, every 8th bearing (0.533 s apart)
    with pytest.raises(ParameterError):
        SlamConfig(bearing_min_interval_s=-1.0)


def _biased_drive(bias_rad_per_m: float, n_kf: int = 120, seed: int = 0):
    """Truth poses of a wiggly 0.5 m-step drive and its odometry increments with a heading bias: the measured yaw
    increment is the true one + bias·dist (what the back end's model ``x2 = x1·(t, dθ − b·dist)`` undoes)."""
    import gtsam

    rng = np.random.default_rng(seed)
    truth = [gtsam.Pose2(0.0, 0.0, 0.0)]
    deltas = []
    for k in range(1, n_kf):
        true_d = gtsam.Pose2(0.5, 0.0, 0.3 * np.sin(k / 7.0))
        truth.append(truth[-1].compose(true_d))
        dist = float(np.hypot(true_d.x(), true_d.y()))
        deltas.append(gtsam.Pose2(true_d.x() + rng.normal(0, 0.005), true_d.y() + rng.normal(0, 0.005),
                                  true_d.theta() + bias_rad_per_m * dist + rng.normal(0, 0.002)))
    return truth, deltas


def _solve_biased_drive(truth, deltas, factor: str):
    """Batch LM over the drive: origin prior, odometry edges with the bias (native split or legacy CustomFactor),
    position fixes (0.1 m) on every 10th keyframe, which make the heading (hence the bias) observable."""
    import gtsam

    from wiros_slam.factors import BIAS, X, BiasedOdometry, odometry_factors

    g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
    g.add(gtsam.PriorFactorPose2(X(0), truth[0], gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    g.add(gtsam.PriorFactorVector(BIAS, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, 0.05)))
    v.insert(BIAS, np.zeros(1))
    est = truth[0]
    v.insert(X(0), est)
    for k, d in enumerate(deltas, start=1):
        prev, est = est, est.compose(d)          # initial guess: raw (biased) dead reckoning
        v.insert(X(k), est)
        if factor == "native":
            for f in odometry_factors(X(k - 1), X(k), BIAS, d, 0.01, 0.004, prev, est, 0.0):
                g.add(f)
        else:
            g.add(gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Sigmas(np.array([0.01, 0.01, 0.004])),
                                     [X(k - 1), X(k), BIAS], BiasedOdometry(d)))
        if k % 10 == 0:
            g.add(gtsam.PoseTranslationPrior2D(X(k), truth[k], gtsam.noiseModel.Isotropic.Sigma(2, 0.1)))
    out = gtsam.LevenbergMarquardtOptimizer(g, v).optimize()
    return g, float(out.atVector(BIAS)[0]), np.array([[out.atPose2(X(k)).x(), out.atPose2(X(k)).y()]
                                                      for k in range(len(truth))])


def test_native_odometry_recovers_a_known_heading_bias_like_the_custom_factor():
    import gtsam

    true_bias = 0.004                                  # rad/m: 60 m of drive turn the dead reckoning by 14°
    truth, deltas = _biased_drive(true_bias)
    g, b_native, xy_native = _solve_biased_drive(truth, deltas, "native")
    _, b_custom, xy_custom = _solve_biased_drive(truth, deltas, "custom")
    assert b_native == pytest.approx(true_bias, abs=0.1 * true_bias)
    assert b_native == pytest.approx(b_custom, abs=2e-5)           # the same model as the former CustomFactor
    assert np.max(np.hypot(*(xy_native - xy_custom).T)) < 5e-3
    truth_xy = np.array([[p.x(), p.y()] for p in truth])
    assert np.max(np.hypot(*(xy_native - truth_xy).T)) < 0.3
    assert not any(isinstance(g.at(i), gtsam.CustomFactor) for i in range(g.size()))


def test_backend_recovers_heading_bias_with_native_odometry_edges_only():
    """SlamBackend's odometry edges are a BetweenFactorPose2 + a LinearContainerFactor (yaw and bias), never a
    Python CustomFactor; the bias is still recovered on the synthetic office loop."""
    import gtsam

    from wiros.sim.motion import OdometryNoise
    from wiros_slam.factors import BIAS, X

    run = make_run(1)
    be = _drive(run)
    true_bias = OdometryNoise().heading_bias_rad_per_m
    assert be.heading_bias_rad_per_m() == pytest.approx(true_bias, abs=0.4 * true_bias)
    graph = be.isam.getFactorsUnsafe()
    x_keys = {X(k) for k in range(len(be.kf_t))}
    edges: dict[tuple[int, ...], list[str]] = {}
    for i in range(graph.size()):
        f = graph.at(i)
        if f is None:
            continue
        keys = tuple(f.keys())
        pose_keys = tuple(k for k in keys if k in x_keys)
        if len(pose_keys) == 2 and all(k in x_keys or k == BIAS for k in keys):
            edges.setdefault(pose_keys, []).append(type(f).__name__)
    assert len(edges) == len(be.kf_t) - 1                           # one edge per consecutive keyframe pair
    assert all(sorted(v) == ["BetweenFactorPose2", "LinearContainerFactor"] for v in edges.values())
    assert not any(isinstance(graph.at(i), gtsam.CustomFactor) for i in range(graph.size()))   # CENTRED mount


def test_relinearisation_thresholds_are_validated():
    with pytest.raises(ParameterError):
        SlamConfig(relinearize_threshold_xy_m=0.0)
    with pytest.raises(ParameterError):
        SlamConfig(heading_bias_factor="python")
    SlamConfig(relinearize_threshold_xy_m=None)                      # uniform, as before


def test_the_pose_covariance_is_in_the_map_frame():
    # driving +y (yaw 90 deg) with no bearings: the heading uncertainty spreads the pose across the track, i.e.
    # along the map's x axis. GTSAM's marginal is in the body frame (across the track = body y): published as a
    # map-frame ROS covariance unrotated, it would point the ellipse along the track
    be = SlamBackend([ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01")], "robot", None, SlamConfig())
    for ti in np.arange(0.0, 30.0, 0.1):
        be.add_odometry(float(ti), 0.0, float(ti), np.pi / 2)
    be.flush()
    _, pose, cov = be.current_pose()
    assert abs(pose.theta() - np.pi / 2) < 1e-6
    assert cov[0, 0] > 2.0 * cov[1, 1] > 0.0
    assert np.allclose(cov, cov.T) and cov[2, 2] > 0.0


def test_rigid_alignment_recovers_a_known_rotation_and_shift():
    """The aligned ATE the benchmarks report: a map turned 2.3° about the start and shifted has an aligned ATE of
    its noise only, and the alignment names the rotation; the unaligned ATE sees the rotation."""
    run = make_run(0, loops=0.3)
    t = run.truth.t[::20]
    gt = run.truth.pose_at(t)[:, :2]
    ang = np.deg2rad(-2.3)
    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
    rng = np.random.default_rng(1)
    est = (gt - gt[0]) @ rot.T + gt[0] + np.array([0.3, -0.2]) + rng.normal(0.0, 0.05, gt.shape)
    r, shift = rigid_alignment_2d(est, gt)
    assert np.degrees(np.arctan2(r[1, 0], r[0, 0])) == pytest.approx(2.3, abs=0.05)
    assert np.linalg.det(r) == pytest.approx(1.0)
    ap_true = {"a": np.array([20.0, 5.0])}
    ap_est = {"a": rot @ (ap_true["a"] - gt[0]) + gt[0] + np.array([0.3, -0.2])}
    ate_al, rot_deg, ap_al = aligned_errors_m(t, est, run.truth, ap_est, ap_true)
    assert ate_al < 0.1 < ate_rmse_m(t, est, run.truth)
    assert rot_deg == pytest.approx(2.3, abs=0.05)
    assert ap_al["a"] < 0.1 < float(np.linalg.norm(ap_est["a"] - ap_true["a"]))
    mirrored = est * np.array([1.0, -1.0])              # a reflection is not a rigid motion: never chosen
    assert np.linalg.det(rigid_alignment_2d(mirrored, gt)[0]) == pytest.approx(1.0)
