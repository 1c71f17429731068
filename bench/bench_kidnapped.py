"""Benchmark of `wiros localize` on the WiROS forward-localization data (../shared/data, evaluation only).

Usage: .venv/bin/python bench/bench_kidnapped.py [--append]   (appends a section to bench/RESULTS.md with --append)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "wiros_forward_localization"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--append", action="store_true")
    args = ap.parse_args()
    from kidnapped.datasets import export_forward_localization
    from kidnapped.solver import read_fixes_csv
    from wiros.cli import main as wiros_main

    lines = []
    with tempfile.TemporaryDirectory() as tmp:
        ex = export_forward_localization(DATA, tmp, ["149", "151", "225", "227"], sigma_deg=7.0)
        for mode, max_age in (("snapshot", 3.0), ("track", 0.25)):
            out = Path(tmp) / f"{mode}.csv"
            t0 = time.perf_counter()
            wiros_main(["localize", "--aps", str(ex["aps_yaml"]), "--bearings", str(ex["bearings_csv"]),
                        "--out", str(out), "--mode", mode])
            dt = time.perf_counter() - t0
            f = read_fixes_csv(out)
            k = np.searchsorted(f[:, 0], ex["t"], side="right") - 1
            fresh = (k >= 0) & (ex["t"] - f[np.maximum(k, 0), 0] <= max_age)
            e = np.linalg.norm(f[np.maximum(k, 0), 1:3] - ex["truth_xy"], axis=1)[fresh]
            lines.append(f"| {mode} | {np.median(e):.3f} | {e.mean():.3f} | {np.percentile(e, 90):.3f} | "
                         f"{e.max():.2f} | {fresh.mean():.4f} | {len(f)} | {dt:.1f} |")
    table = ["| mode | median m | mean m | p90 m | max m | coverage | fixes | runtime s (CLI, incl. CSV read) |",
             "|---|---|---|---|---|---|---|---|", *lines]
    text = "\n".join(table)
    print(text)
    if args.append:
        with open(REPO / "bench" / "RESULTS.md", "a") as fh:
            fh.write("\n## kidnapped: `wiros localize` on the WiROS forward-localization data\n\n"
                     "4 APs, 67,287 steps, pred AoAs (one bearing row per change of each AP's held estimate, "
                     "sigma 7°); error vs the robot path rebuilt from the gnd bearings, fixes sample-and-held onto "
                     "the 50 Hz steps (coverage = steps with a fix younger than 3 s snapshot / 0.25 s track). "
                     "Baseline (original localize.py, real RSSI weights): median 1.189, p90 5.099; uniform weights "
                     "1.416 / 6.947.\n\n" + text +
                     "\n\nReproduce: `.venv/bin/python bench/bench_kidnapped.py --append` (2-core machine, shared).\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
