"""A demo run's analysis: every number of the report computed from what the run recorded (never from fixtures).

:func:`analyse` replays the simulator's ground truth (same scene, seed and kidnap as the routers) against a
:class:`~wiros.demo.recorder.Recording`: robot path errors, the localizer's re-localization, the SLAM AP map, the IoT
device map, bearing errors (live, and every registered estimator offline on the recorded CSI) and the packet
counters, into a :class:`~wiros.demo.results.DemoAnalysis` whose ``summary`` is ``summary.json``. A section whose
inputs are missing says so, and why (``DemoAnalysis.missing``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from wiros.convention import wrap_angle_array

from wiros.demo.acceptance import RELOC_HOLD_S, RELOC_OK_M, acceptance_checks, failure_reasons
from wiros.demo.graph import GraphPlan
from wiros.demo.recorder import Recorder, Recording, per_key_totals
from wiros.demo.results import ApEstimate, DemoAnalysis, DeviceEstimate, ReceiverPackets, Track
from wiros.demo.scenario import DemoConfig, apply_kidnap
from wiros.sim.engine import Simulator
from wiros.sim.scene import Scene

KIDNAP_MARGIN_S = 0.1          # samples this close before the teleport count neither before nor after it


def _rmse(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e)))) if len(e) else math.nan


def _topic(d: dict, *needles: str) -> str | None:
    for k in sorted(d):
        if all(n in k for n in needles):
            return k
    return None


def _bearing_errors(sim: Simulator, records: Iterable[tuple], epoch: float) -> np.ndarray:
    """|AoA error| (rad) of (t, rx_id, txmac, aoa, ...) records against the simulator's LoS truth."""
    out = []
    for t, rx, tx, aoa, *_ in records:
        try:
            g = sim.ground_truth(rx, tx, t - epoch)
        except Exception:  # noqa: BLE001 - a transmitter not in the scene (e.g. a foreign MAC) is skipped
            continue
        err = abs(float(wrap_angle_array(aoa - g.aoa_rad)))
        if sim.radio(rx).array.is_linear:               # a linear array reports a half-plane: fold the twin
            err = min(err, abs(float(wrap_angle_array(math.pi - aoa - g.aoa_rad))))
        out.append(err)
    return np.array(out)


def _offline_errors(cfg: DemoConfig, sim: Simulator, rec: Recording,
                    epoch: float) -> tuple[dict[str, np.ndarray], dict[str, str]]:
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


def _track(rows: Any, a: DemoAnalysis, robot: str) -> Track:
    """A recorded track (rows t, x, y, yaw, ...) in simulated time, with its position error against the truth."""
    d = np.asarray(rows, float)
    t = d[:, 0] - a.epoch
    e = np.hypot(*(d[:, 1:3] - a.sim.trajectory(robot).pose_at(t)[:, :2]).T)
    return Track(np.column_stack([t, d[:, 1:4]]), e)


def _robot_path(a: DemoAnalysis, rec: Recording, robot: str, k_at: float, k_pre: float, out_dir: Path) -> None:
    """Truth, odometry, SLAM's online poses and its optimised path; their ATE before / after the kidnap."""
    s, missing, plan = a.summary, a.missing, a.plan
    odom = np.array(rec.odom.get("/odom", []), float).reshape(-1, 4)
    if len(odom):
        t = odom[:, 0] - a.epoch
        truth = a.sim.trajectory(robot).pose_at(t)
        e_odom = np.hypot(*(odom[:, 1:3] - truth[:, :2]).T)
        a.tracks["truth"] = Track(np.column_stack([t, truth]))
        a.tracks["odom"] = Track(np.column_stack([t, odom[:, 1:]]), e_odom)
        pre = t < k_pre
        s["odometry_ate_pre_kidnap_m"] = _rmse(e_odom[pre])
        if (~pre).any():
            s["odometry_ate_post_kidnap_m"] = _rmse(e_odom[~pre])
        s["odometry_ate_all_m"] = _rmse(e_odom)
    else:
        missing["path"] = "no odometry was recorded on /odom"
    slam_topic = _topic(rec.poses, "slam", "pose")
    if slam_topic and len(rec.poses[slam_topic]):
        tr = a.tracks["slam"] = _track(rec.poses[slam_topic], a, robot)
        t, e = tr.t_s, tr.error_m
        assert e is not None, "_track gives the error"
        s["slam_ate_pre_kidnap_m"] = _rmse(e[t < k_pre])
        if (t >= k_at).any():
            s["slam_ate_post_kidnap_m"] = _rmse(e[t >= k_at])
        s["slam_ate_all_m"] = _rmse(e)
        if "odometry_ate_pre_kidnap_m" in s and s["slam_ate_pre_kidnap_m"] > 0:
            s["slam_gain_pre_kidnap_x"] = s["odometry_ate_pre_kidnap_m"] / s["slam_ate_pre_kidnap_m"]
    else:
        missing["slam"] = ("slam_node not in the graph: " + plan.missing["slam"] if "slam" in plan.missing
                           else "no SLAM pose was recorded")
    # the optimised keyframe path of SLAM's last nav_msgs/Path: what the acceptance tests score (wiros_slam tests)
    path_topic = _topic(rec.paths, "slam")
    if path_topic and len(rec.paths[path_topic]):
        tr = a.tracks["slam_path"] = _track(rec.paths[path_topic], a, robot)
        t, e = tr.t_s, tr.error_m
        assert e is not None, "_track gives the error"
        if (t < k_pre).any():
            s["slam_path_ate_pre_kidnap_m"] = _rmse(e[t < k_pre])
        s["slam_path_ate_all_m"] = _rmse(e)
        if s.get("slam_path_ate_pre_kidnap_m", 0) > 0 and "odometry_ate_pre_kidnap_m" in s:
            s["slam_path_gain_pre_kidnap_x"] = s["odometry_ate_pre_kidnap_m"] / s["slam_path_ate_pre_kidnap_m"]
    slam_log = out_dir / "run" / "logs" / "slam.log"
    if slam_topic and slam_log.is_file():
        s["slam_reanchors"] = slam_log.read_text(errors="replace").count("relocalized at")


