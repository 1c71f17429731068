"""Figures (matplotlib Agg, PNG) and the HTML page of ``wiros verify``. Only data computed from the run is drawn;
a section without data gets no figure."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from wiros.aps import read_aps_yaml
from wiros.arrays import ArrayGeometry
from wiros.errors import InputFileError
from wiros.htmlpage import (TABLE_CSS, Html, bullet_list, heading, img, paragraph, pyplot, save_png, section, table,
                            write_page)


def _cdf(ax, err: np.ndarray, label: str, **kw) -> None:
    if err.size == 0:
        return
    x = np.sort(err)
    ax.step(x, np.arange(1, x.size + 1) / x.size, where="post", label=f"{label} (median {np.median(x):.1f}°, "
                                                                        f"n={x.size})", **kw)


def load_aps(path: Path, report) -> list[dict] | None:
    """AP positions from an ``aps.yaml`` (:mod:`wiros.aps`), or None with a warning."""
    try:
        return [{"mac": a.mac, "id": a.id, "xy": list(a.xy_m)} for a in read_aps_yaml(path) if a.xy_m is not None]
    except InputFileError as exc:
        report.warn(f"AP positions ignored ({exc})")
        return None


def stability_figures(out: Path, i: int, r: dict) -> list[str]:
    plt = pyplot()
    s = r["_series"]
    hours = (s.t_s[-1] - s.t_s[0]) >= 2 * 3600
    scale, unit = (3600.0, "h") if hours else (60.0, "min")
    t = (s.t_s - s.t_s[0]) / scale
    fig, ax = plt.subplots(figsize=(8, 4))
    fits = {c["chain"]: c for c in r["chains"]}
    for c in s.chains:
        if c == s.ref_chain:
            continue
        ok = s.counts[:, c] > 0
        y = s.phase_deg[ok, c]
        y = y - y[0]
        line = ax.plot(t[ok], y, ".-", ms=3, lw=0.8)[0]
        f = fits.get(c)
        if f is not None:
            tt = s.t_s[ok] - s.t_s[ok][0]
            label = f"chain {c}: drift {f['drift_deg_per_hour']:+.2f}°/h, jitter {f['jitter_deg']:.2f}°"
            ax.plot(t[ok], np.polyval([f["drift_deg_per_hour"] / 3600.0, 0], tt) + np.median(
                y - f["drift_deg_per_hour"] / 3600.0 * tt), "--", color=line.get_color(), lw=1, label=label)
    ax.set_xlabel(f"time [{unit}]")
    ax.set_ylabel(f"phase rel. chain {s.ref_chain} [deg] (change)")
    ax.set_title(f"{Path(r['file']).name}: centre-subcarrier phase, {r['chan']}/{r['bw_mhz']} MHz, "
                 f"bins {s.bin_s:g} s")
    ax.grid(True)
    ax.legend(fontsize=8)
    names = [save_png(fig, out / f"stability_{i}_phase.png")]
    fig, ax = plt.subplots(figsize=(8, 4))
    mag = s.magnitude_db
    extent = [t[0], t[-1] if t[-1] > t[0] else t[0] + 1e-3, s.subcarriers[0], s.subcarriers[-1]]
    im = ax.imshow(mag.T, aspect="auto", origin="lower", extent=extent, cmap="viridis", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="|CSI| [dB]")
    ax.set_xlabel(f"time [{unit}]")
    ax.set_ylabel("subcarrier")
    ax.set_title(f"magnitude, chain {s.ref_chain}")
    names.append(save_png(fig, out / f"stability_{i}_spectrogram.png"))
    return names


def calibration_figures(out: Path, cal: dict) -> list[str]:
    plt = pyplot()
    names = []
    chans = cal["per_channel"]
    fig, axes = plt.subplots(1, len(chans), figsize=(4.2 * len(chans), 3.8), squeeze=False)
    for ax, (ch, d) in zip(axes[0], chans.items()):
        _cdf(ax, d["_err"]["uncalibrated"], "uncalibrated", color="tab:red")
        _cdf(ax, d["_err"]["calibrated"], "calibrated", color="tab:green")
        _cdf(ax, d["_err"]["stale"], "calibration of another reset", color="tab:orange", ls=":")
        ax.set_title(f"channel {ch} MHz")
        ax.set_xlabel("|AoA error| [deg]"), ax.set_ylabel("CDF"), ax.grid(True), ax.legend(fontsize=7)
    names.append(save_png(fig, out / "calibration_per_channel.png"))
    resets = cal["per_reset"]
    fig, axes = plt.subplots(1, len(resets), figsize=(4.2 * len(resets), 3.8), squeeze=False)
    for ax, (reset, _) in zip(axes[0], resets.items()):
        for j, r in enumerate(x for x in cal["per_run"] if str(x["reset"]) == reset):
            color = f"C{j}"
            _cdf(ax, r["_err"]["uncalibrated"], f"{r['chan']}/{r['bw_mhz']} uncal", color=color, ls="--")
            _cdf(ax, r["_err"]["calibrated"], f"{r['chan']}/{r['bw_mhz']} cal", color=color)
        ax.set_title(f"reset {reset}")
        ax.set_xlabel("|AoA error| [deg]"), ax.set_ylabel("CDF"), ax.grid(True), ax.legend(fontsize=6)
    names.append(save_png(fig, out / "calibration_per_reset.png"))
    return names


def accuracy_figures(out: Path, acc: dict) -> list[str]:
    plt = pyplot()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4), gridspec_kw={"width_ratios": [2, 1]})
    for name, err in acc["_err"].items():
        _cdf(ax, err, name)
    ax.set_xlabel("|AoA error| [deg]"), ax.set_ylabel("CDF"), ax.grid(True), ax.legend(fontsize=7)
    ax.set_title(f"bearing error per algorithm (RSSI >= {acc['rssi_threshold_dbm']:g} dBm, {acc['n_frames']} frames)")
    algos = [a for a, v in acc["algorithms"].items() if v["ms_per_packet"] is not None]
    bx.barh(algos, [acc["algorithms"][a]["ms_per_packet"] for a in algos], color="tab:blue")
    bx.set_xlabel("CPU ms / packet"), bx.grid(True, axis="x")
    return [save_png(fig, out / "accuracy.png")]


def switching_figures(out: Path, i: int, sw: dict, aps: list[dict] | None) -> list[str]:
    plt = pyplot()
    macs = sorted({s["locked_mac"] for s in sw["segments"]})
    colour = {m: f"C{j % 10}" for j, m in enumerate(macs)}
    names = []
    poses = sw["_poses"]
    if poses is not None:
        fig, ax = plt.subplots(figsize=(10, 3.8))
        t = poses[:, 0]
        labelled = set()
        for s in sw["segments"]:
            sel = (t >= s["t_first"]) & (t <= s["t_last"])
            if not sel.any():
                continue
            m = s["locked_mac"]
            ax.plot(poses[sel, 1], poses[sel, 2], "-", lw=3, color=colour[m],
                    label=None if m in labelled else f"locked on {m} (ch {s['chan']})")
            labelled.add(m)
        from wiros.bearing.calibration import interpolate_poses

        for e in sw["switches"]:
            seg_t = np.linspace(e["t_last_old"], e["t_first_new"], 20)
            gap, _ = interpolate_poses(poses, seg_t)
            ax.plot(gap[:, 0], gap[:, 1], "-", color="0.6", lw=3)
            p, _ = interpolate_poses(poses, np.array([e["t_first_new"]]))
            ax.plot(p[0, 0], p[0, 1], "kx", ms=8)
            ax.annotate(f"{e['downtime_s'] * 1e3:.0f} ms", (p[0, 0], p[0, 1]), textcoords="offset points",
                        xytext=(0, 8), fontsize=7, ha="center")
        if aps:
            for a in aps:
                ax.plot(*a["xy"], "^", ms=9, color=colour.get(a["mac"], "k"), mec="k")
                ax.annotate(a["id"] or a["mac"], a["xy"], textcoords="offset points", xytext=(4, -10), fontsize=7)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.grid(True), ax.legend(fontsize=7, loc="best")
        ax.set_title(f"{Path(sw['file']).name}: path by locked AP; x = switch (downtime), grey = no CSI")
        names.append(save_png(fig, out / f"switching_{i}_path.png"))
    fig, ax = plt.subplots(figsize=(10, 3))
    t0 = sw["segments"][0]["t_first"]
    chans = sorted({s["chan"] for s in sw["segments"]})
    for s in sw["segments"]:
        y = chans.index(s["chan"])
        ax.plot([s["t_first"] - t0, s["t_last"] - t0], [y, y], "-", lw=6, color=colour[s["locked_mac"]])
    for e in sw["switches"]:
        ax.axvspan(e["t_last_old"] - t0, e["t_first_new"] - t0, color="0.8")
    ax.set_yticks(range(len(chans)), [str(c) for c in chans])
    ax.set_xlabel("time [s]"), ax.set_ylabel("centre channel"), ax.grid(True, axis="x")
    ax.set_title(f"{sw['n_switches']} switches, median downtime {sw['median_downtime_s'] * 1e3:.0f} ms")
    names.append(save_png(fig, out / f"switching_{i}_timeline.png"))
    return names


def render_all(out: Path, array: ArrayGeometry, stability: list, calibration: dict | None, accuracy: dict | None,
               switching: list, aps) -> dict:
    figs: dict[str, list[str]] = {"stability": [], "calibration": [], "accuracy": [], "switching": []}
    for i, r in enumerate(stability):
        r["figures"] = stability_figures(out, i, r)
        figs["stability"] += r["figures"]
    if calibration is not None:
        calibration["figures"] = calibration_figures(out, calibration)
        figs["calibration"] = calibration["figures"]
    if accuracy is not None:
        accuracy["figures"] = accuracy_figures(out, accuracy)
        figs["accuracy"] = accuracy["figures"]
    for i, sw in enumerate(switching):
        sw["figures"] = switching_figures(out, i, sw, aps)
        figs["switching"] += sw["figures"]
    return figs


# ---------------------------------------------------------------------------------------------------------------
# HTML

_TITLES = {"stability": "1. Measurement stability (static pair)",
           "calibration": "2. Calibration efficacy (per channel and per reset)",
           "accuracy": "3. Bearing accuracy per algorithm",
           "switching": "4. Channel switching along a drive"}
CSS = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto}img{max-width:100%;display:block;margin:1em 0}"
       + TABLE_CSS + "td,th{font-size:90%}.warn{color:#a40}.note{color:#555}")


def _fmt(v) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}"
    return str(v)


def _table(rows: list[dict], cols: list[tuple[str, str]]) -> str:
    """A table of ``rows``: one column per (dotted key, title) of ``cols``."""
    return table([[_fmt(_dig(r, k)) for k, _ in cols] for r in rows], header=[t for _, t in cols])


def _dig(d: dict, key: str) -> Any:
    value: Any = d
    for part in key.split("."):
        if not isinstance(value, dict):
            return None
        value = value.get(part)
    return value


def _section_body(name: str, summary: dict) -> list[str]:
    data = summary[name]
    parts = []
    if name == "stability":
        for r in data:
            parts.append(heading(f"{r['file']}: {r['txmac']} → {r['rx_id']}, {r['chan']}/{r['bw_mhz']} MHz, "
                                 f"{r['n_frames']} frames over {r['duration_s'] / 60:.1f} min", 3))
            parts.append(_table(r["chains"], [("chain", "chain"), ("drift_deg_per_hour", "drift [deg/h]"),
                                              ("jitter_deg", "jitter [deg]"), ("wander_deg", "bin-mean wander [deg]"),
                                              ("n_frames", "frames")]))
            parts += [img(f) for f in r["figures"]]
    elif name == "calibration":
        parts.append(paragraph(f"Estimator {data['estimator']}; calibrations computed from calibration runs: "
                               f"{', '.join(data['computed_calibrations']) or 'none'}."))
        parts.append(_table(data["per_run"], [("file", "test run"), ("reset", "reset"), ("chan", "chan"),
                                              ("bw_mhz", "bw"), ("calibration_source", "calibration"),
                                              ("uncalibrated.median_deg", "uncal median"),
                                              ("calibrated.median_deg", "cal median"),
                                              ("calibrated.p90_deg", "cal p90"),
                                              ("stale_calibration.median_deg", "other-reset cal median"),
                                              ("calibrated.n", "n")]))
        parts += [img(f) for f in data["figures"]]
    elif name == "accuracy":
        rows = [{"algorithm": a, **v} for a, v in data["algorithms"].items()]
        parts.append(_table(rows, [("algorithm", "algorithm"), ("median_deg", "median [deg]"), ("p90_deg", "p90 [deg]"),
                                   ("ms_per_packet", "CPU ms/packet"), ("n", "n")]))
        parts += [img(f) for f in data["figures"]]
    elif name == "switching":
        for sw in data:
            parts.append(heading(f"{sw['file']}: {sw['n_switches']} switches, median downtime "
                                 f"{sw['median_downtime_s'] * 1e3:.0f} ms (max {sw['max_downtime_s'] * 1e3:.0f} ms)",
                                 3))
            parts.append(_table(sw["switches"], [("from_chan", "from"), ("to_chan", "to"), ("from_mac", "from AP"),
                                                 ("to_mac", "to AP"), ("t_last_old", "last old [s]"),
                                                 ("t_first_new", "first new [s]"), ("downtime_s", "downtime [s]")]))
            parts += [img(f) for f in sw["figures"]]
    return parts


def write_html(path: Path, summary: dict) -> None:
    """Write ``report.html`` of a ``wiros verify`` summary (figures already rendered by :func:`render_all`)."""
    body = [heading("wiros verify", 1), paragraph(f"Array {summary['array']}; inputs:"),
            _table(summary["inputs"], [("file", "recording"), ("roles", "roles"), ("reset", "reset"),
                                       ("frames", "frames"), ("damaged", "damage")])]
    if summary["warnings"]:
        body.append(section("Warnings", [bullet_list(summary["warnings"], cls="warn")]))
    for name, title in _TITLES.items():
        rendered = bool(summary["sections"][name])
        parts = [] if rendered else [paragraph(Html("<b>Not rendered.</b>"), cls="note")]
        parts += [paragraph(n, cls="note") for n in summary["notes"].get(name, [])]
        if rendered:
            parts += _section_body(name, summary)
        body.append(section(title, parts))
    write_page(path, "wiros verify", body, CSS)


__all__ = ["load_aps", "render_all", "write_html"]
