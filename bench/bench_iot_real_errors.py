"""IoT mapping under real bearing errors (issue #15): wiros' mapper before/after beside a plain baseline.

    .venv/bin/python bench/bench_iot_real_errors.py [--seeds 0-9] [--before-rev bd4fbe8] [--devices] [--until-s S]

For each error model (``heavy_tailed``: what the tests used; ``wiros_real``: the model fitted to the real WiROS
recording) and seed, :func:`iot_mapping.synthetic.make_run` draws the ``iot`` scene's run (3 devices in a 10 x 5 m
room plus the far no-parallax device); three mappers triangulate it:

- ``baseline``: a plain robust least-squares intersection of every bearing ray (scipy ``least_squares``,
  ``soft_l1`` with ``f_scale`` = the reported bearing sigma, started at the linear ray intersection; covariance
  ``(JᵀJ)⁻¹`` of the sigma-normalised residuals);
- ``before``: :func:`iot_mapping.mapper.map_devices` as of ``--before-rev`` (read with ``git show``, imported
  under another name; nothing in the checkout changes);
- ``after``: today's :func:`iot_mapping.mapper.map_devices` with the packaged config.

Per seed: the median and the worst of the three room devices' position errors (an unresolved device counts as
infinitely wrong), the worst device's reported 1-sigma (largest covariance axis) and how many devices' reported
2-sigma ellipse holds the truth (Mahalanobis² ≤ 6.18, the chi² 2-dof quantile of 95.45 %); pooled coverage per
half (seeds 0-4: the method was chosen on these; 5-9: held out), with the pooled median error and the NEES
(Mahalanobis², expectation 2 for an honest 2-D covariance). ``--devices`` also prints every device row.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CHI2_2DOF_2SIGMA = 6.18
BEFORE_REV = "bd4fbe8"
MODELS = ("heavy_tailed", "wiros_real")


@dataclass
class DeviceResult:
    mac: str
    error_m: float          # inf when unresolved
    sigma_max_m: float      # largest covariance axis (nan when unresolved)
    covered: bool           # truth inside the reported 2-sigma ellipse
    nees: float             # Mahalanobis² of the error under the reported covariance (expectation 2); inf unresolved


def baseline_fix(origins_m: np.ndarray, world_rad: np.ndarray, sigma_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Plain robust intersection of bearing rays: (xy, 2x2 covariance)."""
    u = np.stack([np.cos(world_rad), np.sin(world_rad)], 1)
    nrm = np.stack([-u[:, 1], u[:, 0]], 1)
    p0 = np.linalg.solve(nrm.T @ nrm + 1e-9 * np.eye(2), (nrm * (nrm * origins_m).sum(1, keepdims=True)).sum(0))

    def resid(p: np.ndarray) -> np.ndarray:
        d = p[None, :] - origins_m
        return ((np.arctan2(d[:, 1], d[:, 0]) - world_rad + np.pi) % (2 * np.pi) - np.pi) / sigma_rad

    sol = least_squares(resid, p0, loss="soft_l1", f_scale=1.0)
    jac = sol.jac
    return sol.x, np.linalg.inv(jac.T @ jac)


def _load_before(rev: str):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:apps/iot_mapping/mapper.py"], check=True,
                         capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "iot_mapper_before.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("iot_mapper_before", path)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    sys.modules[spec.name] = mod                # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def _score(mac: str, xy: np.ndarray | None, cov: np.ndarray | None, truth: np.ndarray) -> DeviceResult:
    if xy is None or cov is None or not np.all(np.isfinite(xy)):
        return DeviceResult(mac, math.inf, math.nan, False, math.inf)
    e = np.asarray(xy, float) - truth
    try:
        m2 = float(e @ np.linalg.solve(cov, e))
    except np.linalg.LinAlgError:
        m2 = math.inf
    return DeviceResult(mac, float(np.linalg.norm(e)), float(math.sqrt(max(np.linalg.eigvalsh(cov).max(), 0.0))),
                        m2 <= CHI2_2DOF_2SIGMA, m2)


def run_mappers(run, before_mod, after_mod, cfg_after) -> dict[str, tuple[list[DeviceResult], bool, float]]:
    """Per method: the room devices' results, whether the far device stayed unresolved, runtime (s)."""
    out = {}
    poses = run.poses
    for name, mod, cfg in (("before", before_mod, before_mod.MapperConfig()), ("after", after_mod, cfg_after)):
        t0 = time.perf_counter()
        devs = {d.mac: d for d in mod.map_devices(poses, run.bearings, run.robot_id, cfg)}
        dt = time.perf_counter() - t0
        res = [_score(m, None if devs[m].status != "ok" else np.array([devs[m].x, devs[m].y]), devs[m].cov, xy)
               for m, xy in run.devices.items()]
        far_ok = run.far_mac is None or devs[run.far_mac.lower()].status != "ok"
        out[name] = (res, far_ok, dt)
    t0 = time.perf_counter()
    res = []
    for mac, xy in run.devices.items():
        bs = [b for b in run.bearings if b.txmac.lower() == mac]
        at = after_mod.interpolate_poses(poses, np.array([b.t for b in bs]))
        world = at[:, 2] + np.array([b.aoa_rad for b in bs])
        sig = np.array([b.sigma_aoa_rad for b in bs])
        p, cov = baseline_fix(at[:, :2], world, sig)
        res.append(_score(mac, p, cov, xy))
    out["baseline"] = (res, False, time.perf_counter() - t0)
    return out


