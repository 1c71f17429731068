"""Accuracy on real router captures: the muTrack campaign's 16 development points, through the CLI chain.

For each router (AP2, AP3, AP5): ``wiros calibrate --import-phase`` (the campaign's per-core offsets); for each
point and router: ``wiros bearings --rx-id AP`` on the capture; per point: ``wiros localize`` on the three routers'
bearings (associated by transmitter MAC + sequence number, since the routers' clocks differ) with ``--summary``.
Scored against the surveyed positions (``truth_dev.csv``), which are used for nothing else:

- bearings: per (point, router) the median AoA over the frames; |error| median and p90 over the 48 pairs;
- positions: per point the summary's median fix; error median and p90 over the 16 points;
- sigma honesty: per router, the robust spread (1.4826 MAD) of err/sigma over every frame's bearing;
- 2-sigma coverage: the fraction of points whose summary ellipse contains the truth.

Rows: a plain covariance beamscan computed here (the reference in the campaign's README), the estimators of the
registry with ``--algo``, and the configurations given with ``--config NAME=ALGO[,window=N]``.

Usage: ``.venv/bin/python bench/bench_real.py [--data DIR] [--algo fft --algo full_svd ...] [--markdown]``.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
ROUTERS = ("AP2", "AP3", "AP5")
# the campaign's geometry (its README, from its localization code): position (m), yaw of the array broadside (deg)
AP_POSES = {"AP2": ((2.675, 0.0), 180.0), "AP3": ((-2.675, 0.0), 0.0), "AP5": ((0.0, -3.625), 90.0)}
SPACING_M = 0.061509
ARRAY = {"name": "mutrack_ula3", "positions_m": [[0, SPACING_M], [0, 0], [0, -SPACING_M]], "chains": [0, 1, 3]}


def data_dir(arg: str | None) -> Path:
    base = Path(arg or os.environ.get("WIROS_DATA") or REPO.parent / "shared" / "data")
    return base / "mutrack_campaign"


def wrap_deg(x):
    return (np.asarray(x, float) + 180.0) % 360.0 - 180.0


def fold_deg(x):
    """ULA fold to [-90, 90]."""
    x = wrap_deg(x)
    return np.where(x > 90, 180 - x, np.where(x < -90, -180 - x, x))


def true_aoa_deg(ap: str, xy) -> float:
    (ax, ay), yaw = AP_POSES[ap]
    return float(fold_deg(np.degrees(np.arctan2(xy[1] - ay, xy[0] - ax)) - yaw))


def wiros(*args) -> str:
    exe = [str(REPO / ".venv" / "bin" / "wiros")] if (REPO / ".venv" / "bin" / "wiros").exists() else \
        [sys.executable, "-m", "wiros"]
    r = subprocess.run(exe + [str(a) for a in args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"wiros {' '.join(map(str, args[:2]))}: {r.stderr.strip()}")
    return r.stdout


def chi2_intersection(aoa_deg: dict[str, float], s_deg: float, endfire_limit_deg: float = 70.0) -> float:
    """Chi-square of the weighted least-squares intersection of one point's router bearings (no truth used):
    sigma_i = s / max(cos(aoa_i), cos(endfire_limit)), the ULA's beam widening toward end-fire."""
    from scipy.optimize import least_squares

    aps = list(aoa_deg)
    aoa = np.array([aoa_deg[a] for a in aps])
    sig = np.radians(s_deg) / np.maximum(np.cos(np.radians(aoa)), np.cos(np.radians(endfire_limit_deg)))

    def res(p):
        out = []
        for ap, a, sg in zip(aps, aoa, sig):
            (ax, ay), yaw = AP_POSES[ap]
            d = np.arctan2(p[1] - ay, p[0] - ax) - np.radians(yaw + a)
            out.append(((d + np.pi) % (2 * np.pi) - np.pi) / sg)
        return np.array(out)

    return 2.0 * min((least_squares(res, x0) for x0 in ([0, 0], [1, 1], [-1, 1], [0, 2], [0, -2])),
                     key=lambda z: z.cost).cost


