"""The demo report: every number and figure computed from what the run recorded (never from fixtures).

:func:`analyse` turns a :class:`~wiros.demo.recorder.Recording` plus the simulator's ground truth (same scene, seed
and kidnap as the routers) into figures and a summary; :func:`write_report` writes ``report.html`` (PNG files next to
it). A section whose inputs are missing says so, and why.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

import numpy as np

from wiros.demo.recorder import per_key_totals

SECTIONS = ("summary", "acceptance", "path", "maps", "bearing-cdf", "profiles", "channel-switches", "packets")
RELOC_OK_M = 1.0          # re-localised: localizer error below this ...
RELOC_HOLD_S = 2.0        # ... for this long
PATH_BREAK_M = 2.0        # SLAM path points further apart than this are a re-anchor: not joined in the plots


KIDNAP_MARGIN_S = 0.1          # samples this close before the teleport count neither before nor after it


def _wrap(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e)))) if len(e) else math.nan


def _topic(d: dict, *needles: str) -> str | None:
    for k in sorted(d):
        if all(n in k for n in needles):
            return k
    return None


def _bearing_errors(sim, records, epoch: float) -> np.ndarray:
    """|AoA error| (rad) of (t, rx_id, txmac, aoa, ...) records against the simulator's LoS truth."""
    out = []
    for t, rx, tx, aoa, *_ in records:
        try:
            g = sim.ground_truth(rx, tx, t - epoch)
        except Exception:  # noqa: BLE001 - a transmitter not in the scene (e.g. a foreign MAC) is skipped
            continue
        err = abs(float(_wrap(aoa - g.aoa_rad)))
        if sim.radio(rx).array.is_linear:               # a linear array reports a half-plane: fold the twin
            err = min(err, abs(float(_wrap(math.pi - aoa - g.aoa_rad))))
        out.append(err)
    return np.array(out)


