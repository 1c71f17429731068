"""The demo report: the console summary and ``report.html`` (PNG files next to it) of a
:class:`~wiros.demo.results.DemoAnalysis`. A section whose inputs are missing says so, and why.

The numbers come from :func:`~wiros.demo.analysis.analyse`, the verdicts from
:func:`~wiros.demo.acceptance.acceptance_checks` (both also importable from here), the figures from
:mod:`wiros.demo.plots`.
"""

from __future__ import annotations

from pathlib import Path

from wiros.demo.acceptance import acceptance_checks
from wiros.demo.analysis import analyse
from wiros.demo.plots import plot_cdf, plot_errors, plot_floor, save_image
from wiros.demo.results import DemoAnalysis, format_value
from wiros.htmlpage import (TABLE_CSS, Html, bullet_list, esc, figure, heading, img, paragraph, section, table,
                            write_page)

SECTIONS = ("summary", "acceptance", "real-errors", "path", "maps", "bearing-cdf", "profiles", "channel-switches", "packets")
CSS = ("body{font-family:sans-serif;max-width:1000px;margin:auto}" + TABLE_CSS + "td,th{text-align:left}"
       ".missing{color:#a00}figure{display:inline-block}")

_SUMMARY_LABELS = (
    ("slam_ate_pre_kidnap_m", "SLAM ATE before the kidnap (m)"),
    ("slam_ate_post_kidnap_m", "SLAM ATE after the kidnap (m)"),
    ("slam_ate_all_m", "SLAM ATE whole run (m)"),
    ("odometry_ate_pre_kidnap_m", "odometry ATE before the kidnap (m)"),
    ("odometry_ate_post_kidnap_m", "odometry ATE after the kidnap (m)"),
    ("slam_gain_pre_kidnap_x", "odometry / SLAM ATE before the kidnap (x)"),
    ("slam_path_ate_pre_kidnap_m", "SLAM optimised path ATE before the kidnap (m)"),
    ("slam_path_ate_all_m", "SLAM optimised path ATE whole run (m)"),
    ("slam_path_gain_pre_kidnap_x", "odometry / SLAM optimised path ATE before the kidnap (x)"),
    ("slam_reanchors", "SLAM re-anchors (localizer fixes)"),
    ("reloc_error_m", "re-localization error (m)"), ("reloc_time_s", "re-localization time (s)"),
    ("localizer_error_pre_kidnap_m", "localizer error before the kidnap, median (m)"),
    ("localizer_sigma_pre_kidnap_m", "localizer 1-sigma reported before the kidnap, median (m)"),
    ("aps_mapped", "APs mapped by SLAM"), ("ap_error_median_m", "AP position error, median (m)"),
    ("ap_sigma_median_m", "AP position 1-sigma reported by SLAM, median (m)"),
    ("channel_switches", "channel switches"), ("frames_published", "CSI frames published"),
    ("frames_recorded", "CSI frames recorded (demo subscriber)"),
    ("csi_drops", "CSI drops (excluding MAC-filtered)"),
    ("bearings_published", "bearings published"),
    ("bearings_recorded", "bearings recorded (demo subscriber)"),
    ("sim_rate_x", "simulated / wall time (x)"), ("clock_pauses", "scene clock pauses"),
    ("clock_paused_wall_s", "scene clock paused, wall (s)"),
    ("worst_consumer_lag_s", "worst consumer lag (s)"),
    ("csi_stamp_age_p50_s", "CSI frame age at the recorder, median (s)"),
    ("csi_stamp_age_p95_s", "CSI frame age at the recorder, p95 (s)"))
_DEVICE_LABELS = (("devices_mapped", "devices mapped (IoT mapper)"),
                  ("device_error_median_m", "device position error, median (m)"),
                  ("device_errors_m", "device errors (m)"))


