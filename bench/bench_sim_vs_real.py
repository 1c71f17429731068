"""Simulator vs real room: bearing-error statistics of the muTrack room simulated (scene ``mutrack_room``) and
measured (the campaign's 16 development points, three RT-AC86U routers), through the same bearing pipeline.

Both sides go through the same chain: nexmon pcap -> ``wiros.csi.capture.iter_frames(path, rx_id=AP)`` ->
``BearingPipeline(array, "full_svd", calibrations, rssi_threshold_dbm=-200, window=1)``, the campaign's 3-core
lambda/2 ULA (cores 0, 1, 3), 2.4 GHz channel 6, 20 MHz.

- real: ``captures/D1_CSI_2G_20M_<AP>_tr<N>.pcap``, calibration ``wiros calibrate --import-phase`` from
  ``calibration/phase_offsets_tr1.csv``, truth from ``truth_dev.csv`` and the README's AP poses;
- sim: ``Simulator(mutrack_room)`` with the campaign ULA substituted for the scene's preset array (see the scene's
  notes), each router tuned with core mask 0b1011 (cores 0, 1, 3, as the real routers), ``--duration`` s of the 16
  phones at 10 frames/s, ``Simulator.datagrams`` -> pcap. Calibration: the simulator's *true* per-chain offsets
  (``Simulator.true_offsets``: phase at the centre frequency and cable delay) imported with the same
  ``wiros calibrate --import-phase ... --import-delay-ns`` call, i.e. a perfect calibration; truth from
  ``Simulator.ground_truth`` (the scene's routers sit 5 cm inside their walls).

Per (point, AP) link: the signed per-frame errors ``wrap(aoa - truth)`` (truth folded into the ULA's front
half-plane). Statistics: |per-link median error| median / p90, per-frame |error| median / p90, per-link bias spread
(std over links of the signed per-link median), within-link spread (median over links of the std of the link's frame
errors), fraction of frames > 20 deg off, lag-1 autocorrelation of the within-link deviations (median over links),
and "flip pairs": (link, core) pairs where >= 10 % of the frames' core-vs-core-0 phase sits > 90 deg from the link's
circular median (the README reports 14 of 96 on the real captures).

Then a simulator realism sweep (nothing in the estimators changes): wall reflection coefficient, reflection order,
and furniture as short reflecting, attenuating segments (random seeded layouts, pooled over ``--layouts``); two
rows beyond multipath (a residual calibration error, antenna positions off the nominal ULA) size what else is
missing. Score: ``|median_sim - median_real| + |p90_sim - p90_real|`` of the per-link |median error| (deg); the
real's 48 links leave wide 95 % bootstrap intervals on both, so "best" is, among the settings whose median and p90
both fall inside them, the lowest KS distance of the per-link |median error| distributions (ties: lowest score).

Writes docs/img/sim_vs_real_cdf.png (CDFs of per-frame and per-link |error|: real, sim default, sim best) unless
``--no-plot``. Run: ``.venv/bin/python bench/bench_sim_vs_real.py [--data DIR] [--quick] [--markdown]``.
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse       # noqa: E402
import copy           # noqa: E402
import csv            # noqa: E402
import subprocess     # noqa: E402
import sys            # noqa: E402
import tempfile       # noqa: E402
import time           # noqa: E402
from dataclasses import dataclass  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np    # noqa: E402
import yaml           # noqa: E402

REPO = Path(__file__).resolve().parents[1]
ROUTERS = ("AP2", "AP3", "AP5")
AP_POSES = {"AP2": ((2.675, 0.0), 180.0), "AP3": ((-2.675, 0.0), 0.0), "AP5": ((0.0, -3.625), 90.0)}
SPACING_M = 0.061509                                  # lambda/2 at 2.437 GHz
ARRAY = {"name": "mutrack_ula3", "positions_m": [[0, SPACING_M], [0, 0], [0, -SPACING_M]], "chains": [0, 1, 3]}
# the simulator gives array row m to CSI chain m: rows 0, 1, 3 are the ULA, row 2 is a placeholder whose core the
# routers' core mask drops
SIM_ARRAY_POS = [[0, SPACING_M], [0, 0], [0, -2 * SPACING_M], [0, -SPACING_M]]
CORE_MASK = 0b1011
CORES = (0, 1, 3)
ROOM_HALF = (2.675, 3.625)
PNG = REPO / "docs" / "img" / "sim_vs_real_cdf.png"


def wrap_deg(x):
    return (np.asarray(x, float) + 180.0) % 360.0 - 180.0


def fold_deg(x):
    x = wrap_deg(x)
    return np.where(x > 90, 180 - x, np.where(x < -90, -180 - x, x))


def wiros(*args) -> str:
    exe = REPO / ".venv" / "bin" / "wiros"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "wiros"]
    r = subprocess.run(cmd + [str(a) for a in args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"wiros {' '.join(map(str, args[:2]))}: {r.stderr.strip()}")
    return r.stdout


def import_cal(out: Path, rx_id: str, array_yaml: Path, phase: dict[int, float],
               delay_ns: dict[int, float] | None = None) -> Path:
    args = ["calibrate", "--import-phase", ",".join(f"{c}:{v!r}" for c, v in phase.items()), "--rx-id", rx_id,
            "--chan", 6, "--bw", 20, "--array", array_yaml, "--out", out]
    if delay_ns:
        args[3:3] = ["--import-delay-ns", ",".join(f"{c}:{v!r}" for c, v in delay_ns.items())]
    wiros(*args)
    return out


# ---------------------------------------------------------------------------------------------------------------
# one run: frames -> per-link errors

@dataclass
class Link:
    err_deg: np.ndarray          # signed per-frame errors, time order
    flips: tuple[float, ...]     # per non-reference core: fraction of frames ~pi off the link's main phase cluster


def flip_fractions(frames) -> tuple[float, ...]:
    """Per core 1, 3: fraction of frames whose phase vs core 0 (subcarriers |k| 1..26) is > 90 deg off the
    link's circular median (a calibration and the common phase cancel in the ratio)."""
    k = np.r_[-26:0, 1:27] + 32
    rel = []
    for f in frames:
        if not all(f.valid[c, 0] for c in CORES):
            continue
        h = f.csi[k, :, 0]
        rel.append([np.angle(np.sum(h[:, c] * np.conj(h[:, 0]))) for c in CORES[1:]])
    if len(rel) < 5:
        return tuple(float("nan") for _ in CORES[1:])
    rel = np.array(rel)
    out = []
    for col in rel.T:
        z = np.exp(1j * col)
        centre = np.angle(np.mean(z))                     # refine once on the frames near it (robust to flips)
        near = np.abs(wrap_deg(np.degrees(col - centre))) < 90
        if near.any():
            centre = np.angle(np.mean(z[near]))
        out.append(float(np.mean(np.abs(wrap_deg(np.degrees(col - centre))) > 90)))
    return tuple(out)


