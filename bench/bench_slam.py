"""Benchmark of the SLAM back end: iSAM2 update time with ~2,000 keyframes and 6 APs.

Drives :class:`wiros_slam.SlamBackend` over five laps of the synthetic office loop (wiros_slam.synthetic: 1 km,
drifting odometry, two-way bearings at 2 Hz per AP with ~7° median heavy-tailed error), times every iSAM2 update
(one per keyframe, including the extra iterations after an AP initialisation) and appends a section to
bench/RESULTS.md. Target: median update < 10 ms at 2,000 keyframes.

    .venv/bin/python bench/bench_slam.py [--laps 5] [--seed 0] [--no-write]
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
from wiros_slam.synthetic import ate_rmse_m, make_run

RESULTS = Path(__file__).resolve().parent / "RESULTS.md"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=float, default=5.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--relin-threshold", type=float, default=None, help="override SlamConfig.relinearize_threshold")
    ap.add_argument("--relin-skip", type=int, default=None, help="override SlamConfig.relinearize_skip")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    run = make_run(args.seed, loops=args.laps)
    aps = [ApSpec(a.id, a.rx_id, a.mac, array_linear=a.array_linear) for a in run.aps]
    cfg = SlamConfig()
    if args.relin_threshold is not None:
        cfg.relinearize_threshold = args.relin_threshold
    if args.relin_skip is not None:
        cfg.relinearize_skip = args.relin_skip
    be = SlamBackend(aps, run.robot_id, run.robot_mac, cfg)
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
    lines = [
        f"keyframes {n_kf}, APs {len(est)}, factors {be.isam.getFactorsUnsafe().size()}, "
        f"bearings {len(run.bearings)}, path {run.truth.length_m:.0f} m",
        f"iSAM2 update: median {np.median(ut):.2f} ms, p95 {np.percentile(ut, 95):.2f} ms, max {ut.max():.1f} ms; "
        f"last 200 updates (at ~{n_kf} keyframes): median {np.median(last):.2f} ms, p95 {np.percentile(last, 95):.2f} ms",
        f"whole run {wall:.1f} s wall; ATE {ate:.2f} m vs odometry {ate_odom:.2f} m (x{ate_odom / ate:.1f}); "
        f"AP median error {ap_err:.2f} m",
    ]
    print("\n".join(lines))
    ok = np.median(last) < 10.0
    print("PASS" if ok else "FAIL", "(target: median update < 10 ms at 2,000 keyframes)")
    if not args.no_write:
        cmd = " ".join(["bench/bench_slam.py", *(argv if argv is not None else sys.argv[1:])]).strip()
        with open(RESULTS, "a") as fh:
            fh.write(f"\n## SLAM back end (iSAM2), {datetime.date.today().isoformat()}\n\n"
                     f"Command: `.venv/bin/python {cmd}`  \n"
                     f"Machine: {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
                     f"gtsam {version('gtsam')} (2 shared cores)\n\n" + "".join(f"- {s}\n" for s in lines) +
                     f"- target median update < 10 ms at 2,000 keyframes: {'PASS' if ok else 'FAIL'}\n")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
