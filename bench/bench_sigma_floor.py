"""Fit the bandwidth-dependent multipath floor of the bearing sigma (wiros.bearing.pipeline.MULTIPATH_FLOOR_DEG).

Run: OMP_NUM_THREADS=1 .venv/bin/python bench/bench_sigma_floor.py [--frames N] [--no-write]
Appends/replaces the "Bearing sigma floor vs bandwidth" section of bench/RESULTS.md.

Scenes with walls (wiros/sim/scenes/slam, kidnapped, iot and enterprise .yaml; NOT the demo scene), every radio at the given
bandwidth, calibrated routers; the robot-side and AP-side links through the demo's pipeline settings (window 5 /
1 s, RSSI > -95 dBm) with the floor switched off. For each bandwidth the floor f solving std(err / sqrt(σ² + f²)) = 1
(pooled over estimators rx_svd and full_svd) is reported, and std(err/σ) without and with the shipped floor.
"""

from __future__ import annotations

import argparse
import os
import re
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.optimize import brentq  # noqa: E402

from wiros.arrays import preset  # noqa: E402
from wiros.bearing.pipeline import MULTIPATH_FLOOR_DEG, BearingPipeline  # noqa: E402
from wiros.bearing.types import Bearing  # noqa: E402
from wiros.sim.frames import frame_from_sim  # noqa: E402
from wiros.convention import wrap_angle  # noqa: E402
from wiros.io import read_yaml  # noqa: E402
from wiros.sim import Scene, Simulator  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Bearing sigma floor vs bandwidth (bench/bench_sigma_floor.py)"
SCENES = ("slam", "kidnapped", "iot", "enterprise")
ALGS = ("rx_svd", "full_svd")


def _scene(name: str, bw: int) -> Simulator:
    d = read_yaml(ROOT / "wiros" / "sim" / "scenes" / f"{name}.yaml")
    d.setdefault("defaults", {})["bw_mhz"] = bw
    for r in [*(d.get("aps") or []), *(d.get("robots") or []), *(d.get("devices") or [])]:
        r["bw_mhz"] = bw
    for tun in ((d.get("capture") or {}).get("tuning") or {}).values():
        tun["bw_mhz"] = bw
    d["impairments"] = {**(d.get("impairments") or {}), "chain_offsets": False}
    return Simulator(Scene.from_dict(d), seed=3)


def errors(bw: int, alg: str, n_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(|err| rad, sigma rad) of the robot-side and AP-side bearings of every scene at ``bw``."""
    errs, sigs = [], []
    for name in SCENES:
        sim = _scene(name, bw)
        robot = sim.scene.robots[0]
        t1 = min(120.0, sim.duration_s)
        for rx in [robot, *sim.scene.aps]:
            frames = sim.frames(rx.id, 0.0, t1)
            frames = [f for f in frames if (f.tx_id == robot.id) != (rx is robot)
                      and (rx is robot or f.tx_id == robot.id)]
            step = max(1, len(frames) // max(1, n_frames // (1 + len(sim.scene.aps))))
            pipe = BearingPipeline(preset(rx.array.name), alg, rssi_threshold_dbm=-95.0, window=5, window_s=1.0,
                                   multipath_floor=False)
            for i, f in enumerate(frames):
                b = pipe.process(frame_from_sim(f))
                if not isinstance(b, Bearing) or i % step:
                    continue
                g = sim.ground_truth(rx.id, f.tx_id, f.t)
                errs.append(abs(float(wrap_angle(b.aoa_rad - g.aoa_rad))))
                sigs.append(b.sigma_aoa_rad)
    return np.array(errs), np.array(sigs)


def spread(z: np.ndarray) -> tuple[float, float]:
    """(rms, robust 1.4826·median) of normalised absolute errors ``z`` (both 1 for unit Gaussian errors)."""
    return float(np.sqrt(np.mean(z ** 2))), float(np.median(z) / 0.6745)


def fit_floor(err: np.ndarray, sig: np.ndarray, robust: bool) -> float:
    def g(f: float) -> float:
        return spread(err / np.sqrt(sig ** 2 + f ** 2))[1 if robust else 0] - 1.0
    return 0.0 if g(0.0) <= 0 else float(brentq(g, 0.0, np.pi))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=600, help="bearings per scene, estimator and bandwidth")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    rows = []
    for bw in (20, 40, 80):
        e, s = [], []
        for alg in ALGS:
            ea, sa = errors(bw, alg, args.frames)
            e.append(ea)
            s.append(sa)
        e, s = np.concatenate(e), np.concatenate(s)
        shipped = np.deg2rad(MULTIPATH_FLOOR_DEG.get(bw, 0.0))
        z0 = spread(e / s)
        z1 = spread(e / np.sqrt(s ** 2 + shipped ** 2))
        rows.append((bw, len(e), np.rad2deg(np.median(e)), np.rad2deg(np.percentile(e, 90)), np.rad2deg(np.median(s)),
                     z0, np.rad2deg(fit_floor(e, s, True)), np.rad2deg(fit_floor(e, s, False)),
                     MULTIPATH_FLOOR_DEG.get(bw, 0.0), z1))
        print(rows[-1], flush=True)
    lines = [SECTION, "", f"Command: `OMP_NUM_THREADS=1 .venv/bin/python bench/bench_sigma_floor.py --frames "
             f"{args.frames}`. Scenes {', '.join(SCENES)} (walls, reflections), seed 3, estimators "
             f"{', '.join(ALGS)} pooled, window 5 / 1 s. Spread of err/σ as rms / robust (1.4826·MAD); the floor is "
             f"fitted to make each 1. The errors are heavy-tailed (p90 ≈ 2.7x median), so the rms fit is larger; the "
             f"shipped floor is the robust fit.", "",
             "| bandwidth | bearings | median err (°) | p90 err (°) | median σ, no floor (°) | err/σ no floor, rms / "
             "robust | floor fit robust / rms (°) | shipped floor (°) | err/σ with shipped floor, rms / robust |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r[0]} MHz | {r[1]} | {r[2]:.2f} | {r[3]:.2f} | {r[4]:.2f} | {r[5][0]:.1f} / {r[5][1]:.1f} | "
                     f"{r[6]:.2f} / {r[7]:.2f} | {r[8]:.1f} | {r[9][0]:.2f} / {r[9][1]:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if not args.no_write:
        res = ROOT / "bench" / "RESULTS.md"
        old = res.read_text() if res.exists() else ""
        pat = re.compile(re.escape(SECTION) + r".*?(?=\n## |\Z)", re.S)
        res.write_text(pat.sub(text.rstrip("\n"), old) if SECTION in old else old.rstrip("\n") + "\n\n" + text)


if __name__ == "__main__":
    main()