def bearings(frames, array, cal_path: Path):
    from wiros.bearing import BearingPipeline
    from wiros.bearing.calibration import CalibrationStore, load_calibration

    pipe = BearingPipeline(array, "full_svd", CalibrationStore([load_calibration(cal_path)]),
                           rssi_threshold_dbm=-200, window=1)
    out = pipe.run(frames)
    return out, pipe.drops


def links_from(frames_by_mac: dict, truth_by_mac: dict, array, cal_path: Path, drops: dict) -> dict[str, Link]:
    out = {}
    for mac, frames in frames_by_mac.items():
        if mac not in truth_by_mac:
            continue
        bs, d = bearings(frames, array, cal_path)
        for k, v in d.items():
            drops[k] = drops.get(k, 0) + v
        if not bs:
            continue
        aoa = np.array([b.aoa_deg for b in sorted(bs, key=lambda b: b.t)])
        out[mac] = Link(wrap_deg(aoa - truth_by_mac[mac]), flip_fractions(frames))
    return out


def by_mac(frames) -> dict[str, list]:
    out: dict[str, list] = {}
    for f in frames:
        out.setdefault(str(f.txmac).lower(), []).append(f)
    return out


def run_real(root: Path, tmp: Path, array, array_yaml: Path) -> tuple[dict, dict]:
    from wiros.csi.capture import iter_frames

    with open(root / "truth_dev.csv", newline="") as fh:
        truth = {int(r["trace"]): (float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)}
    with open(root / "calibration" / "phase_offsets_tr1.csv", newline="") as fh:
        offsets = {r["ap_id"]: {0: float(r["core0_rad"]), 1: float(r["core1_rad"]), 3: float(r["core3_rad"])}
                   for r in csv.DictReader(fh)}
    links, drops = {}, {}
    for ap in ROUTERS:
        cal = import_cal(tmp / f"real_{ap}.wcal.npz", ap, array_yaml, offsets[ap])
        (ax, ay), yaw = AP_POSES[ap]
        for point, (x, y) in sorted(truth.items()):
            frames = list(iter_frames(root / "captures" / f"D1_CSI_2G_20M_{ap}_tr{point}.pcap", rx_id=ap))
            groups = by_mac(frames)
            mac = max(groups, key=lambda m: len(groups[m]))
            t_deg = float(fold_deg(np.degrees(np.arctan2(y - ay, x - ax)) - yaw))
            for _, link in links_from({mac: groups[mac]}, {mac: t_deg}, array, cal, drops).items():
                links[(point, ap)] = link
    return links, drops