def self_calibrated_sigma_deg(per_point: list[dict[str, float]]) -> float:
    """The bearing sigma scale s at which the routers' bearings of each point agree as they should: the median
    chi-square of the three-bearing intersections (1 degree of freedom) equals chi2(1)'s median, 0.455. The chi-square
    scales as 1/s^2 (the intersection itself does not depend on a common s), so one evaluation at s = 1 deg suffices.
    Uses the bearings only, never the surveyed truth."""
    c = np.array([chi2_intersection(p, 1.0) for p in per_point])
    return float(np.sqrt(np.median(c) / 0.455))


@dataclass
class Result:
    name: str
    aoa_err_deg: list = field(default_factory=list)           # per (point, router)
    pos_err_m: list = field(default_factory=list)             # per point
    z_by_router: dict = field(default_factory=dict)           # per router: err/sigma of every frame
    inside_2sigma: list = field(default_factory=list)         # per point
    per_point_aoa: list = field(default_factory=list)         # per point: {router: median AoA (deg)}
    err_by_router: dict = field(default_factory=dict)         # per router: signed error of every frame (deg)
    estimates: list = field(default_factory=list)             # per point: (truth xy, estimate xy, covariance)

    def row(self) -> str:
        a, p = np.abs(self.aoa_err_deg), np.asarray(self.pos_err_m)
        spread = " / ".join(f"{1.4826 * np.median(np.abs(z - np.median(z))):.2f}" if len(z) else "-"
                            for z in (np.asarray(self.z_by_router.get(r, [])) for r in ROUTERS))
        cover = f"{np.mean(self.inside_2sigma):.2f}" if self.inside_2sigma else "-"
        pos = f"{np.median(p):.2f} / {np.percentile(p, 90):.2f}" if p.size else "-"
        return (f"| {self.name} | {np.median(a):.1f} / {np.percentile(a, 90):.1f} | {pos} | {spread} | "
                f"{cover} |")


HEADER = ("| method | AoA error median / p90 (deg) | position error median / p90 (m) | "
          "err/sigma spread AP2 / AP3 / AP5 | 2-sigma coverage |\n|---|---|---|---|---|")


def read_truth(root: Path) -> dict[int, tuple[float, float]]:
    with open(root / "truth_dev.csv", newline="") as fh:
        return {int(r["trace"]): (float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)}


def read_offsets(root: Path) -> dict[str, str]:
    with open(root / "calibration" / "phase_offsets_tr1.csv", newline="") as fh:
        return {r["ap_id"]: f"0:{r['core0_rad']},1:{r['core1_rad']},3:{r['core3_rad']}" for r in csv.DictReader(fh)}


def setup(root: Path, tmp: Path) -> tuple[Path, Path, dict[str, Path]]:
    import yaml

    array = tmp / "mutrack_ula3.yaml"
    array.write_text(yaml.safe_dump(ARRAY))
    aps = tmp / "aps.yaml"
    aps.write_text(yaml.safe_dump({"aps": [{"id": ap, "rx_id": ap, "position": list(AP_POSES[ap][0]),
                                            "yaw_deg": AP_POSES[ap][1], "array": str(array)} for ap in ROUTERS]}))
    cals = {}
    for ap, phases in read_offsets(root).items():
        cals[ap] = tmp / f"{ap}.wcal.npz"
        wiros("calibrate", "--import-phase", phases, "--rx-id", ap, "--chan", 6, "--bw", 20, "--array", array,
              "--out", cals[ap])
    return array, aps, cals