def _relocalization(a: DemoAnalysis, rec: Recording, robot: str, k_at: float) -> None:
    """The kidnapped localizer: when it re-localized after the teleport, its error then and before."""
    s, plan = a.summary, a.plan
    slam_topic = _topic(rec.poses, "slam", "pose")
    loc_topic = next((k for k in sorted(rec.poses) if k != slam_topic and ("initialpose" in k or "local" in k)), None)
    if plan.kidnap is None:
        a.missing["reloc"] = "this scenario has no kidnap"
    elif loc_topic and len(rec.poses[loc_topic]):
        tr = a.tracks["loc"] = _track(rec.poses[loc_topic], a, robot)
        t, e = tr.t_s, tr.error_m
        assert e is not None, "_track gives the error"
        after = t >= k_at
        t_ok = math.nan
        for i in np.flatnonzero(after & (e < RELOC_OK_M)):
            hold = after & (t >= t[i]) & (t <= t[i] + RELOC_HOLD_S)
            if np.all(e[hold] < RELOC_OK_M) and t[hold][-1] - t[i] >= min(RELOC_HOLD_S, a.duration_s - t[i]) - 0.3:
                t_ok = float(t[i])
                break
        s["reloc_time_s"] = t_ok - k_at if math.isfinite(t_ok) else math.nan
        s["reloc_error_m"] = float(np.median(e[t >= t_ok])) if math.isfinite(t_ok) else \
            (float(np.median(e[after])) if after.any() else math.nan)
        s["localizer_error_pre_kidnap_m"] = float(np.median(e[~after])) if (~after).any() else math.nan
        rows = np.asarray(rec.poses[loc_topic], float)
        if rows.shape[1] >= 7 and (~after).any():     # the fixes' reported 1-sigma, sqrt(trace / 2) of their cov
            sig = np.sqrt(np.clip((rows[~after, 4] + rows[~after, 6]) / 2.0, 0.0, None))
            s["localizer_sigma_pre_kidnap_m"] = float(np.nanmedian(sig)) if np.isfinite(sig).any() else math.nan
    else:
        a.missing["reloc"] = ("localizer not in the graph: " + plan.missing["localizer"]
                              if "localizer" in plan.missing else "no localizer pose was recorded")


def _ap_map(a: DemoAnalysis, rec: Recording) -> None:
    """The AP map from the SLAM markers (a sphere per AP, scale = max(0.2, 2 sigma_xy), its id in a text marker)."""
    s, plan, scene = a.summary, a.plan, a.scene
    mk_topic = _topic(rec.markers, "slam")
    est = {}
    if mk_topic:
        rows = rec.markers[mk_topic]
        texts = {mid: text for _, mid, mtype, _, _, _, text in rows if mtype == 9}
        for _, mid, mtype, x, y, scale, _ in rows:
            if mtype == 2 and (mid + 2) in texts:
                est[texts[mid + 2]] = (x, y, max(scale, 0.2) / 2)
    if est:
        a.ap_est = {k: ApEstimate(x, y, sig, math.hypot(x - scene.radio(k).pose[0], y - scene.radio(k).pose[1]))
                    for k, (x, y, sig) in est.items()}
        s["aps_mapped"] = f"{len(est)}/{len(plan.aps)}"
        s["ap_error_median_m"] = float(np.median([ap.error_m for ap in a.ap_est.values()]))
        s["ap_sigma_median_m"] = float(np.median([ap.sigma_m for ap in a.ap_est.values()]))   # reported, 1-sigma
    else:
        a.missing["aps"] = ("slam_node not in the graph: " + plan.missing["slam"] if "slam" in plan.missing else
                            "the SLAM back end published no AP estimate during the run (APs enter its map once "
                            "their bearings have enough parallax)")
        s["aps_mapped"] = f"0/{len(plan.aps)}"