# ---------------------------------------------------------------------------------------------------------------
# simulator settings

@dataclass(frozen=True)
class Setting:
    name: str
    wall_refl: float = -0.5
    max_order: int = 2
    n_scatter: int = 0
    scatter_refl: float = -0.5
    scatter_att_db: float = 3.0
    scatter_len_m: tuple[float, float] = (0.4, 1.2)
    pos_sigma_mm: float = 0.0      # beyond multipath: true antenna positions off the nominal ULA (x and y, seeded)
    cal_sigma_rad: float = 0.0     # beyond multipath: residual per-chain phase error of the calibration (seeded)

    def describe(self) -> str:
        s = f"walls {self.wall_refl:+.2f}, order {self.max_order}"
        if self.n_scatter:
            s += (f", {self.n_scatter} furniture segments {self.scatter_len_m[0]:g}-{self.scatter_len_m[1]:g} m "
                  f"(refl {self.scatter_refl:+.2f}, {self.scatter_att_db:g} dB through)")
        if self.pos_sigma_mm:
            s += f", antenna positions +-{self.pos_sigma_mm:g} mm"
        if self.cal_sigma_rad:
            s += f", calibration residual {self.cal_sigma_rad:g} rad per chain"
        return s

    @property
    def multipath_only(self) -> bool:
        return not (self.pos_sigma_mm or self.cal_sigma_rad)


def scatterers(n: int, setting: Setting, layout: int, keep_clear: list[tuple[float, float]]) -> list[dict]:
    """``n`` furniture segments, seeded by ``layout``: random centre in the room (0.3 m from the walls, 0.4 m from
    every radio), random orientation, length in ``scatter_len_m``, clipped to the room."""
    rng = np.random.default_rng([20210125, layout])
    out = []
    hx, hy = ROOM_HALF
    clear = np.array(keep_clear)
    while len(out) < n:
        c = rng.uniform([-hx + 0.3, -hy + 0.3], [hx - 0.3, hy - 0.3])
        L = rng.uniform(*setting.scatter_len_m)
        a = rng.uniform(0, np.pi)
        d = 0.5 * L * np.array([np.cos(a), np.sin(a)])
        p0, p1 = np.clip(c - d, [-hx + 0.05, -hy + 0.05], [hx - 0.05, hy - 0.05]), \
            np.clip(c + d, [-hx + 0.05, -hy + 0.05], [hx - 0.05, hy - 0.05])
        # distance of every radio to the segment
        seg = p1 - p0
        u = np.clip(((clear - p0) @ seg) / max(seg @ seg, 1e-12), 0, 1)
        if np.min(np.linalg.norm(clear - (p0 + u[:, None] * seg), axis=1)) < 0.4:
            continue
        out.append({"from": p0.round(3).tolist(), "to": p1.round(3).tolist(), "reflection": setting.scatter_refl,
                    "attenuation_db": setting.scatter_att_db})
    return out


def scene_for(base: dict, setting: Setting, layout: int):
    from wiros.arrays import ArrayGeometry
    from wiros.sim import Scene

    data = copy.deepcopy(base)
    data["walls"][0]["reflection"] = setting.wall_refl
    radios = [tuple(r["position"]) for r in data.get("aps", []) + data.get("devices", [])]
    if setting.n_scatter:
        data["walls"] = data["walls"] + scatterers(setting.n_scatter, setting, layout, radios)
    scene = Scene.from_dict(data, "mutrack_room")
    for i, r in enumerate(scene.aps):
        pos = np.array(SIM_ARRAY_POS)
        if setting.pos_sigma_mm:
            pos = pos + np.random.default_rng([7, i]).normal(0.0, setting.pos_sigma_mm * 1e-3, pos.shape)
        r.array = ArrayGeometry("mutrack_ula3_sim", pos)
    return scene