def summary_rows(a: DemoAnalysis) -> list[tuple[str, str]]:
    """(label, value) rows of the summary table, each value as shown (or ``missing: why``)."""
    s, missing = a.summary, a.missing
    rows = [("scenario", s["scenario"]),
            ("simulated / wall time", f"{format_value(s['duration_sim_s'])} s / {s['wall_s']} s"),
            ("router SSH", s["ssh"])]
    for key, label in _SUMMARY_LABELS:
        if key in s:
            rows.append((label, format_value(s[key])))
        elif key.startswith(("slam", "aps", "ap_")) and "slam" in missing:
            rows.append((label, f"missing: {missing['slam']}"))
        elif key.startswith(("reloc", "localizer")) and "reloc" in missing:
            rows.append((label, f"missing: {missing['reloc']}"))
    for key, label in _DEVICE_LABELS:
        if key in s:
            rows.append((label, format_value(s[key])))
    if "devices" in missing:
        rows.append(("device errors", "missing: " + missing["devices"]))
    for k, v in s.items():
        if k.startswith("bearing_median_err_deg"):
            rows.append((f"median AoA error, {k[len('bearing_median_err_deg['):-1]} (deg)", format_value(v)))
    if s.get("failure"):
        rows.append(("run failure", s["failure"]))
    return rows


def print_summary(a: DemoAnalysis) -> None:
    """The summary table and the acceptance verdicts on stdout."""
    rows = summary_rows(a)
    w = max(len(k) for k, _ in rows)
    print("\n" + "-" * (w + 40))
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    print("-" * (w + 40))
    checks = a.acceptance
    if checks:
        w = max(len(c[0]) for c in checks)
        print(f"acceptance criteria of the bearing and app issues on this run (scene {a.summary.get('scene')}; "
              "'other scene': set on another scene, for reference):")
        for name, threshold, value, verdict in checks:
            print(f"  {name:<{w}}  {value:>8}  ({threshold})  {verdict}")
        for name, why in a.fail_reasons.items():
            print(f"FAILED {name}: {why}")
    real = real_error_rows(a)
    if real:
        w = max(len(r[0]) for r in real)
        print(f"the same run replayed offline under the {a.real_errors.model} bearing-error model "
              f"(what a real room is likely to give; live -> replay, issue #15 target):")
        for label, live, replay, target in real:
            print(f"  {label:<{w}}  {live:>8} -> {replay:<8}  ({target})")


def _missing(why: str) -> str:
    return paragraph(f"Missing: {why}", cls="missing")


def _acceptance(a: DemoAnalysis) -> list[str]:
    if not a.acceptance:
        return []
    body = [paragraph(Html(
                "The numbers the bearing and app issues accept, measured on this run. Each was set on one scene: "
                "there it passes or fails (n/a: this run cannot show it, and why); a criterion set on another scene "
                "is shown for reference (<i>other scene</i>), and the demo's own criteria hold on every scene.")),
            table(a.acceptance, header=("criterion", "accepted", "this run", "verdict"))]
    if a.fail_reasons:
        body.append(bullet_list((f"{n}: {w}" for n, w in a.fail_reasons.items()), cls="missing"))
    return [section("Acceptance criteria on this run", body, "acceptance")]


# (label, live summary key, replay field, issue #15 target on its own real-error scenes)
_REAL_ROWS = (("median AoA error (deg)", None, "bearing_median_err_deg", "-"),
              ("odometry / SLAM optimised path ATE before the kidnap (x)", "slam_path_gain_pre_kidnap_x",
               "slam_gain_pre_kidnap_x", ">= 6"),
              ("APs mapped by SLAM", "aps_mapped", "aps_mapped", "all"),
              ("AP position error, median (m)", "ap_error_median_m", "ap_error_median_m", "<= 0.5"),
              ("APs inside their 2-sigma ellipse", None, "ap_coverage_2sigma", "0.80-0.98"),
              ("localizer error before the kidnap, median (m)", "localizer_error_pre_kidnap_m",
               "localizer_error_pre_kidnap_m", "<= 0.6 (track)"),
              ("localizer fixes inside their 2-sigma ellipse", None, "localizer_coverage_2sigma", "0.80-0.98"),
              ("device position error, median (m)", "device_error_median_m", "device_error_median_m", "<= 0.3"))