def _parse_seeds(text: str) -> list[int]:
    if "-" in text:
        a, b = text.split("-")
        return list(range(int(a), int(b) + 1))
    return [int(s) for s in text.split(",")]


def _fmt_m(v: float) -> str:
    return "unres." if not math.isfinite(v) else f"{v:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-9", help="seeds, '0-9' or '0,3,5' (default 0-9)")
    ap.add_argument("--before-rev", default=BEFORE_REV, help=f"git revision of the 'before' mapper ({BEFORE_REV})")
    ap.add_argument("--models", default=",".join(MODELS), help="error models, comma-separated")
    ap.add_argument("--devices", action="store_true", help="also print every device row")
    ap.add_argument("--until-s", type=float, default=None,
                    help="only the bearings of the first S seconds (16: the first 8 m straight leg only)")
    args = ap.parse_args(argv)

    from iot_mapping import mapper as after_mod
    from iot_mapping.synthetic import make_run
    from wiros.io import read_yaml
    from wiros.resources import packaged_config

    cfg_after = after_mod.MapperConfig.from_dict((read_yaml(packaged_config("iot_mapper.yaml")) or {}).get("mapper"))
    before_mod = _load_before(args.before_rev)
    seeds = _parse_seeds(args.seeds)
    methods = ("baseline", "before", "after")
    lines = []
    for model in args.models.split(","):
        results = {}
        for seed in seeds:
            run = make_run(seed, model)
            if args.until_s is not None:
                run.bearings = [b for b in run.bearings if b.t <= args.until_s]
            results[seed] = run_mappers(run, before_mod, after_mod, cfg_after)
        lines += [f"\n**{model}**\n",
                  "| seed | " + " | ".join(f"{m} median / worst m" for m in methods)
                  + " | before / after: worst device's 1-sigma m | 2-sigma holds truth: "
                  + " / ".join(methods) + " | far device unresolved: before / after |",
                  "|---|" + "---|" * (len(methods) + 3)]
        for seed in seeds:
            r = results[seed]
            cells = []
            for m in methods:
                errs = [d.error_m for d in r[m][0]]
                cells.append(f"{_fmt_m(float(np.median(errs)))} / {_fmt_m(max(errs))}")
            worst = {m: max(r[m][0], key=lambda d: d.error_m) for m in ("before", "after")}
            sig = " / ".join(_fmt_m(worst[m].sigma_max_m) for m in ("before", "after"))
            cov = " / ".join(f"{sum(d.covered for d in r[m][0])}/{len(r[m][0])}" for m in methods)
            far = " / ".join("yes" if r[m][1] else "NO" for m in ("before", "after"))
            lines.append(f"| {seed} | " + " | ".join(cells) + f" | {sig} | {cov} | {far} |")
        for label, part in (("seeds 0-4 (chosen on)", [s for s in seeds if s <= 4]),
                            ("seeds 5-9 (held out)", [s for s in seeds if s >= 5])):
            if not part:
                continue
            cells = []
            for m in methods:
                meds = [float(np.median([d.error_m for d in results[s][m][0]])) for s in part]
                worsts = [max(d.error_m for d in results[s][m][0]) for s in part]
                cells.append(f"max {_fmt_m(max(meds))} / max {_fmt_m(max(worsts))}")
            covs = []
            for m in methods:
                flags = [d.covered for s in part for d in results[s][m][0]]
                covs.append(f"{np.mean(flags):.2f}")
            lines.append(f"| **{label}** | " + " | ".join(cells) + " | | " + " / ".join(covs) + " | |")
        for label, part in (("seeds 0-4", [s for s in seeds if s <= 4]), ("seeds 5-9", [s for s in seeds if s >= 5]),
                            ("all seeds", seeds)):
            if not part:
                continue
            cells = []
            for m in methods:
                devs = [d for s in part for d in results[s][m][0]]
                nees = np.array([d.nees for d in devs])
                cells.append(f"{m}: pooled median error {np.median([d.error_m for d in devs]):.2f} m, "
                             f"2-sigma coverage {np.mean([d.covered for d in devs]):.2f}, NEES median "
                             f"{np.median(nees):.2f} / mean {np.mean(nees):.2f}")
            lines.append(f"\n{label}: " + "; ".join(cells))
        rt = {m: np.mean([results[s][m][2] for s in seeds]) for m in methods}
        lines.append("\nmean runtime per run (s): " + ", ".join(f"{m} {rt[m]:.2f}" for m in methods))
        if args.devices:
            lines += ["", "| seed | method | mac | error m | 1-sigma max m | covered |", "|---|---|---|---|---|---|"]
            for seed in seeds:
                for m in methods:
                    for d in results[seed][m][0]:
                        lines.append(f"| {seed} | {m} | {d.mac} | {_fmt_m(d.error_m)} | {_fmt_m(d.sigma_max_m)} | "
                                     f"{d.covered} |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