def run_sim(base: dict, setting: Setting, layout: int, tmp: Path, array, array_yaml: Path, duration_s: float,
            seed: int, cals: dict) -> tuple[dict, dict, float]:
    from wiros.convention import fold_to_front
    from wiros.csi.capture import iter_frames
    from wiros.csi.pcap import write_pcap
    from wiros.sim import Simulator

    scene = scene_for(base, setting, layout)
    sim = Simulator(scene, seed=seed, max_order=setting.max_order, duration_s=duration_s + 1.0)
    links, drops = {}, {}
    n_paths = []
    for ap in ROUTERS:
        sim.tune(ap, 6, 20, core_mask=CORE_MASK)
        key = (ap, setting.cal_sigma_rad)
        if key not in cals:                 # the simulator's true offsets (same seed -> same offsets every run)
            off = sim.true_offsets(ap, 6, 20)
            fc = 2.437e9                    # sim chain factor exp(j phi - j 2 pi f delta), f absolute
            resid = np.random.default_rng([11, ROUTERS.index(ap)]).normal(0.0, setting.cal_sigma_rad, 4)
            resid[0] = 0.0
            phase = {c: float(np.angle(np.exp(1j * (off.phase_rad[c] - 2 * np.pi * fc * off.delay_s[c] + resid[c]))))
                     for c in CORES}
            cals[key] = import_cal(tmp / f"sim_{ap}_{setting.cal_sigma_rad:g}.wcal.npz", ap, array_yaml, phase,
                                   {c: float(off.delay_s[c] * 1e9) for c in CORES})
        pcap = tmp / f"sim_{ap}.pcap"
        write_pcap(pcap, sim.datagrams(ap, 0.0, duration_s), src_ip=sim.radio(ap).rx_id)
        truth = {}
        for dev in scene.devices:
            g = sim.ground_truth(ap, dev.id, 0.0)
            truth[dev.mac] = float(np.degrees(fold_to_front(g.aoa_rad)))
            n_paths.append(len(g.paths))
        got = links_from(by_mac(iter_frames(pcap, rx_id=ap)), truth, array, cals[key], drops)
        for dev in scene.devices:
            if dev.mac in got:
                links[(int(dev.id[1:]), ap, layout)] = got[dev.mac]
    return links, drops, float(np.mean(n_paths))


# ---------------------------------------------------------------------------------------------------------------
# statistics

def stats(links: dict) -> dict:
    ls = list(links.values())
    med = np.array([np.median(lk.err_deg) for lk in ls])
    frames = np.abs(np.concatenate([lk.err_deg for lk in ls]))
    within = np.array([np.std(lk.err_deg) for lk in ls if len(lk.err_deg) >= 3])
    ac = []
    for lk in ls:
        e = lk.err_deg - np.median(lk.err_deg)
        if len(e) >= 10 and np.std(e[:-1]) > 1e-9 and np.std(e[1:]) > 1e-9:
            ac.append(np.corrcoef(e[:-1], e[1:])[0, 1])
    flips = np.array([f for lk in ls for f in lk.flips])
    flips = flips[np.isfinite(flips)]
    return {"n_links": len(ls), "n_frames": int(frames.size),
            "link_med": float(np.median(np.abs(med))), "link_p90": float(np.percentile(np.abs(med), 90)),
            "frame_med": float(np.median(frames)), "frame_p90": float(np.percentile(frames, 90)),
            "bias_spread": float(np.std(med)), "within": float(np.median(within)) if within.size else float("nan"),
            "frac20": float(np.mean(frames > 20)), "links_lt3": float(np.mean(np.abs(med) < 3)), "ac1": float(np.median(ac)) if ac else float("nan"),
            "flip_pairs": f"{int(np.sum(flips >= 0.1))}/{flips.size}",
            "_abs_link": np.abs(med), "_abs_frames": frames}


COLS = [("per-link \\|median err\\| med / p90", lambda s: f"{s['link_med']:.1f} / {s['link_p90']:.1f}"),
        ("per-frame \\|err\\| med / p90", lambda s: f"{s['frame_med']:.1f} / {s['frame_p90']:.1f}"),
        ("bias spread (std of link medians)", lambda s: f"{s['bias_spread']:.1f}"),
        ("within-link std (median)", lambda s: f"{s['within']:.2f}"),
        ("links < 3 deg", lambda s: f"{100 * s['links_lt3']:.0f} %"),
        ("frames > 20 deg", lambda s: f"{100 * s['frac20']:.1f} %"),
        ("lag-1 autocorr", lambda s: f"{s['ac1']:.2f}" if np.isfinite(s["ac1"]) else "-"),
        ("flip pairs", lambda s: s["flip_pairs"])]