def real_error_rows(a: DemoAnalysis) -> list[tuple[str, str, str, str]]:
    """(figure, live run, offline replay under the real-error model, issue #15 target) rows; [] when not run."""
    r = a.real_errors
    if r is None:
        return []
    live_aoa = next((v for k, v in a.summary.items() if k.startswith("bearing_median_err_deg") and "live" in k), None)
    rows = []
    for label, live_key, field_name, target in _REAL_ROWS:
        live = live_aoa if field_name == "bearing_median_err_deg" else a.summary.get(live_key) if live_key else None
        rows.append((label, "-" if live is None else format_value(live), format_value(getattr(r, field_name)),
                     target))
    return rows


def _real_errors(a: DemoAnalysis) -> list[str]:
    r = a.real_errors
    if r is None:
        return [_missing(a.missing.get("real-errors", "not run (demo config real_error_model is empty)"))]
    body = [paragraph(Html(
        "The simulator's bearing errors are small, unbiased and nearly independent; real rooms give per-link biased, "
        "heavy-tailed errors correlated over metres of travel. Here the same run is replayed offline: every bearing "
        "the live nodes published keeps its time and link, and its AoA is redrawn from the error model "
        f"<code>{esc(r.model)}</code> (fitted to the real WiROS recording, docs/real_errors.md); SLAM, the "
        "localizer (track mode) and the IoT mapper then run on those bearings and the recorded odometry, before "
        "the kidnap, with their packaged configs plus the demo's scene settings that are not about bearing "
        f"errors (odometry noise, the robot's speed; {r.bearings} bearings, {format_value(r.wall_s)} s). The last "
        "column is what issue #15 asks of the apps on its own real-error scenes.")),
        table(real_error_rows(a), header=("figure", "live (channel simulator)", f"offline replay, {r.model} model",
                                          "issue #15 target"))]
    if r.missing:
        body.append(bullet_list((f"{k}: {v}" for k, v in r.missing.items()), cls="missing"))
    return body


def _path(a: DemoAnalysis, out_dir: Path) -> list[str]:
    if "path" in a.missing:
        return [_missing(a.missing["path"])]
    body = [img(plot_floor(a, out_dir / "floorplan.png"), alt="floor plan")]
    if "slam" in a.missing:
        body.append(_missing("SLAM path: " + a.missing["slam"]))
    if "reloc" in a.missing:
        body.append(_missing("localizer: " + a.missing["reloc"]))
    errors = plot_errors(a, out_dir / "errors.png")
    if errors:
        body.append(img(errors, alt="position error over time"))
    return body


def _maps(a: DemoAnalysis) -> list[str]:
    body = []
    if a.ap_est:
        body += [table([(k, f"({ap.x_m:.2f}, {ap.y_m:.2f})", f"{ap.sigma_m:.2f}", f"{ap.error_m:.2f}")
                        for k, ap in sorted(a.ap_est.items())],
                       header=("AP", "estimate (m)", "1-sigma (m)", "error (m)")),
                 paragraph("Ellipses on the floor plan: 2-sigma circles from the SLAM markers (the marker carries the "
                           "larger axis only).")]
    else:
        body.append(_missing("AP map: " + a.missing.get("aps", "no estimate")))
    if "devices" in a.missing:
        body.append(_missing("device map: " + a.missing["devices"]))
    else:
        body.append(paragraph("IoT mapper estimates (2-sigma ellipses on the floor plan): " + ", ".join(
            f"{d.mac + ' (an AP)' if d.device_id is None else d.device_id} ({d.x_m:.2f}, {d.y_m:.2f})"
            + ("" if d.device_id is None else f" error {a.device_err_m[d.device_id]:.2f} m") for d in a.devices)))
    return body