def _device_map(a: DemoAnalysis, rec: Recording) -> None:
    """The IoT mapper's transmitters (text markers at their estimates, LINE_STRIP ellipses) against the scene's."""
    s, scene = a.summary, a.scene
    dev_topic = _topic(rec.markers, "iot")
    if dev_topic:
        lines = rec.marker_lines.get(dev_topic, {})
        truth_by_mac = {d.mac.lower(): d for d in scene.devices}
        a.devices = [DeviceEstimate(text, x, y, lines.get(mid), truth_by_mac[text.lower()].id
                                    if text.lower() in truth_by_mac else None)
                     for _, mid, mtype, x, y, _, text in rec.markers[dev_topic] if mtype == 9]
        dev_err = {truth_by_mac[d.mac.lower()].id: math.hypot(d.x_m - truth_by_mac[d.mac.lower()].pose[0],
                                                               d.y_m - truth_by_mac[d.mac.lower()].pose[1])
                   for d in a.devices if d.mac.lower() in truth_by_mac}
        a.device_err_m = dev_err
        s["devices_mapped"] = f"{len(dev_err)}/{len(scene.devices)}"
        s["device_errors_m"] = {k: round(v, 2) for k, v in sorted(dev_err.items())}
        if dev_err:
            s["device_error_median_m"] = float(np.median(list(dev_err.values())))
        others = sorted(d.mac for d in a.devices if d.mac.lower() not in truth_by_mac)
        if others:   # APs the robot hears are transmitters too: the mapper triangulates them as well
            s["iot_other_transmitters"] = len(others)
        if not dev_err:
            a.missing["devices"] = "the IoT mapper resolved none of the scene's devices"
    else:
        a.missing["devices"] = ("iot_mapper not in the graph: " + a.plan.missing.get("iot", "")) \
            if "iot" in a.plan.missing else "the IoT mapper published no device estimate"


def _bearings(a: DemoAnalysis, rec: Recording) -> None:
    """Bearing errors: the nodes' own, and every registered algorithm offline on the recorded CSI."""
    s = a.summary
    online = [r for k, v in rec.bearings.items() for r in v]
    errs: dict[str, np.ndarray] = {}
    if online:
        errs[f"{a.cfg.algorithm} (bearing_node, live)"] = _bearing_errors(a.sim, online, a.epoch)
    if any(rec.frames.values()):
        off, a.offline_failed = _offline_errors(a.cfg, a.sim, rec, a.epoch)
        errs.update({f"{k} (offline)": v for k, v in off.items()})
    else:
        a.missing["bearing-cdf"] = "no CSI frames were recorded"
    a.bearing_errs_rad = errs
    for k, v in errs.items():
        if len(v):
            s[f"bearing_median_err_deg[{k}]"] = float(np.degrees(np.median(v)))
    for k, why in a.offline_failed.items():
        s[f"bearing_median_err_deg[{k} (offline)]"] = why if why.startswith("n/a") else f"failed: {why}"