def table(rows: list[tuple[str, dict]], extra: dict | None = None) -> str:
    head = ["case"] + [c for c, _ in COLS] + (list(next(iter(extra.values())).keys()) if extra else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in rows:
        cells = [name] + [f(s) for _, f in COLS] + (list(extra.get(name, {}).values()) if extra else [])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bootstrap_ci(abs_link: np.ndarray, n: int = 2000) -> tuple[tuple[float, float], tuple[float, float]]:
    """95 % bootstrap intervals (resampling links) of the median and p90 of the per-link |median error|."""
    rng = np.random.default_rng(1)
    idx = rng.integers(0, abs_link.size, (n, abs_link.size))
    med, p90 = np.median(abs_link[idx], axis=1), np.percentile(abs_link[idx], 90, axis=1)
    return tuple(np.percentile(med, [2.5, 97.5])), tuple(np.percentile(p90, [2.5, 97.5]))


def ks(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov distance (max CDF gap)."""
    x = np.sort(np.concatenate([a, b]))
    return float(np.max(np.abs(np.searchsorted(np.sort(a), x, "right") / a.size
                               - np.searchsorted(np.sort(b), x, "right") / b.size)))


def score(s: dict, real: dict) -> float:
    return abs(s["link_med"] - real["link_med"]) + abs(s["link_p90"] - real["link_p90"])


def plot(curves: list[tuple[str, dict, str]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.7), dpi=110)
    for ax, key, title in ((axes[0], "_abs_frames", "per frame"), (axes[1], "_abs_link", "per (point, AP) median")):
        for label, s, style in curves:
            x = np.sort(s[key])
            ax.step(x, np.arange(1, x.size + 1) / x.size, style, where="post", label=label, lw=1.4)
        ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlim(0, 180)
        ax.set_xticks([0, 1, 2, 5, 10, 20, 50, 100])
        ax.set_xticklabels(["0", "1", "2", "5", "10", "20", "50", "100"])
        ax.set_xlabel("|AoA error| (deg)")
        ax.set_title(f"|AoA error|, {title}", fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("CDF")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, fontsize=7, loc="lower center", ncol=2, frameon=False)
    fig.suptitle("muTrack room: simulator vs real, full_svd, 2.4 GHz ch 6, 20 MHz, 3-core ULA", fontsize=9)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def sweep(quick: bool) -> list[Setting]:
    s = [Setting("LoS only (sanity)", wall_refl=0.0, max_order=0),
         Setting("default scene", -0.5, 2)]
    for r in ((-0.3, -0.6, -0.7, -0.8, -0.9) if not quick else (-0.7,)):
        s.append(Setting(f"walls {r:+.1f}", r, 2))
    s.append(Setting("walls -0.7, 1st order only", -0.7, 1))
    furniture = [(-0.5, 16, -0.5, 3.0), (-0.5, 32, -0.7, 6.0), (-0.7, 16, -0.7, 6.0), (-0.7, 32, -0.9, 10.0)]
    for w, n, r, a in (furniture if not quick else furniture[2:3]):
        s.append(Setting(f"walls {w:+.1f} + {n} furniture ({r:+.1f}, {a:g} dB)", w, 2, n, r, a))
    # beyond multipath (not a multipath setting; shown to size what else is missing)
    s.append(Setting("walls -0.7 + calibration residual 0.2 rad", -0.7, 2, cal_sigma_rad=0.2))
    s.append(Setting("walls -0.7 + antenna positions +-3 mm", -0.7, 2, pos_sigma_mm=3.0))
    return s


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=None, help="shared data directory (default: $WIROS_DATA or ../shared/data)")
    ap.add_argument("--duration", type=float, default=3.0, help="simulated seconds per link (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--layouts", type=int, default=2, help="furniture layouts pooled per furniture setting")
    ap.add_argument("--quick", action="store_true", help="fewer settings, one layout")
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--plot", default=str(PNG), help=f"output PNG (default {PNG.relative_to(REPO)})")
    args = ap.parse_args()
    root = Path(args.data or os.environ.get("WIROS_DATA") or REPO.parent / "shared" / "data") / "mutrack_campaign"
    if not (root / "truth_dev.csv").exists():
        print(f"no muTrack campaign data at {root}", file=sys.stderr)
        return 2
    from wiros.arrays import ArrayGeometry
    from wiros.io import read_yaml

    base = read_yaml(REPO / "wiros" / "sim" / "scenes" / "mutrack_room.yaml")
    array = ArrayGeometry.from_dict(ARRAY)
    layouts = 1 if args.quick else args.layouts
    t_start = time.time()
    with tempfile.TemporaryDirectory(prefix="simreal_") as td:
        tmp = Path(td)
        array_yaml = tmp / "mutrack_ula3.yaml"
        array_yaml.write_text(yaml.safe_dump(ARRAY))
        real_links, real_drops = run_real(root, tmp, array, array_yaml)
        real = stats(real_links)
        print(f"real: {real['n_links']} links, {real['n_frames']} bearings, drops {dict(real_drops)} "
              f"({time.time() - t_start:.1f} s)", flush=True)
        cals: dict = {}
        results = []
        for st in sweep(args.quick):
            t0 = time.time()
            pooled, drops, paths = {}, {}, []
            for lay in range(layouts if st.n_scatter else 1):
                lk, d, p = run_sim(base, st, lay, tmp, array, array_yaml, args.duration, args.seed, cals)
                pooled.update(lk)
                paths.append(p)
                for k, v in d.items():
                    drops[k] = drops.get(k, 0) + v
            s = stats(pooled)
            s["paths"] = float(np.mean(paths))
            results.append((st, s))
            print(f"  {st.name}: {s['n_links']} links, {s['paths']:.1f} paths/link, score {score(s, real):.1f} "
                  f"({time.time() - t0:.1f} s){', drops ' + str(dict(drops)) if drops else ''}", flush=True)
    default = next(s for st, s in results if st.name == "default scene")
    (m0, m1), (q0, q1) = bootstrap_ci(real["_abs_link"])
    inside = {st.name: int(m0 <= s["link_med"] <= m1) + int(q0 <= s["link_p90"] <= q1) for st, s in results}

    def pick(candidates):   # both statistics inside the real's 95 % intervals, then the lowest KS, then score
        return min(candidates, key=lambda x: (inside[x[0].name] < 2, round(ks(x[1]["_abs_link"], real["_abs_link"]), 2),
                                              score(x[1], real)))
    best_st, best = pick([(st, s) for st, s in results if st.max_order > 0 and st.multipath_only])
    other_st, other = pick([(st, s) for st, s in results if not st.multipath_only])
    print(f"\n## Simulator vs real room (bench/bench_sim_vs_real.py)\n\n"
          f"full_svd, window 1, 3-core ULA, 2.4 GHz ch 6 / 20 MHz. Real: 16 points x 3 APs, "
          f"{real['n_frames']} bearings. Sim: {args.duration:g} s at 10 frames/s per link, perfect calibration "
          f"(true offsets), seed {args.seed}; furniture settings pool {layouts} random layout(s). "
          f"'sim best': the setting whose per-link median and p90 both fall in the real's 95 % bootstrap "
          f"intervals, then the lowest KS distance to the real per-link distribution, then the lowest score (multipath-only, "
          f"and separately beyond multipath).\n")
    print(table([("real (muTrack room)", real), ("sim default (walls -0.5, order 2)", default),
                 (f"sim best multipath-only: {best_st.name}", best),
                 (f"sim best beyond multipath: {other_st.name}", other)]))
    print(f"\nreal per-link |median error|, 95 % bootstrap interval over its 48 links: median {m0:.1f}-{m1:.1f}, "
          f"p90 {q0:.1f}-{q1:.1f} deg ('in real CI' below: a setting's median and p90 both inside them). KS 5 % "
          f"critical distance vs the real's 48 links: {1.36 * np.sqrt(2 / 48):.2f} (48 sim links), "
          f"{1.36 * np.sqrt(1 / 48 + 1 / 96):.2f} (96).")
    print("\nSettings tried (score = |median gap| + |p90 gap| of per-link |median error| vs real, deg):\n")
    extra = {st.name: {"paths/link": f"{s['paths']:.1f}", "score": f"{score(s, real):.1f}",
                       "KS per-link": f"{ks(s['_abs_link'], real['_abs_link']):.2f}",
                       "in real CI": {2: "both", 1: "one", 0: "no"}[inside[st.name]]} for st, s in results}
    print(table([(st.name, s) for st, s in results], extra))
    print(f"\nbest: {best_st.describe()}; runtime {time.time() - t_start:.0f} s")
    if not args.no_plot:
        plot([("real", real, "k-"), ("sim default", default, "C0--"), (f"sim, {best_st.name}", best, "C3-"),
              (f"sim, {other_st.name}", other, "C2:")], Path(args.plot))
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