def _bearing_cdf(a: DemoAnalysis, out_dir: Path) -> list[str]:
    if not any(len(v) for v in a.bearing_errs_rad.values()):
        return [_missing(a.missing.get("bearing-cdf", "no bearing could be compared with the truth"))]
    body = [img(plot_cdf(a.bearing_errs_rad, out_dir / "bearing_cdf.png"), alt="bearing error CDF"),
            paragraph("Live: the bearing nodes' published estimates; offline: each registered estimator on the "
                      "recorded CSI (window 1). Truth: the simulator's line-of-sight AoA at the frame time.")]
    body += [_missing(f"offline {k}: {why}") for k, why in a.offline_failed.items()]
    return body


def _profiles(a: DemoAnalysis, out_dir: Path) -> list[str]:
    if not a.images:
        return [_missing("no Image message was recorded (bearing nodes absent or publish_profile false)")]
    body = []
    for topic, imgs in sorted(a.images.items()):
        t, rgb = imgs[-1]
        name = save_image(rgb, out_dir / (topic.strip("/").replace("/", "_") + ".png"))
        body.append(figure(name, f"{topic} at t = {t - a.epoch:.1f} s", alt=topic,
                           style="width:360px;image-rendering:pixelated"))
    return body


def _switches(a: DemoAnalysis) -> list[str]:
    if not a.switches:
        return [_missing("no channel switch happened in this run (the robot's CSI node scans and switches only "
                         "when robot_csi_params enable scan_period_s and auto_switch)")]
    return [table([(s[0], s[2], s[3], f"{s[4]:.3f}", s[5]) for s in a.switches],
                  header=("topic", "from", "to", "downtime (s)", "reason"))]


def _packets(a: DemoAnalysis) -> list[str]:
    return [table([(f"{p.receiver} ({p.rx_id})", p.datagrams, p.frames_published, p.frames_recorded,
                    format_value(p.csi_drops), f"{p.bearing_in}/{p.bearings_out}", format_value(p.bearing_drops))
                   for p in a.packets],
                  header=("receiver", "datagrams", "frames published", "frames recorded", "CSI drops",
                          "bearing node in/out", "bearing drops"))]


def write_report(a: DemoAnalysis, out_dir: Path) -> Path:
    """Write ``report.html`` and its PNG files into ``out_dir``; returns the HTML path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    plan = a.plan
    body = [heading(f"wiros demo: {a.cfg.scenario}", 1),
            paragraph(Html(f"Scene <code>{esc(a.scene.name)}</code>, {len(plan.aps)} AP routers + the robot's router "
                           f"({esc(plan.ssh)} SSH), {a.cfg.bw_mhz} MHz, {format_value(a.duration_s)} s simulated"
                           + (f", kidnap at {plan.kidnap.at_s:.1f} s" if plan.kidnap else "") + "."))]
    if a.missing_nodes:
        body.append(paragraph("Nodes not in the graph: " + "; ".join(f"{k}: {v}" for k, v in a.missing_nodes.items())))
    if a.recorder_error:
        body.append(_missing(a.recorder_error))
    body += [section("Summary", [table(summary_rows(a), row_headers=True)], "summary"),
             *_acceptance(a),
             section("Live simulator against real bearing errors", _real_errors(a), "real-errors"),
             section("Robot path over the floor plan", _path(a, out_dir), "path"),
             section("AP and device maps", _maps(a), "maps"),
             section("Bearing error CDF per algorithm", _bearing_cdf(a, out_dir), "bearing-cdf"),
             section("Magnitude-phase and bearing-range profiles", _profiles(a, out_dir), "profiles"),
             section("Channel-switch events", _switches(a), "channel-switches"),
             section("Packets and drops per receiver", _packets(a), "packets")]
    return write_page(out_dir / "report.html", f"wiros demo {a.cfg.scenario}", body, CSS)


__all__ = ["CSS", "SECTIONS", "acceptance_checks", "analyse", "print_summary", "real_error_rows", "summary_rows",
           "write_report"]
