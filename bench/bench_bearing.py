"""Per-packet CPU time, AoA error and sigma calibration of every estimator at 80 MHz 4x4 (simulated calibration
scenes with reflections), single-threaded BLAS.

Run: OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_bearing.py [--frames N] [--no-write]
Replaces the "Bearing estimators" section of bench/RESULTS.md.

Time is CPU time (time.process_time; the 2-core machine is shared), median of 5 passes over the frames.
Scenes: A = seed 2 with a 4-antenna RT-AC86U beacon (4 transmit streams), B = seed 7 with a single-antenna beacon;
both are tests/test_bearing_kit.calibration_scene (12 m room, reflection -0.3, robot within 4 m, random drive).
std(err/σ) is over all frames; "|θ|<75°" excludes the ULA's end-fire, where σ is (rightly) huge because of the
grating-lobe ambiguity.
"""

from __future__ import annotations

import argparse
import os
import re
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
from wiros.bearing.blas import limit_blas_threads  # noqa: E402
from wiros.bearing.pipeline import DEFAULT_ALGORITHM  # noqa: E402
from wiros.convention import fold_to_front, wrap_angle  # noqa: E402

ORIGINAL_MS = {"fft": 1.6, "aoa_only": 0.1, "full_svd": 23.2, "rx_svd": 5.3, "music": 196.0, "spotfi": 187.0}
TARGET_MS = {"fft": 1.0, "full_svd": 3.0, "music": 10.0, "spotfi": 20.0}
SECTION = "## Bearing estimators (bench/bench_bearing.py)"


def scene_frames(seed: int, tx_array: str, n: int):
    array = rtac86u_ula()
    sim = calibration_scene(seed=seed, tx_array=tx_array)
    cal_frames, cal_truth = robot_frames(sim, 0.0, 15.0)
    cal, _ = calibrate_wireless([preprocess(f) for f in cal_frames], cal_truth, array, "127.0.0.2")
    frames, truth = robot_frames(sim, 50.0, 120.0)
    frames, truth = frames[:n], truth[:n]
    return [preprocess(f, cal) for f in frames], fold_to_front(truth)


def measure(name: str, prepared, truth) -> dict:
    est = make_estimator(name, rtac86u_ula())
    est.estimate(prepared[0])
    times = []
    for _ in range(5):
        t0 = time.process_time()
        out = [est.estimate(p, with_profile=False) for p in prepared]
        times.append((time.process_time() - t0) / len(prepared) * 1e3)
    err = wrap_angle(np.array([e.aoa_rad for e in out]) - truth)
    z = err / np.array([e.sigma_aoa_rad for e in out])
    front = np.abs(truth) < np.deg2rad(75)
    return {"ms": float(np.median(times)), "med": float(np.rad2deg(np.median(np.abs(err)))),
            "p90": float(np.rad2deg(np.percentile(np.abs(err), 90))), "z": float(np.std(z)),
            "z_front": float(np.std(z[front]))}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    limit_blas_threads(1)
    scenes = {"A": scene_frames(2, "rtac86u_ula", args.frames), "B": scene_frames(7, "single", args.frames)}
    lines = [SECTION, "",
             f"80 MHz 4x4, robot RT-AC86U ULA, calibrated (wireless, first 15 s), {args.frames} held-out frames per "
             "scene, window 1, grid 181 θ x 100 range, CPU time per packet (time.process_time, median of 5 passes, "
             "single-threaded BLAS). Scene A: 4-antenna beacon (4 streams), scene B: single-antenna beacon; both with "
             "wall reflections (tests/test_bearing_kit.calibration_scene, seeds 2 and 7).",
             "Command: `OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_bearing.py`",
             f"Default estimator (BearingPipeline, `wiros bearings`, bearing_node): **{DEFAULT_ALGORITHM}**.", "",
             "| algorithm | ms/packet A | original WiROS ms | target ms | median err A / B (deg) | p90 err A / B (deg) "
             "| std(err/σ) A / B | std(err/σ), abs(θ)<75°, A / B |",
             "|---|---|---|---|---|---|---|---|"]
    for name in ALGORITHMS:
        a = measure(name, *scenes["A"])
        b = measure(name, *scenes["B"])
        lines.append(f"| {name} | {a['ms']:.2f} | {ORIGINAL_MS.get(name, '–')} | {TARGET_MS.get(name, '–')} | "
                     f"{a['med']:.3f} / {b['med']:.3f} | {a['p90']:.3f} / {b['p90']:.3f} | {a['z']:.2f} / {b['z']:.2f} | "
                     f"{a['z_front']:.2f} / {b['z_front']:.2f} |")
        print(lines[-1], flush=True)
    lines += ["", "σ model (wiros/bearing/algorithms/base.py `calibrated_sigma`): σ² = CRB(SNR, streams x frames, all "
              "subcarriers) + (κ·w)²·ε + floor² + Δθ²·P(competing peak wins); SNR from second differences across "
              "subcarriers (multipath-free), w = peak width from the log-power curvature, ε = energy the chosen path "
              "leaves unexplained beyond noise; κ/floor fitted per estimator on scenes A, B and a third (seed 11, "
              "4-antenna beacon), so the std(err/σ) above is in-sample. Out of sample: in clean line of sight σ equals the "
              "CRB and std(err/σ) = 1.0–1.2 (tests/test_bearing_crb.py). MUSIC's 8.5 in scene A comes from 2 "
              "end-fire frames with a confident wrong peak; MUSIC/SpotFi are not recommended.", ""]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.no_write:
        return
    path = Path(__file__).with_name("RESULTS.md")
    old = path.read_text()
    pattern = re.compile(re.escape(SECTION) + r".*?(?=\n## |\Z)", re.S)
    new = pattern.sub(lambda _: text.rstrip("\n") + "\n", old, count=1) if pattern.search(old) else \
        old.rstrip("\n") + "\n\n" + text
    path.write_text(new)


if __name__ == "__main__":
    main()
