"""Benchmark of the SLAM back end: iSAM2 update time with ~2,000 keyframes and 6 APs.

Drives :class:`wiros_slam.SlamBackend` over five laps of the synthetic office loop (wiros_slam.synthetic: 1 km,
drifting odometry, two-way bearings at 2 Hz per AP with ~7° median heavy-tailed error), times every iSAM2 update
(one per keyframe, including the extra iterations after an AP initialisation) and appends a section to
bench/RESULTS.md. Targets: median update < 10 ms at 2,000 keyframes; issue #16 ("SLAM without spikes"): over the
whole run median <= 5 ms, p95 <= 30 ms, max <= 200 ms.

    .venv/bin/python bench/bench_slam.py [--laps 5] [--seed 0] [--no-write]

A/B against the former model: ``--heading-bias-factor custom`` (Python CustomFactor odometry) and
``--relin-threshold-xy 0.02`` (the former uniform relinearisation threshold).

Accuracy on the simulator's own ``slam`` scene (its geometry and odometry drift; bearings = the true AoA/AoD of
every simulated frame from truth_*.csv plus the same heavy-tailed error, not CSI-estimated)::

    .venv/bin/wiros sim slam --out /tmp/simslam --duration 210
    .venv/bin/python bench/bench_slam.py --sim-dir /tmp/simslam [--no-aod]
"""

from __future__ import annotations

import argparse
import datetime
import platform
import sys
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np

