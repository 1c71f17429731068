"""SLAM on the synthetic office loop under the real bearing-error model (issue #15), beside the heavy-tailed model.

For each error model (``heavy_tailed``: the synthetic run's default i.i.d. Gaussian core + 10 % outliers;
``wiros_real``: :meth:`wiros.sim.bearing_errors.BearingErrorModel.wiros_real`, per-link bias, heavy tails,
correlation over metres of travel, ULA folds and mirror flips) and each seed, one lap of the 200 m office loop with
6 unknown APs (:func:`wiros_slam.synthetic.make_run`; AoA only: robot-side and AP-side AoA, no AoD), reports:

- ATE of the odometry and of SLAM's keyframes (RMSE, no alignment), their ratio (gain), the AP median error;
- the same after a rigid alignment of SLAM's keyframes onto the truth (the map's shape without its global
  rotation about the start, which only the odometry holds), and that rotation;
- the iSAM2 update median;
- 2-sigma coverage: the fraction of outputs whose truth lies inside the reported 2-sigma ellipse
  (chi-square, 2 dof, <= 6.18) -- for the final keyframe poses sampled every ~2 s and for the APs, pooled per model.

Seeds 0-2 are the ones the back end's settings were chosen on; 3-5 are held out. The back end gets the odometry
sigmas of the simulated odometry (:func:`wiros_slam.synthetic.odometry_config`; ``--default-odometry``: the packaged
ones, ~4-10x looser, which make every covariance too wide to score coverage).

    .venv/bin/python bench/bench_slam_real_errors.py [--seeds 0 1 2 3 4 5] [--models heavy_tailed wiros_real]
        [--variant after|before] [--laps 1] [--default-odometry]
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from wiros_slam import ApSpec, SlamBackend, SlamConfig
from wiros_slam.synthetic import SyntheticRun, aligned_errors_m, ate_rmse_m, make_run, odometry_config

CHI2_2DOF_2SIGMA = 6.18          # P(chi2_2 <= 6.18) = 0.9545, the 2-sigma probability of a 1-D Gaussian
TUNING_SEEDS = (0, 1, 2)
POSE_SAMPLE_S = 2.0


@dataclass
class RunScore:
    """The figures of one (model, seed) run."""

    model: str
    seed: int
    ate_odom_m: float
    ate_m: float
    ap_median_m: float
    ap_max_m: float
    n_aps: int
    update_median_ms: float
    pose_inside: int
    pose_n: int
    ap_inside: int
    ap_n: int
    wall_s: float
    ate_aligned_m: float = float("nan")
    ap_median_aligned_m: float = float("nan")
    rotation_deg: float = float("nan")

    @property
    def gain(self) -> float:
        return self.ate_odom_m / self.ate_m


def variant_config(variant: str, matched_odometry: bool = True) -> SlamConfig:
    """``after``: the back end's defaults; ``before``: as before issue #15's changes
    (:meth:`SlamConfig.before_issue15`). Both with the odometry sigmas of the simulated odometry
    (:func:`wiros_slam.synthetic.odometry_config`) unless ``matched_odometry`` is False."""
    odom = odometry_config() if matched_odometry else {}
    if variant == "after":
        return SlamConfig(**odom)
    if variant == "before":
        return SlamConfig.before_issue15(**odom)
    raise ValueError(f"unknown variant {variant!r}")


def drive(run: SyntheticRun, cfg: SlamConfig) -> SlamBackend:
    """Feed a synthetic run's odometry and bearings to a fresh back end (unknown APs) and flush it."""
    aps = [ApSpec(a.id, a.rx_id, a.mac, array_linear=a.array_linear) for a in run.aps]
    be = SlamBackend(aps, run.robot_id, run.robot_mac, cfg)
    bi = 0
    for t, p in zip(run.odom.t, run.odom.poses):
        while bi < len(run.bearings) and run.bearings[bi].t <= t:
            be.add_bearing(run.bearings[bi])
            bi += 1
        be.add_odometry(float(t), *map(float, p))
    be.flush()
    return be


def chi2_xy(err_xy: np.ndarray, cov_xy: np.ndarray) -> float:
    """Squared Mahalanobis distance of a 2-D error under a 2x2 covariance (inf if singular)."""
    try:
        return float(err_xy @ np.linalg.solve(cov_xy, err_xy))
    except np.linalg.LinAlgError:
        return float("inf")


def coverage(run: SyntheticRun, be: SlamBackend) -> tuple[int, int, int, int]:
    """(poses inside 2-sigma, poses sampled, APs inside, APs estimated); poses every ~POSE_SAMPLE_S s."""
    kt, kp = be.keyframes()
    picks, last = [], -np.inf
    for k, t in enumerate(kt):
        if t - last >= POSE_SAMPLE_S:
            picks.append(k)
            last = t
    truth = run.truth.pose_at(kt[picks])[:, :2]
    covs = be.keyframe_position_covariances(picks)
    inside = sum(chi2_xy(kp[k, :2] - g, c) <= CHI2_2DOF_2SIGMA for k, g, c in zip(picks, truth, covs))
    est = be.ap_estimates()
    ap_in = 0
    for a in run.aps:
        if a.id in est:
            xy, _, cov_w = est[a.id][0], est[a.id][1], be.ap_position_covariance(a.id)
            ap_in += chi2_xy(xy - a.xy_m, cov_w) <= CHI2_2DOF_2SIGMA
    return int(inside), len(picks), int(ap_in), len(est)


