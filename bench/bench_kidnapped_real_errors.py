"""The kidnapped localizer under real-world bearing errors (issue #15): the simulator's ``kidnapped`` room (4 APs,
5 x 10 m), AP-side bearings from geometry plus an error model (apps/kidnapped/synthetic.py), no kidnap, 120 s.

Per seed: snapshot median error (fixes every 0.5 s), track median error (after 5 s), false "lost" events; pooled per
model: the fraction of outputs whose reported 2-sigma ellipse (chi-square 2 dof <= 6.18) holds the truth.
"before" = the former defaults (snapshot from each AP's latest bearing, every bearing weighted as independent;
track covariance = the smoother's marginal alone); "no link bias" = the defaults without the per-link bias
calibration (``link_bias: none``); "after" = the current defaults; "odometry" = the defaults with the run's wheel
odometry given to track mode (``wiros localize --odom``; the packaged odometry sigmas, ~4-10x looser than the
simulated odometry's); "odometry_sim_sigmas" = the same with the sigmas of the simulated odometry
(:func:`wiros_slam.synthetic.odometry_config`, derived from its noise model). Bearings are bias-corrected as ``wiros localize``
does (:func:`kidnapped.linkbias.calibrate_bearings` with the mode's setting). Seeds 0-4 were looked at while
choosing; 5-9 are held out.

    .venv/bin/python bench/bench_kidnapped_real_errors.py [--seeds 10] [--variants before,no_link_bias,after]
        [--variants after,odometry,odometry_sim_sigmas]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from kidnapped.config import LocalizerConfig
from kidnapped.linkbias import calibrate_bearings
from kidnapped.snapshot import snapshot_batch
from kidnapped.synthetic import HEAVY_TAILED, make_run
from kidnapped.track import track_batch
from wiros.sim.motion import OdometryNoise
from wiros_slam.synthetic import odometry_config

CHI2_2DOF_2SIGMA = 6.18
BEFORE = dict(per_ap="latest", per_ap_weight="each", track_cov_floor="none", link_bias="none")
#: the simulated odometry's sigmas: the scene drives 0.5 m/s, odometry every 0.02 s, a keyframe every 0.2 s
SIM_ODOMETRY = odometry_config(OdometryNoise(), speed_mps=0.5, odom_dt_s=0.02, kf_dist_m=0.1)
VARIANTS = {"before": BEFORE, "no_link_bias": dict(link_bias="none"), "after": {}, "odometry": {},
            "odometry_sim_sigmas": SIM_ODOMETRY}
WITH_ODOMETRY = ("odometry", "odometry_sim_sigmas")


def inside_2sigma(err: np.ndarray, cov: np.ndarray) -> np.ndarray:
    ok = np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(err).all(axis=1)
    z = np.einsum("ni,nij,nj->n", err[ok], np.linalg.inv(cov[ok]), err[ok])
    return z <= CHI2_2DOF_2SIGMA


def run(seed: int, errors: str, cfg: LocalizerConfig, odometry: bool = False) -> dict:
    r = make_run(seed, errors=errors, t_kidnap_s=1e9)
    ep = np.arange(2.0, 120.0, 0.5)
    s = snapshot_batch(r.aps, calibrate_bearings(r.aps, r.bearings, cfg.for_mode("snapshot")), ep, cfg)
    ok = np.isfinite(s.xy[:, 0])
    es = s.xy[ok] - r.truth_xy(ep[ok])
    tr = track_batch(r.aps, calibrate_bearings(r.aps, r.bearings, cfg.for_mode("track")), cfg,
                     r.odom if odometry else None)
    m = tr.t > 5.0
    et = tr.xy[m] - r.truth_xy(tr.t[m])
    return {"bearing_med_deg": float(np.degrees(np.median(r.abs_error_rad))),
            "snap_med": float(np.median(np.linalg.norm(es, axis=1))),
            "snap_in": inside_2sigma(es, s.cov[ok]),
            "track_med": float(np.median(np.linalg.norm(et, axis=1))),
            "track_in": inside_2sigma(et, tr.cov[m]), "lost": len(tr.lost_times)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--variants", default="before,no_link_bias,after", help=f"comma-separated, of {sorted(VARIANTS)}")
    args = ap.parse_args(argv)
    unknown = set(args.variants.split(",")) - set(VARIANTS)
    if unknown:
        ap.error(f"unknown variants {sorted(unknown)}; known: {sorted(VARIANTS)}")
    rows = ["| error model | variant | seeds | bearing median (deg) | snapshot median per seed (m) | "
            "track median per seed (m) | false lost | 2-sigma coverage snapshot / track |",
            "|---|---|---|---|---|---|---|---|"]
    for errors in ("wiros_real", HEAVY_TAILED):
        for name in args.variants.split(","):
            cfg = LocalizerConfig(**VARIANTS[name])
            for seeds, label in ((range(0, min(5, args.seeds)), "0-4"), (range(5, args.seeds), f"5-{args.seeds - 1}")):
                if not len(seeds):
                    continue
                res = [run(s, errors, cfg, name in WITH_ODOMETRY) for s in seeds]
                snap = " ".join(f"{x['snap_med']:.2f}" for x in res)
                track = " ".join(f"{x['track_med']:.2f}" for x in res)
                cs = np.mean(np.concatenate([x["snap_in"] for x in res]))
                ct = np.mean(np.concatenate([x["track_in"] for x in res]))
                bm = np.median([x["bearing_med_deg"] for x in res])
                rows.append(f"| {errors} | {name} | {label} | {bm:.1f} | {snap} | {track} | "
                            f"{sum(x['lost'] for x in res)} | {cs:.2f} / {ct:.2f} |")
                print(rows[-1], flush=True)
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
