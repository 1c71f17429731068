"""Per-packet time and AoA error of every estimator at 80 MHz 4x4 on one core (simulated calibration scene).

Run: OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_bearing.py [--frames N]
Appends a table to bench/RESULTS.md.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import numpy as np  # noqa: E402

from test_bearing_kit import calibration_scene, robot_frames  # noqa: E402
from wiros.arrays import rtac86u_ula  # noqa: E402
from wiros.bearing import ALGORITHMS, calibrate_wireless, make_estimator, preprocess  # noqa: E402
from wiros.convention import fold_to_front, wrap_angle  # noqa: E402

ORIGINAL_MS = {"fft": 1.6, "aoa_only": 0.1, "full_svd": 23.2, "rx_svd": 5.3, "music": 196.0, "spotfi": 187.0}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    args = ap.parse_args()
    array = rtac86u_ula()
    sim = calibration_scene(seed=2, tx_array="rtac86u_ula")
    cal_frames, cal_truth = robot_frames(sim, 0.0, 15.0)
    cal, _ = calibrate_wireless([preprocess(f) for f in cal_frames], cal_truth, array, "127.0.0.2")
    frames, truth = robot_frames(sim, 50.0, 120.0)
    frames, truth = frames[:args.frames], truth[:args.frames]
    prepared = [preprocess(f, cal) for f in frames]
    rows = []
    for name in ALGORITHMS:
        est = make_estimator(name, array)
        est.estimate(prepared[0])
        t0 = time.perf_counter()
        out = [est.estimate(p, with_profile=False) for p in prepared]
        ms = (time.perf_counter() - t0) / len(prepared) * 1e3
        err = wrap_angle(np.array([e.aoa_rad for e in out]) - fold_to_front(truth))
        z = err / np.array([e.sigma_aoa_rad for e in out])
        rows.append((name, ms, np.rad2deg(np.median(np.abs(err))), np.rad2deg(np.percentile(np.abs(err), 90)),
                     float(np.std(z))))
    lines = ["", "## Bearing estimators (bench/bench_bearing.py)", "",
             f"80 MHz 4x4 (robot RT-AC86U ULA, 4-antenna ULA beacon, reflecting room), calibrated, {len(prepared)} "
             "frames, window 1, grid 181 x 100, one core (OMP/OPENBLAS_NUM_THREADS=1).",
             "Command: `OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_bearing.py`", "",
             "| algorithm | ms/packet | original WiROS ms/packet | median err (deg) | p90 err (deg) | std(err/sigma) |",
             "|---|---|---|---|---|---|"]
    for name, ms, med, p90, zs in rows:
        lines.append(f"| {name} | {ms:.2f} | {ORIGINAL_MS.get(name, '–')} | {med:.3f} | {p90:.3f} | {zs:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    with open(Path(__file__).with_name("RESULTS.md"), "a") as fh:
        fh.write(text)


if __name__ == "__main__":
    main()