def run_wiros(name: str, root: Path, tmp: Path, truth, array: Path, aps: Path, cals, extra: list[str],
              localize_extra: list[str]) -> Result:
    from wiros.bearing.io import read_bearings_csv

    res = Result(name)
    for point, xy in sorted(truth.items()):
        files = []
        res.per_point_aoa.append({})
        for ap in ROUTERS:
            out = tmp / f"{name}_{ap}_{point}.csv"
            wiros("bearings", root / "captures" / f"D1_CSI_2G_20M_{ap}_tr{point}.pcap", "--array", array,
                  "--calibration", cals[ap], "--rx-id", ap, "--rssi-threshold", -200, *extra, "--out", out)
            b = read_bearings_csv(out)
            truth_deg = true_aoa_deg(ap, xy)
            aoa = np.array([x.aoa_deg for x in b])
            res.per_point_aoa[-1][ap] = float(np.median(aoa))
            res.aoa_err_deg.append(float(wrap_deg(np.median(aoa) - truth_deg)))
            res.err_by_router.setdefault(ap, []).extend(wrap_deg(aoa - truth_deg))
            res.z_by_router.setdefault(ap, []).extend(wrap_deg(aoa - truth_deg) / np.array([x.sigma_aoa_deg
                                                                                              for x in b]))
            files += ["--bearings", out]
        summary = tmp / f"{name}_{point}_summary.csv"
        wiros("localize", "--aps", aps, *files, "--out", tmp / f"{name}_{point}_fixes.csv", "--summary", summary,
              *localize_extra)
        with open(summary, newline="") as fh:
            rows = list(csv.DictReader(fh))
        best = max(rows, key=lambda r: int(r["n_fixes"]))
        est = np.array([float(best["x"]), float(best["y"])])
        cov = np.array([[float(best["cov_xx"]), float(best["cov_xy"])], [float(best["cov_xy"]), float(best["cov_yy"])]])
        d = est - np.asarray(xy)
        res.pos_err_m.append(float(np.linalg.norm(d)))
        res.inside_2sigma.append(bool(d @ np.linalg.solve(cov, d) <= 4.0))
        res.estimates.append((np.asarray(xy, float), est, cov))
    return res