def _packets(a: DemoAnalysis, rec: Recording) -> None:
    """Per receiver: datagrams, frames published / recorded, drops, bearing node in / out; and the totals."""
    s = a.summary
    for r in a.plan.routers:
        ns = f"/{r.radio}"
        st = rec.status.get(f"{ns}/status", {})
        bst = per_key_totals(rec.status_keys.get(f"{ns}/bearing_status", {}))
        a.packets.append(ReceiverPackets(
            receiver=r.radio, rx_id=r.address, datagrams=st.get("datagrams_received", 0),
            frames_published=st.get("frames_published", 0), frames_recorded=rec.csi_counts.get(f"{ns}/csi", 0),
            csi_drops=dict(st.get("drops", {})), bearing_in=bst.get("datagrams_received", 0),
            bearings_out=bst.get("frames_published", 0), bearing_drops=bst.get("drops", {}),
            bearings_recorded=len(rec.bearings.get(f"{ns}/bearing_estimate", []))))
    packets = a.packets
    s["frames_published_by_receiver"] = {p.receiver: p.frames_published for p in packets}
    s["bearings_by_receiver"] = {p.receiver: p.bearings_recorded for p in packets}
    s["frames_published"] = sum(p.frames_published for p in packets)
    s["frames_recorded"] = sum(p.frames_recorded for p in packets)
    s["csi_drops"] = sum(sum(p.csi_drops.get(k, 0) for k in p.csi_drops if k != "mac_filter") for p in packets)
    s["bearings_published"] = sum(p.bearings_out for p in packets)
    s["bearings_recorded"] = sum(p.bearings_recorded for p in packets)
    ages = np.asarray([x for x in rec.csi_age_s if math.isfinite(x)], float)
    if ages.size:       # scene time when the recorder got a CSI frame minus its stamp: stamping + delivery delay
        s["csi_stamp_age_p50_s"] = round(float(np.median(ages)), 4)
        s["csi_stamp_age_p95_s"] = round(float(np.percentile(ages, 95)), 4)


def analyse(cfg: DemoConfig, plan: GraphPlan, rec_obj: Recorder, epoch: float | None, duration_s: float,
            out_dir: Path, *, failure: str | None = None, wall_s: float = math.nan,
            children: Sequence[Any] | None = None, recorder_error: str | None = None,
            pacing: Mapping[str, Any] | None = None) -> DemoAnalysis:
    """Everything the report shows, from the run (see the module docstring): ``rec_obj`` is the
    :class:`~wiros.demo.recorder.Recorder` (its ``rec``), ``epoch`` the wall time of simulated time 0, ``out_dir``
    the run's output directory (for SLAM's log), ``children`` the supervisor's processes (exit codes), ``pacing``
    the scene clock's counters (:mod:`wiros.demo.clock`)."""
    rec: Recording = rec_obj.rec
    scene = Scene.load(plan.scene_path)
    sim = Simulator(scene, seed=cfg.seed)
    if plan.kidnap:
        apply_kidnap(sim, plan.kidnap)
    robot = plan.robot.radio
    summary: dict[str, Any] = {"scenario": cfg.scenario, "scene": cfg.scene, "duration_sim_s": duration_s,
                               "wall_s": round(wall_s, 1), "ssh": plan.ssh, "failure": failure}
    a = DemoAnalysis(cfg=cfg, plan=plan, scene=scene, sim=sim, epoch=epoch if epoch is not None else math.nan,
                     duration_s=duration_s, wall_s=wall_s, failure=failure, recorder_error=recorder_error,
                     missing_nodes=dict(plan.missing), summary=summary)
    k_at = plan.kidnap.at_s if plan.kidnap else math.inf
    # "before the kidnap" ends a little early: a sample stamped within a few ms of the teleport may already see it
    k_pre = k_at - KIDNAP_MARGIN_S

    _robot_path(a, rec, robot, k_at, k_pre, out_dir)
    _relocalization(a, rec, robot, k_at)
    _ap_map(a, rec)
    _device_map(a, rec)
    _bearings(a, rec)
    a.images = {k: v for k, v in rec.images.items() if v}
    a.switches = list(rec.switches)
    summary["channel_switches"] = len(rec.switches)
    _packets(a, rec)
    # the scene clock's pacing: how often and how long it waited for a consumer (wiros.demo.clock)
    for key, name in (("pauses", "clock_pauses"), ("paused_wall_s", "clock_paused_wall_s"),
                      ("worst_lag_s", "worst_consumer_lag_s"), ("pause_timeouts", "clock_pause_timeouts")):
        if pacing and key in pacing:
            summary[name] = pacing[key]
    if math.isfinite(wall_s) and wall_s > 0:
        summary["sim_rate_x"] = round(duration_s / wall_s, 3)
    summary["processes_exit_codes"] = {c.spec.name: c.exit_code for c in (children or [])}
    if cfg.real_error_model:
        from wiros.demo.real_errors import replay_real_errors

        try:
            a.real_errors = replay_real_errors(a, rec, out_dir / "run", cfg.real_error_model)
            summary.update(a.real_errors.summary())
        except Exception as exc:  # noqa: BLE001 - the offline replay failing must not lose the report
            a.missing["real-errors"] = f"the offline replay failed: {type(exc).__name__}: {exc}"
            summary["real_model_failure"] = a.missing["real-errors"]
    a.acceptance = acceptance_checks(summary)
    a.fail_reasons = failure_reasons(a)
    return a


__all__ = ["KIDNAP_MARGIN_S", "analyse"]