def score(model: str, seed: int, cfg: SlamConfig, laps: float = 1.0) -> RunScore:
    """Run and score one (model, seed)."""
    run = make_run(seed, errors=model, loops=laps)
    t0 = time.perf_counter()
    be = drive(run, cfg)
    wall = time.perf_counter() - t0
    kt, kp = be.keyframes()
    est = be.ap_estimates()
    errs = [float(np.linalg.norm(est[a.id][0] - a.xy_m)) if a.id in est else np.inf for a in run.aps]
    p_in, p_n, a_in, a_n = coverage(run, be)
    ate_al, rot_deg, ap_al = aligned_errors_m(kt, kp[:, :2], run.truth, {k: v[0] for k, v in est.items()},
                                              {a.id: a.xy_m for a in run.aps})
    errs_al = [ap_al.get(a.id, np.inf) for a in run.aps]
    return RunScore(model, seed, ate_rmse_m(run.odom.t, run.odom.poses[:, :2], run.truth),
                    ate_rmse_m(kt, kp[:, :2], run.truth), float(np.median(errs)), float(np.max(errs)), len(est),
                    float(np.median(be.update_times_s) * 1e3), p_in, p_n, a_in, a_n, wall,
                    ate_al, float(np.median(errs_al)), rot_deg)


def table(rows: list[RunScore], variant: str) -> str:
    """Markdown table: one row per run, then pooled coverage per model and seed split."""
    out = ["| variant | model | seed | odom ATE m | SLAM ATE m | gain | AP median m | AP max m | APs | "
           "aligned: ATE m / AP median m / rotation ° | update median ms | pose 2σ cover | AP 2σ cover | wall s |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        held = "" if r.seed in TUNING_SEEDS else " (held out)"
        out.append(f"| {variant} | {r.model} | {r.seed}{held} | {r.ate_odom_m:.2f} | {r.ate_m:.3f} | {r.gain:.1f}x | "
                   f"{r.ap_median_m:.3f} | {r.ap_max_m:.2f} | {r.n_aps}/6 | "
                   f"{r.ate_aligned_m:.3f} / {r.ap_median_aligned_m:.3f} / {r.rotation_deg:+.2f} | "
                   f"{r.update_median_ms:.2f} | "
                   f"{r.pose_inside}/{r.pose_n} | {r.ap_inside}/{r.ap_n} | {r.wall_s:.0f} |")
    for model in dict.fromkeys(r.model for r in rows):
        for name, sel in (("seeds 0-2", lambda s: s in TUNING_SEEDS), ("held out 3-5", lambda s: s not in TUNING_SEEDS),
                          ("all", lambda s: True)):
            rs = [r for r in rows if r.model == model and sel(r.seed)]
            if not rs:
                continue
            pi, pn = sum(r.pose_inside for r in rs), sum(r.pose_n for r in rs)
            ai, an = sum(r.ap_inside for r in rs), sum(r.ap_n for r in rs)
            ok = sum(r.gain >= 6.0 and r.ap_median_m <= 0.5 for r in rs)
            out.append(f"| {variant} | {model} | **{name}** | | | min {min(r.gain for r in rs):.1f}x | "
                       f"max {max(r.ap_median_m for r in rs):.3f} | | | max {max(r.ate_aligned_m for r in rs):.3f} / "
                       f"{max(r.ap_median_aligned_m for r in rs):.3f} | | **{pi / max(pn, 1):.2f}** ({pi}/{pn}) | "
                       f"**{ai / max(an, 1):.2f}** ({ai}/{an}) | {ok}/{len(rs)} seeds meet 6x and 0.5 m |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(6)))
    ap.add_argument("--models", nargs="+", default=["heavy_tailed", "wiros_real"])
    ap.add_argument("--variant", choices=("after", "before"), default="after")
    ap.add_argument("--laps", type=float, default=1.0)
    ap.add_argument("--default-odometry", action="store_true",
                    help="the packaged odometry sigmas instead of those of the simulated odometry")
    args = ap.parse_args(argv)
    cfg = variant_config(args.variant, not args.default_odometry)
    rows = []
    for model in args.models:
        for seed in args.seeds:
            r = score(model, seed, cfg, args.laps)
            rows.append(r)
            print(f"{model} seed {seed}: odom {r.ate_odom_m:.2f} m, SLAM {r.ate_m:.3f} m ({r.gain:.1f}x), AP median "
                  f"{r.ap_median_m:.3f} m (max {r.ap_max_m:.2f}), cover pose {r.pose_inside}/{r.pose_n} AP "
                  f"{r.ap_inside}/{r.ap_n}, aligned ATE {r.ate_aligned_m:.3f} m AP median {r.ap_median_aligned_m:.3f} m "
                  f"rotation {r.rotation_deg:+.2f}°, update {r.update_median_ms:.2f} ms, {r.wall_s:.0f} s", flush=True)
    print()
    print(table(rows, args.variant))
    return 0


if __name__ == "__main__":
    sys.exit(main())