def plot(res: Result, out_dir: Path) -> list[Path]:
    """Bearing-error CDF per router and the map (truth, estimates, 2-sigma ellipses) of one configuration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Ellipse, Rectangle

    out_dir.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    for ap in ROUTERS:
        e = np.sort(np.abs(res.err_by_router[ap]))
        ax.plot(e, np.arange(1, e.size + 1) / e.size, label=f"{ap} ({e.size} frames)")
    e = np.sort(np.abs(res.aoa_err_deg))
    ax.plot(e, np.arange(1, e.size + 1) / e.size, "k--", label="per (point, router) median")
    ax.set_xscale("symlog", linthresh=1.0), ax.set_xlim(0, 180), ax.grid(True, alpha=0.3)
    ax.set_xlabel("|AoA error| (deg)"), ax.set_ylabel("CDF"), ax.legend(fontsize=8)
    ax.set_title(f"real captures, {res.name}", fontsize=9)
    fig.tight_layout()
    cdf = out_dir / "real_bearing_cdf.png"
    fig.savefig(cdf, dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(4.6, 5.8))
    ax.add_patch(Rectangle((-2.675, -3.625), 5.35, 7.25, fill=False, color="0.4"))
    for ap, ((x, y), yaw) in AP_POSES.items():
        ax.plot(x, y, "s", color="k", ms=7)
        ax.annotate(ap, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.arrow(x, y, 0.4 * np.cos(np.radians(yaw)), 0.4 * np.sin(np.radians(yaw)), head_width=0.08, color="k")
    for i, (t, e, cov) in enumerate(res.estimates):
        lam, vec = np.linalg.eigh(cov)
        ang = np.degrees(np.arctan2(vec[1, 1], vec[0, 1]))
        ax.add_patch(Ellipse(e, 4 * np.sqrt(lam[1]), 4 * np.sqrt(lam[0]), angle=ang, fill=False, color="tab:blue",
                             alpha=0.6, lw=0.8))
        ax.plot([t[0], e[0]], [t[1], e[1]], color="0.6", lw=0.7)
        ax.plot(*t, "o", color="tab:green", ms=4, label="surveyed" if i == 0 else None)
        ax.plot(*e, "x", color="tab:blue", ms=5, label="wiros localize (2-sigma)" if i == 0 else None)
    ax.set_aspect("equal"), ax.set_xlim(-3.2, 3.2), ax.set_ylim(-4.1, 4.1), ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper center"), ax.set_title(f"16 points, {res.name}", fontsize=9)
    fig.tight_layout()
    mp = out_dir / "real_map.png"
    fig.savefig(mp, dpi=110)
    plt.close(fig)
    return [cdf, mp]


def beamscan_aoa_deg(frames, cal, positions_m: np.ndarray) -> np.ndarray:
    """Plain covariance beamscan per frame: R = sum over subcarriers of h h^H, P(theta) = a^H R a, argmax."""
    from wiros.bearing.errors import BearingError
    from wiros.bearing.preprocess import preprocess
    from wiros.convention import steering_vector

    grid = np.radians(np.linspace(-90, 90, 361))
    out = []
    for f in frames:
        try:
            p = preprocess(f, cal, rx_allowed=np.array([True, True, False, True]))
        except BearingError:
            continue
        if p.rx_chains.tolist() != [0, 1, 3]:
            continue
        h = p.csi[:, :, 0]
        r = h.T @ h.conj()
        a = steering_vector(positions_m, grid, float(np.mean(p.freqs_hz)))         # (G, M)
        power = np.einsum("gm,mn,gn->g", a.conj(), r, a).real
        out.append(np.degrees(grid[int(np.argmax(power))]))
    return np.array(out)


def run_beamscan(root: Path, truth, cals) -> Result:
    from wiros.bearing.calibration import load_calibration
    from wiros.csi.capture import iter_frames

    res = Result("plain covariance beamscan (reference)")
    pos = np.array(ARRAY["positions_m"], float)
    for point, xy in sorted(truth.items()):
        rows = []
        for ap in ROUTERS:
            cal = load_calibration(cals[ap])
            frames = list(iter_frames(root / "captures" / f"D1_CSI_2G_20M_{ap}_tr{point}.pcap", rx_id=ap))
            med = float(np.median(beamscan_aoa_deg(frames, cal, pos)))
            res.aoa_err_deg.append(float(wrap_deg(med - true_aoa_deg(ap, xy))))
            (ax, ay), yaw = AP_POSES[ap]
            rows.append((np.array([ax, ay]), np.radians(yaw + med)))
        # least-squares intersection of the three lines
        A = np.array([[-np.sin(b), np.cos(b)] for _, b in rows])
        rhs = np.array([A[i] @ p for i, (p, _) in enumerate(rows)])
        est = np.linalg.lstsq(A, rhs, rcond=None)[0]
        res.pos_err_m.append(float(np.linalg.norm(est - np.asarray(xy))))
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="shared data directory (default: $WIROS_DATA or ../shared/data)")
    ap.add_argument("--config", action="append", default=[],
                    help="NAME=bearings flags|localize flags, e.g. 'full_svd=--algo full_svd|--associate time'")
    ap.add_argument("--no-beamscan", action="store_true")
    ap.add_argument("--plots", default=None, metavar="DIR", help="write the CDF and map figures of the last config")
    args = ap.parse_args()
    root = data_dir(args.data)
    if not (root / "truth_dev.csv").exists():
        print(f"bench_real: {root}/truth_dev.csv not found; set WIROS_DATA", file=sys.stderr)
        return 2
    from tqdm import tqdm

    truth = read_truth(root)
    configs = args.config or ["wiros defaults="]
    rows = []
    with tempfile.TemporaryDirectory() as t:
        tmp = Path(t)
        array, aps, cals = setup(root, tmp)
        if not args.no_beamscan:
            rows.append(run_beamscan(root, truth, cals).row())
        for spec in tqdm(configs, desc="configs", disable=None):
            name, _, flags = spec.partition("=")
            bflags, _, lflags = flags.partition("|")
            res = run_wiros(name, root, tmp, truth, array, aps, cals, bflags.split(), lflags.split())
            rows.append(res.row())
            if args.plots and spec == configs[-1]:
                print("figures:", *plot(res, Path(args.plots)))
            print(rows[-1], f"(self-calibrated sigma scale from router agreement: "
                            f"{self_calibrated_sigma_deg(res.per_point_aoa):.1f} deg)", flush=True)
    print(HEADER)
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