from wiros_slam import ApSpec, SlamBackend, SlamConfig
from wiros_slam.synthetic import aligned_errors_m, ate_rmse_m, make_run

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--relin-threshold", type=float, default=None, help="override SlamConfig.relinearize_threshold")
    ap.add_argument("--relin-threshold-xy", type=float, default=None,
                    help="override SlamConfig.relinearize_threshold_xy_m (equal to --relin-threshold: the former "
                         "uniform threshold)")
    ap.add_argument("--relin-skip", type=int, default=None, help="override SlamConfig.relinearize_skip")
    ap.add_argument("--heading-bias-factor", choices=("native", "custom"), default=None,
                    help="override SlamConfig.heading_bias_factor (custom = the legacy Python CustomFactor, for A/B)")
    ap.add_argument("--sim-dir", default=None, help="evaluate on a `wiros sim slam` output directory instead")
    ap.add_argument("--no-aod", action="store_true", help="with --sim-dir: AoA only (no two-way AoD)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    if args.sim_dir:
        return sim_dir_eval(args, argv)
    run = make_run(args.seed, loops=args.laps)
    aps = [ApSpec(a.id, a.rx_id, a.mac, array_linear=a.array_linear) for a in run.aps]
    be = SlamBackend(aps, run.robot_id, run.robot_mac, _config(args))
    t0 = time.perf_counter()
    bi = 0
    for t, p in zip(run.odom.t, run.odom.poses):
        while bi < len(run.bearings) and run.bearings[bi].t <= t:
            be.add_bearing(run.bearings[bi])
            bi += 1
        be.add_odometry(float(t), *map(float, p))
    wall = time.perf_counter() - t0
    be.flush()
    ut = np.asarray(be.update_times_s) * 1e3
    n_kf = len(be.kf_t)
    last = ut[-200:]
    kt, kp = be.keyframes()
    ate = ate_rmse_m(kt, kp[:, :2], run.truth)
    ate_odom = ate_rmse_m(run.odom.t, run.odom.poses[:, :2], run.truth)
    est = be.ap_estimates()
    ap_err = np.median([np.linalg.norm(est[a.id][0] - a.xy_m) for a in run.aps if a.id in est])
    ate_al, rot_deg, ap_al = aligned_errors_m(kt, kp[:, :2], run.truth, {k: v[0] for k, v in est.items()},
                                              {a.id: a.xy_m for a in run.aps})
    yaw_sigma_deg = float(np.degrees(np.sqrt(be.current_pose()[2][2, 2])))
    lines = [
        f"keyframes {n_kf}, APs {len(est)}, factors {be.isam.getFactorsUnsafe().size()}, "
        f"bearings {len(run.bearings)}, path {run.truth.length_m:.0f} m",
        f"iSAM2 update: median {np.median(ut):.2f} ms, p95 {np.percentile(ut, 95):.2f} ms, max {ut.max():.1f} ms; "
        f"last 200 updates (at ~{n_kf} keyframes): median {np.median(last):.2f} ms, p95 {np.percentile(last, 95):.2f} ms",
        f"whole run {wall:.1f} s wall; ATE {ate:.3f} m vs odometry {ate_odom:.2f} m (x{ate_odom / ate:.1f}); "
        f"AP median error {ap_err:.3f} m",
        f"after a rigid alignment onto the truth (the map's rotation about the start is held by the odometry alone: "
        f"{rot_deg:+.2f}°, the last keyframe's reported yaw sigma {yaw_sigma_deg:.2f}°): ATE {ate_al:.3f} m, "
        f"AP median error {np.median(list(ap_al.values())):.3f} m",
    ]
    print("\n".join(lines))
    ok = np.median(last) < 10.0
    print("PASS" if ok else "FAIL", "(target: median update < 10 ms at 2,000 keyframes)")
    spikes_ok = bool(np.median(ut) <= 5.0 and np.percentile(ut, 95) <= 30.0 and ut.max() <= 200.0)
    print("PASS" if spikes_ok else "FAIL", "(issue #16 target: update median <= 5 ms, p95 <= 30 ms, max <= 200 ms)")
    if not args.no_write:
        cmd = " ".join(["bench/bench_slam.py", *(argv if argv is not None else sys.argv[1:])]).strip()
        with open(RESULTS, "a") as fh:
            fh.write(f"\n## SLAM back end (iSAM2), {datetime.date.today().isoformat()}\n\n"
                     f"Command: `.venv/bin/python {cmd}`  \n"
                     f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
                     f"gtsam {version('gtsam')} (2 shared cores)\n\n" + "".join(f"- {s}\n" for s in lines) +
                     f"- target median update < 10 ms at 2,000 keyframes: {'PASS' if ok else 'FAIL'}\n"
                     f"- target update median <= 5 ms, p95 <= 30 ms, max <= 200 ms: "
                     f"{'PASS' if spikes_ok else 'FAIL'}\n")
    return 0 if ok else 1


def _config(args: argparse.Namespace) -> SlamConfig:
    """SlamConfig defaults with the command line's overrides."""
    cfg = SlamConfig()
    if args.relin_threshold is not None:
        cfg.relinearize_threshold = args.relin_threshold
    if args.relin_threshold_xy is not None:
        cfg.relinearize_threshold_xy_m = args.relin_threshold_xy
    if args.relin_skip is not None:
        cfg.relinearize_skip = args.relin_skip
    if args.heading_bias_factor is not None:
        cfg.heading_bias_factor = args.heading_bias_factor
    return cfg


def sim_dir_eval(args: argparse.Namespace, argv: list[str] | None) -> int:
    from wiros.sim.motion import Trajectory, read_pose_csv
    from wiros.io import read_yaml
    from wiros_slam import read_aps_yaml, read_odom_csv
    from wiros_slam.synthetic import bearings_from_sim_truth

    d = Path(args.sim_dir)
    scene = read_yaml(d / "captures.yaml")
    robot = next(c for c in scene["captures"] if c["radio"] == "robot")
    robot_rx = robot["rx_id"]
    aps = read_aps_yaml(d / "aps.yaml")
    truth_xy = {a.id: a.xy_m for a in aps}
    for a in aps:                                   # the back end never sees the true AP positions
        a.xy_m, a.yaw_rad = None, None
    radios = read_yaml(d / "truth.yaml")["radios"]
    robot_mac = next(r["mac"] for r in radios if r["id"] == robot["radio"])
    bearings = bearings_from_sim_truth(str(d), robot_rx, robot_mac, seed=args.seed, use_aod=not args.no_aod)
    odom = read_odom_csv(d / "odom.csv")
    t, p = read_pose_csv(d / "poses.csv")
    truth = Trajectory(t, p)
    be = SlamBackend(aps, robot_rx, robot_mac, _config(args))
    bi = 0
    for row in odom:
        while bi < len(bearings) and bearings[bi].t <= row[0]:
            be.add_bearing(bearings[bi])
            bi += 1
        be.add_odometry(*map(float, row))
    be.flush()
    kt, kp = be.keyframes()
    ate = ate_rmse_m(kt, kp[:, :2], truth)
    ate_odom = ate_rmse_m(odom[:, 0], odom[:, 1:3], truth)
    est = be.ap_estimates()
    errs = {k: float(np.linalg.norm(v[0] - truth_xy[k])) for k, v in est.items()}
    ut = np.asarray(be.update_times_s) * 1e3
    line = (f"sim scene {scene['scene']} ({d}), {'AoA only' if args.no_aod else 'AoA + AoD (two-way)'}: "
            f"{len(bearings)} bearings, {len(kt)} keyframes, path {truth.length_m:.0f} m; ATE {ate:.3f} m vs "
            f"odometry {ate_odom:.2f} m (x{ate_odom / ate:.1f}); APs {len(est)}/{len(aps)}, median AP error "
            f"{np.median(list(errs.values())):.3f} m; update median {np.median(ut):.2f} ms, "
            f"p95 {np.percentile(ut, 95):.1f} ms, max {ut.max():.1f} ms")
    print(line)
    if not args.no_write:
        cmd = " ".join(["bench/bench_slam.py", *(argv if argv is not None else sys.argv[1:])])
        with open(RESULTS, "a") as fh:
            fh.write(f"\n## SLAM accuracy on the simulator's scene, {datetime.date.today().isoformat()}\n\n"
                     f"Command: `.venv/bin/wiros sim slam --out {d} --duration {scene['duration_s']:g}` then "
                     f"`.venv/bin/python {cmd}`\n\n- {line}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