def _offline_errors(cfg, sim, rec, epoch: float) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Run every registered estimator on the recorded CSI (window 1); |error| per algorithm and failures."""
    from wiros.bearing import ALGORITHMS, Bearing, BearingPipeline

    algos = cfg.offline_algorithms or list(ALGORITHMS)
    frames = []
    for rx, fs in sorted(rec.frames.items()):
        idx = np.linspace(0, len(fs) - 1, min(len(fs), max(1, cfg.offline_max_frames // max(1, len(rec.frames)))))
        frames += [fs[int(i)] for i in np.unique(idx.astype(int))] if fs else []
    errs, failed = {}, {}
    for algo in algos:
        rows = []
        try:
            pipes: dict[str, BearingPipeline] = {}
            for f in frames:
                p = pipes.get(f.rx_id)
                if p is None:
                    p = pipes[f.rx_id] = BearingPipeline(sim.radio(f.rx_id).array, algo, rssi_threshold_dbm=-100.0,
                                                         window=1)
                b = p.process(f)
                if isinstance(b, Bearing):
                    rows.append((b.t, b.rx_id, b.txmac, b.aoa_rad))
        except Exception as exc:  # noqa: BLE001 - one estimator failing must not lose the report
            failed[algo] = f"{type(exc).__name__}: {exc}"
            if algo == "spotfi" and not any(sim.radio(f.rx_id).array.is_linear for f in frames):
                failed[algo] = "n/a: linear arrays only (every array of this scene is square)"
            continue
        errs[algo] = _bearing_errors(sim, rows, epoch)
    return errs, failed


def _track_errors(a: dict, key: str, rows, sim, robot: str, epoch: float) -> tuple[np.ndarray, np.ndarray]:
    """Store a recorded track (rows t, x, y, yaw, ...) as ``a[key]`` (simulated time) and its position error
    against the truth as ``a[key + "_err"]``; returns (t, error)."""
    d = np.asarray(rows, float)
    t = d[:, 0] - epoch
    e = np.hypot(*(d[:, 1:3] - sim.trajectory(robot).pose_at(t)[:, :2]).T)
    a[key] = np.column_stack([t, d[:, 1:4]])
    a[key + "_err"] = np.column_stack([t, e])
    return t, e


def analyse(cfg, plan, rec_obj, epoch: float | None, duration_s: float, out_dir: Path, *, failure: str | None = None,
            wall_s: float = math.nan, children: list | None = None, recorder_error: str | None = None,
            pacing: dict | None = None) -> dict:
    """Everything the report shows, from the run (see the module docstring)."""
    from wiros.demo.scenario import apply_kidnap
    from wiros.sim import Scene, Simulator

    rec = rec_obj.rec
    scene = Scene.load(plan.scene_path)
    sim = Simulator(scene, seed=cfg.seed)
    if plan.kidnap:
        apply_kidnap(sim, plan.kidnap)
    robot = plan.robot.radio
    a: dict[str, Any] = {"cfg": cfg, "plan": plan, "scene": scene, "sim": sim, "missing": {}, "failure": failure,
                         "recorder_error": recorder_error, "duration_s": duration_s, "wall_s": wall_s}
    a["missing_nodes"] = dict(plan.missing)
    summary: dict[str, Any] = {"scenario": cfg.scenario, "scene": cfg.scene, "duration_sim_s": duration_s,
                               "wall_s": round(wall_s, 1), "ssh": plan.ssh, "failure": failure}
    epoch = epoch if epoch is not None else math.nan
    a["epoch"] = epoch
    k_at = plan.kidnap.at_s if plan.kidnap else math.inf
    # "before the kidnap" ends a little early: a sample stamped within a few ms of the teleport may already see it
    k_pre = k_at - KIDNAP_MARGIN_S

    # robot path: truth, odometry, SLAM
    odom = np.array(rec.odom.get("/odom", []), float).reshape(-1, 4)
    if len(odom):
        t = odom[:, 0] - epoch
        truth = sim.trajectory(robot).pose_at(t)
        a["truth"] = np.column_stack([t, truth])
        a["odom"] = np.column_stack([t, odom[:, 1:]])
        pre = t < k_pre
        e_odom = np.hypot(*(odom[:, 1:3] - truth[:, :2]).T)
        summary["odometry_ate_pre_kidnap_m"] = _rmse(e_odom[pre])
        if (~pre).any():
            summary["odometry_ate_post_kidnap_m"] = _rmse(e_odom[~pre])
        summary["odometry_ate_all_m"] = _rmse(e_odom)
    else:
        a["missing"]["path"] = "no odometry was recorded on /odom"
    slam_topic = _topic(rec.poses, "slam", "pose")
    if slam_topic and len(rec.poses[slam_topic]):
        t, e = _track_errors(a, "slam", rec.poses[slam_topic], sim, robot, epoch)
        summary["slam_ate_pre_kidnap_m"] = _rmse(e[t < k_pre])
        if (t >= k_at).any():
            summary["slam_ate_post_kidnap_m"] = _rmse(e[t >= k_at])
        summary["slam_ate_all_m"] = _rmse(e)
        if "odometry_ate_pre_kidnap_m" in summary and summary["slam_ate_pre_kidnap_m"] > 0:
            summary["slam_gain_pre_kidnap_x"] = summary["odometry_ate_pre_kidnap_m"] / summary["slam_ate_pre_kidnap_m"]
    else:
        a["missing"]["slam"] = ("slam_node not in the graph: " + plan.missing["slam"] if "slam" in plan.missing
                                else "no SLAM pose was recorded")
    # the optimised keyframe path of SLAM's last nav_msgs/Path: what the acceptance tests score (wiros_slam tests)
    path_topic = _topic(rec.paths, "slam")
    if path_topic and len(rec.paths[path_topic]):
        t, e = _track_errors(a, "slam_path", rec.paths[path_topic], sim, robot, epoch)
        if (t < k_pre).any():
            summary["slam_path_ate_pre_kidnap_m"] = _rmse(e[t < k_pre])
        summary["slam_path_ate_all_m"] = _rmse(e)
        if summary.get("slam_path_ate_pre_kidnap_m", 0) > 0 and "odometry_ate_pre_kidnap_m" in summary:
            summary["slam_path_gain_pre_kidnap_x"] = (summary["odometry_ate_pre_kidnap_m"]
                                                      / summary["slam_path_ate_pre_kidnap_m"])
    slam_log = out_dir / "run" / "logs" / "slam.log"
    if slam_topic and slam_log.is_file():
        summary["slam_reanchors"] = slam_log.read_text(errors="replace").count("relocalized at")
    # kidnapped localizer
    loc_topic = next((k for k in sorted(rec.poses) if k != slam_topic and ("initialpose" in k or "local" in k)), None)
    if plan.kidnap is None:
        a["missing"]["reloc"] = "this scenario has no kidnap"
    elif loc_topic and len(rec.poses[loc_topic]):
        t, e = _track_errors(a, "loc", rec.poses[loc_topic], sim, robot, epoch)
        after = t >= k_at
        t_ok = math.nan
        for i in np.flatnonzero(after & (e < RELOC_OK_M)):
            hold = after & (t >= t[i]) & (t <= t[i] + RELOC_HOLD_S)
            if np.all(e[hold] < RELOC_OK_M) and t[hold][-1] - t[i] >= min(RELOC_HOLD_S, duration_s - t[i]) - 0.3:
                t_ok = float(t[i])
                break
        summary["reloc_time_s"] = t_ok - k_at if math.isfinite(t_ok) else math.nan
        summary["reloc_error_m"] = float(np.median(e[t >= t_ok])) if math.isfinite(t_ok) else \
            (float(np.median(e[after])) if after.any() else math.nan)
        summary["localizer_error_pre_kidnap_m"] = float(np.median(e[~after])) if (~after).any() else math.nan
    else:
        a["missing"]["reloc"] = ("localizer not in the graph: " + plan.missing["localizer"]
                                 if "localizer" in plan.missing else "no localizer pose was recorded")

    # AP map from the SLAM markers (sphere scale = max(0.2, 2 sigma_xy)); devices from the IoT mapper
    mk_topic = _topic(rec.markers, "slam")
    ap_est = {}
    if mk_topic:
        rows = rec.markers[mk_topic]
        texts = {mid: text for _, mid, mtype, _, _, _, text in rows if mtype == 9}
        for _, mid, mtype, x, y, scale, _ in rows:
            if mtype == 2 and (mid + 2) in texts:
                ap_est[texts[mid + 2]] = (x, y, max(scale, 0.2) / 2)
    a["ap_est"] = ap_est
    if ap_est:
        errs = [math.hypot(x - scene.radio(k).pose[0], y - scene.radio(k).pose[1]) for k, (x, y, _) in ap_est.items()]
        summary["aps_mapped"] = f"{len(ap_est)}/{len(plan.aps)}"
        summary["ap_error_median_m"] = float(np.median(errs))
        a["ap_err"] = dict(zip(ap_est, errs))
    else:
        a["missing"]["aps"] = ("slam_node not in the graph: " + plan.missing["slam"] if "slam" in plan.missing else
                               "the SLAM back end published no AP estimate during the run (APs enter its map once "
                               "their bearings have enough parallax)")
        summary["aps_mapped"] = f"0/{len(plan.aps)}"
    dev_topic = _topic(rec.markers, "iot")
    if dev_topic:
        lines = rec.marker_lines.get(dev_topic, {})
        truth_by_mac = {d.mac.lower(): d for d in scene.devices}
        a["devices"] = [(text, x, y, lines.get(mid)) for _, mid, mtype, x, y, _, text in rec.markers[dev_topic]
                        if mtype == 9]
        dev_err = {truth_by_mac[m.lower()].id: math.hypot(x - truth_by_mac[m.lower()].pose[0],
                                                           y - truth_by_mac[m.lower()].pose[1])
                   for m, x, y, _ in a["devices"] if m.lower() in truth_by_mac}
        a["device_err"] = dev_err
        summary["devices_mapped"] = f"{len(dev_err)}/{len(scene.devices)}"
        summary["device_errors_m"] = {k: round(v, 2) for k, v in sorted(dev_err.items())}
        if dev_err:
            summary["device_error_median_m"] = float(np.median(list(dev_err.values())))
        others = sorted(m for m, *_ in a["devices"] if m.lower() not in truth_by_mac)
        if others:   # APs the robot hears are transmitters too: the mapper triangulates them as well
            summary["iot_other_transmitters"] = len(others)
        if not dev_err:
            a["missing"]["devices"] = "the IoT mapper resolved none of the scene's devices"
    else:
        a["missing"]["devices"] = ("iot_mapper not in the graph: " + plan.missing.get("iot", "")) \
            if "iot" in plan.missing else "the IoT mapper published no device estimate"
    # bearings: the nodes' own, and every registered algorithm offline on the recorded CSI
    online = [r for k, v in rec.bearings.items() for r in v]
    errs: dict[str, np.ndarray] = {}
    if online:
        errs[f"{cfg.algorithm} (bearing_node, live)"] = _bearing_errors(sim, online, epoch)
    if any(rec.frames.values()):
        off, failed = _offline_errors(cfg, sim, rec, epoch)
        errs.update({f"{k} (offline)": v for k, v in off.items()})
        a["offline_failed"] = failed
    else:
        a["missing"]["bearing-cdf"] = "no CSI frames were recorded"
    a["bearing_errs"] = errs
    for k, v in errs.items():
        if len(v):
            summary[f"bearing_median_err_deg[{k}]"] = float(np.degrees(np.median(v)))
    for k, why in a.get("offline_failed", {}).items():
        summary[f"bearing_median_err_deg[{k} (offline)]"] = why if why.startswith("n/a") else f"failed: {why}"

    # images, channel switches, packets
    a["images"] = {k: v for k, v in rec.images.items() if v}
    a["switches"] = list(rec.switches)
    summary["channel_switches"] = len(rec.switches)
    packets = []
    for r in plan.routers:
        ns = f"/{r.radio}"
        st = rec.status.get(f"{ns}/status", {})
        bst = per_key_totals(rec.status_keys.get(f"{ns}/bearing_status", {}))
        got = rec.csi_counts.get(f"{ns}/csi", 0)
        drops = dict(st.get("drops", {}))
        packets.append({"receiver": r.radio, "rx_id": r.address, "datagrams": st.get("datagrams_received", 0),
                        "frames_published": st.get("frames_published", 0), "frames_recorded": got,
                        "csi_drops": drops, "bearing_in": bst.get("datagrams_received", 0),
                        "bearings_out": bst.get("frames_published", 0), "bearing_drops": bst.get("drops", {}),
                        "bearings_recorded": len(rec.bearings.get(f"{ns}/bearing_estimate", []))})
    a["packets"] = packets
    summary["frames_published_by_receiver"] = {p["receiver"]: p["frames_published"] for p in packets}
    summary["bearings_by_receiver"] = {p["receiver"]: p["bearings_recorded"] for p in packets}
    summary["frames_published"] = sum(p["frames_published"] for p in packets)
    summary["frames_recorded"] = sum(p["frames_recorded"] for p in packets)
    summary["csi_drops"] = sum(sum(p["csi_drops"].get(k, 0) for k in p["csi_drops"] if k != "mac_filter")
                               for p in packets)
    summary["bearings_published"] = sum(p["bearings_out"] for p in packets)
    summary["bearings_recorded"] = sum(p["bearings_recorded"] for p in packets)
    ages = np.asarray([x for x in rec.csi_age_s if math.isfinite(x)], float)
    if ages.size:       # scene time when the recorder got a CSI frame minus its stamp: stamping + delivery delay
        summary["csi_stamp_age_p50_s"] = round(float(np.median(ages)), 4)
        summary["csi_stamp_age_p95_s"] = round(float(np.percentile(ages, 95)), 4)
    # the scene clock's pacing: how often and how long it waited for a consumer (wiros.demo.clock)
    for key, name in (("pauses", "clock_pauses"), ("paused_wall_s", "clock_paused_wall_s"),
                      ("worst_lag_s", "worst_consumer_lag_s"), ("pause_timeouts", "clock_pause_timeouts")):
        if pacing and key in pacing:
            summary[name] = pacing[key]
    if math.isfinite(wall_s) and wall_s > 0:
        summary["sim_rate_x"] = round(duration_s / wall_s, 3)
    summary["processes_exit_codes"] = {c.spec.name: c.exit_code for c in (children or [])}
    a["summary"] = summary
    a["acceptance"] = acceptance_checks(a)
    a["fail_reasons"] = failure_reasons(a)
    return a


# --------------------------------------------------------------------------------------------------------------
# the acceptance criteria of the bearing and app issues, checked on this run

ATE_GAIN_MIN_X = 6.0            # SLAM: ATE >= 6x smaller than odometry (P2SLAM's claim) ...
ATE_GAIN_MIN_ODOM_M = 3.0       # ... measured where odometry has drifted > 3 m (tests/test_slam.py asserts it too)
AP_ERROR_MAX_M = 0.5            # SLAM AP positions, median
DEVICE_ERROR_MAX_M = 0.5        # IoT devices, median
AOA_ERROR_MAX_DEG = 3.0         # calibrated bearings, median
TRACK_ERROR_MAX_M = 0.8         # localizer track mode, median (criterion set on the real WiROS data)


def acceptance_checks(a: dict) -> list[tuple[str, str, str, str]]:
    """(criterion, threshold, this run, verdict) for each acceptance number of the bearing and app issues that this
    run can measure.

    Each criterion was set on one scene (or on the real WiROS data). On that scene the verdict is ``pass`` or
    ``FAIL``, or ``n/a: why`` when the run cannot show it (e.g. too short a path). Criteria set elsewhere are not
    this scene's to meet (a 30 m corridor link is not the calibration scene's 5 m open space): their verdict is
    ``other scene: met`` or ``other scene: not met``, shown for reference. Criteria of the demo itself (re-localized,
    no CSI drops) apply on every scene."""
    s = a["summary"]
    scene = s.get("scene")
    rows: list[tuple[str, str, str, str]] = []

    def add(name: str, threshold: str, value: Any, ok: bool | None, why: str = "", set_on: str | None = None) -> None:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            rows.append((name, threshold, "not measured", f"n/a: {why or 'no data'}"))
        elif set_on is not None and set_on != scene and ok is not None:
            rows.append((name, threshold, _fmt(value), "other scene: met" if ok else "other scene: not met"))
        else:
            rows.append((name, threshold, _fmt(value), "pass" if ok else (f"n/a: {why}" if ok is None else "FAIL")))

    live = [k for k in s if k.startswith("bearing_median_err_deg[") and "live" in k]
    if live:
        v = s[live[0]]
        add("median AoA error, live bearing nodes (deg)", f"<= {AOA_ERROR_MAX_DEG:g} (#5, calibration scene: "
            "calibrated, held-out poses)", v, isinstance(v, float) and v <= AOA_ERROR_MAX_DEG, set_on="calibration")
    odom = s.get("odometry_ate_pre_kidnap_m")
    gain = s.get("slam_path_gain_pre_kidnap_x", s.get("slam_gain_pre_kidnap_x"))
    if gain is not None:
        short = odom is not None and odom < ATE_GAIN_MIN_ODOM_M
        which = "optimised path" if "slam_path_gain_pre_kidnap_x" in s else "online poses"
        add(f"odometry / SLAM ATE before the kidnap, {which} (x)", f">= {ATE_GAIN_MIN_X:g} once odometry "
            f"drifts > {ATE_GAIN_MIN_ODOM_M:g} m (#6, slam scene)", gain, None if short and gain < ATE_GAIN_MIN_X else
            gain >= ATE_GAIN_MIN_X, f"odometry drifted only {odom:.2f} m (RMS) before the kidnap; the criterion "
            f"needs > {ATE_GAIN_MIN_ODOM_M:g} m: run `wiros demo slam` (a 194 m loop)" if short else "",
            set_on="slam")
    if "ap_error_median_m" in s:
        add("AP position error, median (m)", f"<= {AP_ERROR_MAX_M:g} (#6, slam scene)", s["ap_error_median_m"],
            s["ap_error_median_m"] <= AP_ERROR_MAX_M, set_on="slam")
    if "device_error_median_m" in s:
        add("IoT device error, median (m)", f"<= {DEVICE_ERROR_MAX_M:g} (#6, iot scene)", s["device_error_median_m"],
            s["device_error_median_m"] <= DEVICE_ERROR_MAX_M, set_on="iot")
    if "localizer_error_pre_kidnap_m" in s:
        v = s["localizer_error_pre_kidnap_m"]
        add("localizer error before the kidnap, median (m)", f"<= {TRACK_ERROR_MAX_M:g} (#6, track mode, real WiROS "
            "data)", v, math.isfinite(v) and v <= TRACK_ERROR_MAX_M, set_on="real WiROS data")
    if "reloc_time_s" in s:
        v = s["reloc_time_s"]
        add("re-localized after the kidnap (s)", f"within the run, error < {RELOC_OK_M:g} m for {RELOC_HOLD_S:g} s "
            "(#7, every scene)", v, math.isfinite(v), "never re-localized")
    add("CSI drops (excluding MAC-filtered)", "0 (#7, every scene)", s.get("csi_drops"), s.get("csi_drops") == 0)
    if s.get("frames_published"):
        used = f"{s['frames_recorded']}/{s['frames_published']} frames, " \
               f"{s.get('bearings_recorded', 0)}/{s.get('bearings_published', 0)} bearings"
        add("published CSI frames and bearings the report used", "all (#19, every scene)", used,
            s["frames_recorded"] >= s["frames_published"]
            and s.get("bearings_recorded", 0) >= s.get("bearings_published", 0))
    return rows


def failure_reasons(a: dict) -> dict[str, str]:
    """One line per failed criterion of this scene saying why, from what the run recorded."""
    s, out = a["summary"], {}
    pk = a.get("packets", [])
    for name, _, _, verdict in a["acceptance"]:
        if verdict != "FAIL":
            continue
        if name.startswith("odometry / SLAM ATE"):
            out[name] = (f"SLAM ATE {_fmt(s.get('slam_path_ate_pre_kidnap_m', s.get('slam_ate_pre_kidnap_m')))} m "
                         f"against odometry {_fmt(s.get('odometry_ate_pre_kidnap_m'))} m; APs mapped "
                         f"{s.get('aps_mapped', '?')}; {s.get('bearings_published', 0)} bearings published")
        elif name.startswith("AP position error"):
            worst = max(a.get("ap_err", {}).items(), key=lambda kv: kv[1], default=None)
            out[name] = f"APs mapped {s.get('aps_mapped', '?')}" + (
                f"; worst {worst[0]} at {worst[1]:.2f} m" if worst else "")
        elif name.startswith("re-localized"):
            out[name] = (f"the localizer never held an error < {RELOC_OK_M:g} m for {RELOC_HOLD_S:g} s after the "
                         f"kidnap (median error after it {_fmt(s.get('reloc_error_m'))} m; SLAM re-anchors "
                         f"{s.get('slam_reanchors', 0)})")
        elif name.startswith("IoT device"):
            out[name] = (f"devices mapped {s.get('devices_mapped', '0')}; errors {s.get('device_errors_m', {})}; "
                         f"channel switches of the robot: {s.get('channel_switches', 0)}")
        elif name.startswith("CSI drops"):
            by = {}
            for p in pk:
                for k, v in p["csi_drops"].items():
                    if k != "mac_filter":
                        by[f"{p['receiver']}:{k}"] = v
            out[name] = "drops " + ", ".join(f"{k} {v}" for k, v in sorted(by.items()))
        elif name.startswith("published CSI frames"):
            short = [f"{p['receiver']} {p['frames_recorded']}/{p['frames_published']}" for p in pk
                     if p["frames_recorded"] < p["frames_published"]]
            out[name] = "the recorder missed frames of " + (", ".join(short) or "no receiver (bearings short)")
        else:
            out[name] = "see the report"
    return out


# --------------------------------------------------------------------------------------------------------------
# figures and HTML

def _plot_floor(a: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    sc = a["scene"]
    seg = sc.segments()
    fig, ax = plt.subplots(figsize=(11, 6.5))
    for p0, p1 in zip(seg.p0, seg.p1):
        ax.plot([p0[0], p1[0]], [p0[1], p1[1]], color="0.3", lw=1.5)
    for name, key, style in (("ground truth", "truth", dict(color="k", lw=1.2)),
                             ("odometry", "odom", dict(color="tab:orange", lw=1, ls="--")),
                             ("SLAM (online)", "slam", dict(color="tab:blue", lw=1.0, alpha=0.6)),
                             ("SLAM (optimised path)", "slam_path", dict(color="tab:cyan", lw=1.4)),
                             ("localizer", "loc", dict(color="tab:green", marker=".", ls="none", ms=3))):
        if key in a and len(a[key]):
            d = a[key]
            if key == "truth" and a["plan"].kidnap:       # do not draw the teleport as a drive across the map
                jump = d[:, 0] >= a["plan"].kidnap.at_s
                ax.plot(d[~jump, 1], d[~jump, 2], label=name, **style)
                ax.plot(d[jump, 1], d[jump, 2], **style)
                if jump.any() and (~jump).any():
                    ax.annotate("", xy=d[jump][0, 1:3], xytext=d[~jump][-1, 1:3],
                                arrowprops=dict(arrowstyle="->", color="red", ls=":"))
                    ax.plot([], [], color="red", ls=":", label="kidnap (teleport)")
            else:
                xy = d[:, 1:3].astype(float)
                if key.startswith("slam") and len(xy) > 1:   # a re-anchor is a jump, not a drive: break the line
                    gap = np.flatnonzero(np.hypot(*np.diff(xy, axis=0).T) > PATH_BREAK_M) + 1
                    xy = np.insert(xy, gap, np.nan, axis=0)
                ax.plot(xy[:, 0], xy[:, 1], label=name, **style)
    for ap in sc.aps:
        ax.plot(ap.pose[0], ap.pose[1], "^", color="tab:red", ms=9)
        ax.annotate(ap.id, ap.pose[:2], textcoords="offset points", xytext=(4, 4), fontsize=8)
    for k, (x, y, s) in a.get("ap_est", {}).items():
        ax.add_patch(Circle((x, y), 2 * s, fill=False, color="tab:blue", lw=1))
        ax.plot(x, y, "x", color="tab:blue")
    for name, x, y, ell in a.get("devices", []):
        ax.plot(x, y, "s", color="tab:purple", ms=4)
        if ell is not None and len(ell) > 2:
            ax.plot(ell[:, 0], ell[:, 1], color="tab:purple", lw=0.8)
    for d in sc.devices:
        ax.plot(d.pose[0], d.pose[1], "s", mfc="none", color="tab:purple")
    ax.plot([], [], "^", color="tab:red", label="AP (truth)")
    if a.get("ap_est"):
        ax.plot([], [], "x", color="tab:blue", label="AP (SLAM) with 2-sigma circle")
    if sc.devices:
        ax.plot([], [], "s", mfc="none", color="tab:purple", label="device (truth)")
    if a.get("devices"):
        ax.plot([], [], "s", color="tab:purple", ms=4, label="transmitter (IoT mapper) with ellipse")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, fontsize=8)   # beside the map
    ax.set_title("robot path and AP map")
    fig.tight_layout()
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def _plot_errors(a: dict, path: Path) -> bool:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    series = []
    if "odom" in a:
        e = np.hypot(*(a["odom"][:, 1:3] - a["truth"][:, 1:3]).T)
        series.append(("odometry", a["odom"][:, 0], e))
    if "slam_err" in a:
        series.append(("SLAM (online)", *a["slam_err"].T))
    if "slam_path_err" in a:
        series.append(("SLAM (optimised path)", *a["slam_path_err"].T))
    if "loc_err" in a:
        series.append(("localizer", *a["loc_err"].T))
    if not series:
        return False
    fig, ax = plt.subplots(figsize=(9, 3.2))
    for name, t, e in series:
        ax.plot(t, e, label=name, lw=1)
    if a["plan"].kidnap:
        ax.axvline(a["plan"].kidnap.at_s, color="red", ls=":", label="kidnap")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("position error (m)")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return True


def _plot_cdf(errs: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, e in sorted(errs.items()):
        if len(e):
            d = np.sort(np.degrees(e))
            ax.plot(d, np.arange(1, len(d) + 1) / len(d), label=f"{name} (n={len(d)}, median {np.median(d):.1f} deg)",
                    lw=2 if "live" in name else 1)
    ax.set_xscale("symlog", linthresh=1.0)
    ax.set_xlim(0, 180)
    ax.set_xlabel("|AoA error| (deg)")
    ax.set_ylabel("CDF")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "n/a" if not math.isfinite(v) else f"{v:.3g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items()) or "none"
    return str(v)


def summary_rows(a: dict) -> list[tuple[str, str]]:
    s = a["summary"]
    rows = [("scenario", s["scenario"]), ("simulated / wall time", f"{_fmt(s['duration_sim_s'])} s / {s['wall_s']} s"),
            ("router SSH", s["ssh"])]
    for key, label in (("slam_ate_pre_kidnap_m", "SLAM ATE before the kidnap (m)"),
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
                       ("aps_mapped", "APs mapped by SLAM"), ("ap_error_median_m", "AP position error, median (m)"),
                       ("channel_switches", "channel switches"), ("frames_published", "CSI frames published"),
                       ("frames_recorded", "CSI frames recorded (demo subscriber)"),
                       ("csi_drops", "CSI drops (excluding MAC-filtered)"),
                       ("bearings_published", "bearings published"),
                       ("bearings_recorded", "bearings recorded (demo subscriber)"),
                       ("sim_rate_x", "simulated / wall time (x)"), ("clock_pauses", "scene clock pauses"),
                       ("clock_paused_wall_s", "scene clock paused, wall (s)"),
                       ("worst_consumer_lag_s", "worst consumer lag (s)"),
                       ("csi_stamp_age_p50_s", "CSI frame age at the recorder, median (s)"),
                       ("csi_stamp_age_p95_s", "CSI frame age at the recorder, p95 (s)")):
        if key in s:
            rows.append((label, _fmt(s[key])))
        elif key.startswith(("slam", "aps", "ap_")) and "slam" in a["missing"]:
            rows.append((label, f"missing: {a['missing']['slam']}"))
        elif key.startswith(("reloc", "localizer")) and "reloc" in a["missing"]:
            rows.append((label, f"missing: {a['missing']['reloc']}"))
    for key, label in (("devices_mapped", "devices mapped (IoT mapper)"),
                       ("device_error_median_m", "device position error, median (m)"),
                       ("device_errors_m", "device errors (m)")):
        if key in s:
            rows.append((label, _fmt(s[key])))
    if "devices" in a["missing"]:
        rows.append(("device errors", "missing: " + a["missing"]["devices"]))
    for k, v in s.items():
        if k.startswith("bearing_median_err_deg"):
            rows.append((f"median AoA error, {k[len('bearing_median_err_deg['):-1]} (deg)", _fmt(v)))
    if s.get("failure"):
        rows.append(("run failure", s["failure"]))
    return rows


def print_summary(a: dict) -> None:
    rows = summary_rows(a)
    w = max(len(k) for k, _ in rows)
    print("\n" + "-" * (w + 40))
    for k, v in rows:
        print(f"{k:<{w}}  {v}")
    print("-" * (w + 40))
    checks = a.get("acceptance", [])
    if checks:
        w = max(len(c[0]) for c in checks)
        print(f"acceptance criteria of the bearing and app issues on this run (scene {a['summary'].get('scene')}; "
              "'other scene': set on another scene, for reference):")
        for name, threshold, value, verdict in checks:
            print(f"  {name:<{w}}  {value:>8}  ({threshold})  {verdict}")
        for name, why in a.get("fail_reasons", {}).items():
            print(f"FAILED {name}: {why}")


def write_report(a: dict, out_dir: Path) -> Path:
    """Write ``report.html`` and its PNG files into ``out_dir``; returns the HTML path."""
    out_dir.mkdir(parents=True, exist_ok=True)
    e = html.escape

    def missing(why: str) -> str:
        return f'<p class="missing">Missing: {e(why)}</p>'

    parts = [f"<h1>wiros demo: {e(a['cfg'].scenario)}</h1>",
             f"<p>Scene <code>{e(a['scene'].name)}</code>, {len(a['plan'].aps)} AP routers + the robot's router "
             f"({e(a['plan'].ssh)} SSH), {a['cfg'].bw_mhz} MHz, {_fmt(a['duration_s'])} s simulated"
             + (f", kidnap at {a['plan'].kidnap.at_s:.1f} s" if a["plan"].kidnap else "") + ".</p>"]
    if a["missing_nodes"]:
        parts.append("<p>Nodes not in the graph: " + "; ".join(f"{e(k)}: {e(v)}" for k, v in
                                                                a["missing_nodes"].items()) + "</p>")
    if a.get("recorder_error"):
        parts.append(missing(a["recorder_error"]))
    parts.append('<h2 id="summary">Summary</h2><table>' + "".join(
        f"<tr><th>{e(k)}</th><td>{e(v)}</td></tr>" for k, v in summary_rows(a)) + "</table>")

    if a.get("acceptance"):
        parts.append('<h2 id="acceptance">Acceptance criteria on this run</h2><p>The numbers the bearing and app '
                     'issues accept, measured on this run. Each was set on one scene: there it passes or fails '
                     '(n/a: this run cannot show it, and why); a criterion set on another scene is shown for reference '
                     '(<i>other scene</i>), and the demo\'s own criteria hold on every scene.</p><table><tr>'
                     '<th>criterion</th><th>accepted</th><th>this run</th><th>verdict</th></tr>' + "".join(
                         f"<tr><td>{e(n)}</td><td>{e(t)}</td><td>{e(v)}</td><td>{e(d)}</td></tr>"
                         for n, t, v, d in a["acceptance"]) + "</table>")
        if a.get("fail_reasons"):
            parts.append("<ul>" + "".join(f"<li class='missing'>{e(n)}: {e(w)}</li>"
                                          for n, w in a["fail_reasons"].items()) + "</ul>")
    parts.append('<h2 id="path">Robot path over the floor plan</h2>')
    if "path" in a["missing"]:
        parts.append(missing(a["missing"]["path"]))
    else:
        _plot_floor(a, out_dir / "floorplan.png")
        parts.append('<img src="floorplan.png" alt="floor plan">')
        if "slam" in a["missing"]:
            parts.append(missing("SLAM path: " + a["missing"]["slam"]))
        if "reloc" in a["missing"]:
            parts.append(missing("localizer: " + a["missing"]["reloc"]))
        if _plot_errors(a, out_dir / "errors.png"):
            parts.append('<img src="errors.png" alt="position error over time">')

    parts.append('<h2 id="maps">AP and device maps</h2>')
    if a.get("ap_est"):
        parts.append("<table><tr><th>AP</th><th>estimate (m)</th><th>1-sigma (m)</th><th>error (m)</th></tr>" + "".join(
            f"<tr><td>{e(k)}</td><td>({x:.2f}, {y:.2f})</td><td>{s:.2f}</td><td>{a['ap_err'][k]:.2f}</td></tr>"
            for k, (x, y, s) in sorted(a["ap_est"].items())) + "</table><p>Ellipses on the floor plan: 2-sigma "
            "circles from the SLAM markers (the marker carries the larger axis only).</p>")
    else:
        parts.append(missing("AP map: " + a["missing"].get("aps", "no estimate")))
    if "devices" in a["missing"]:
        parts.append(missing("device map: " + a["missing"]["devices"]))
    else:
        errs = a.get("device_err", {})
        by_mac = {d.mac.lower(): d.id for d in a["scene"].devices}
        parts.append("<p>IoT mapper estimates (2-sigma ellipses on the floor plan): " + e(", ".join(
            f"{by_mac.get(n.lower(), n + ' (an AP)')} ({x:.2f}, {y:.2f})"
            + (f" error {errs[by_mac[n.lower()]]:.2f} m" if n.lower() in by_mac else "")
            for n, x, y, _ in a["devices"])) + "</p>")

    parts.append('<h2 id="bearing-cdf">Bearing error CDF per algorithm</h2>')
    if any(len(v) for v in a["bearing_errs"].values()):
        _plot_cdf(a["bearing_errs"], out_dir / "bearing_cdf.png")
        parts.append('<img src="bearing_cdf.png" alt="bearing error CDF"><p>Live: the bearing nodes\' '
                     'published estimates; offline: each registered estimator on the recorded CSI (window 1). Truth: '
                     'the simulator\'s line-of-sight AoA at the frame time.</p>')
        for k, why in a.get("offline_failed", {}).items():
            parts.append(missing(f"offline {k}: {why}"))
    else:
        parts.append(missing(a["missing"].get("bearing-cdf", "no bearing could be compared with the truth")))

    parts.append('<h2 id="profiles">Magnitude-phase and bearing-range profiles</h2>')
    if a["images"]:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        for topic, imgs in sorted(a["images"].items()):
            t, img = imgs[-1]
            name = topic.strip("/").replace("/", "_") + ".png"
            plt.imsave(out_dir / name, img)
            parts.append(f'<figure><img src="{e(name)}" alt="{e(topic)}" style="width:360px;image-rendering:pixelated">'
                         f"<figcaption>{e(topic)} at t = {t - a['epoch']:.1f} s</figcaption></figure>")
    else:
        parts.append(missing("no Image message was recorded (bearing nodes absent or publish_profile false)"))

    parts.append('<h2 id="channel-switches">Channel-switch events</h2>')
    if a["switches"]:
        parts.append("<table><tr><th>topic</th><th>from</th><th>to</th><th>downtime (s)</th><th>reason</th></tr>"
                     + "".join(f"<tr><td>{e(s[0])}</td><td>{s[2]}</td><td>{s[3]}</td><td>{s[4]:.3f}</td>"
                               f"<td>{e(s[5])}</td></tr>" for s in a["switches"]) + "</table>")
    else:
        parts.append(missing("no channel switch happened in this run (the robot's CSI node scans and switches only "
                             "when robot_csi_params enable scan_period_s and auto_switch)"))

    parts.append('<h2 id="packets">Packets and drops per receiver</h2><table><tr><th>receiver</th><th>datagrams</th>'
                 "<th>frames published</th><th>frames recorded</th><th>CSI drops</th><th>bearing node in/out</th>"
                 "<th>bearing drops</th></tr>" + "".join(
                     f"<tr><td>{e(p['receiver'])} ({e(p['rx_id'])})</td><td>{p['datagrams']}</td>"
                     f"<td>{p['frames_published']}</td><td>{p['frames_recorded']}</td><td>{e(_fmt(p['csi_drops']))}"
                     f"</td><td>{p['bearing_in']}/{p['bearings_out']}</td><td>{e(_fmt(p['bearing_drops']))}</td></tr>"
                     for p in a["packets"]) + "</table>")
    style = ("body{font-family:sans-serif;max-width:1000px;margin:auto}table{border-collapse:collapse}"
             "td,th{border:1px solid #ccc;padding:2px 6px;text-align:left}.missing{color:#a00}figure{display:inline-block}")
    doc = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>wiros demo {e(a['cfg'].scenario)}</title>"
           f"<style>{style}</style></head><body>{''.join(parts)}</body></html>")
    path = out_dir / "report.html"
    path.write_text(doc, encoding="utf-8")
    return path


__all__ = ["SECTIONS", "acceptance_checks", "analyse", "print_summary", "summary_rows", "write_report"]
