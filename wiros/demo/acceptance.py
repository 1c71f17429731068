"""The acceptance criteria of the bearing and app issues, checked on a demo run's summary, and why a failed one
failed (from what the run recorded)."""

from __future__ import annotations

import math
from typing import Any, Mapping

from wiros.demo.results import AcceptanceRow, DemoAnalysis, format_value

RELOC_OK_M = 1.0                # re-localised: localizer error below this ...
RELOC_HOLD_S = 2.0              # ... for this long
ATE_GAIN_MIN_X = 6.0            # SLAM: ATE >= 6x smaller than odometry (P2SLAM's claim) ...
ATE_GAIN_MIN_ODOM_M = 3.0       # ... measured where odometry has drifted > 3 m (tests/test_slam.py asserts it too)
AP_ERROR_MAX_M = 0.5            # SLAM AP positions, median
DEVICE_ERROR_MAX_M = 0.5        # IoT devices, median
AOA_ERROR_MAX_DEG = 3.0         # calibrated bearings, median
TRACK_ERROR_MAX_M = 0.8         # localizer track mode, median (criterion set on the real WiROS data)


def acceptance_checks(summary: Mapping[str, Any]) -> list[AcceptanceRow]:
    """(criterion, threshold, this run, verdict) for each acceptance number of the bearing and app issues that the
    run of ``summary`` (:attr:`DemoAnalysis.summary <wiros.demo.results.DemoAnalysis>`) can measure.

    Each criterion was set on one scene (or on the real WiROS data). On that scene the verdict is ``pass`` or
    ``FAIL``, or ``n/a: why`` when the run cannot show it (e.g. too short a path). Criteria set elsewhere are not
    this scene's to meet (a 30 m corridor link is not the calibration scene's 5 m open space): their verdict is
    ``other scene: met`` or ``other scene: not met``, shown for reference. Criteria of the demo itself (re-localized,
    no CSI drops) apply on every scene."""
    s = summary
    scene = s.get("scene")
    rows: list[AcceptanceRow] = []

    def add(name: str, threshold: str, value: Any, ok: bool | None, why: str = "", set_on: str | None = None) -> None:
        if value is None or (isinstance(value, float) and not math.isfinite(value)):
            rows.append(AcceptanceRow(name, threshold, "not measured", f"n/a: {why or 'no data'}"))
        elif set_on is not None and set_on != scene and ok is not None:
            rows.append(AcceptanceRow(name, threshold, format_value(value),
                                      "other scene: met" if ok else "other scene: not met"))
        else:
            rows.append(AcceptanceRow(name, threshold, format_value(value),
                                      "pass" if ok else (f"n/a: {why}" if ok is None else "FAIL")))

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


def failure_reasons(a: DemoAnalysis) -> dict[str, str]:
    """One line per failed criterion of ``a.acceptance`` saying why, from what the run recorded."""
    s: Mapping[str, Any] = a.summary
    out: dict[str, str] = {}
    fmt = format_value
    for name, _, _, verdict in a.acceptance:
        if verdict != "FAIL":
            continue
        if name.startswith("odometry / SLAM ATE"):
            out[name] = (f"SLAM ATE {fmt(s.get('slam_path_ate_pre_kidnap_m', s.get('slam_ate_pre_kidnap_m')))} m "
                         f"against odometry {fmt(s.get('odometry_ate_pre_kidnap_m'))} m; APs mapped "
                         f"{s.get('aps_mapped', '?')}; {s.get('bearings_published', 0)} bearings published")
        elif name.startswith("AP position error"):
            worst = max(((k, ap.error_m) for k, ap in a.ap_est.items()), key=lambda kv: kv[1], default=None)
            out[name] = f"APs mapped {s.get('aps_mapped', '?')}" + (
                f"; worst {worst[0]} at {worst[1]:.2f} m" if worst else "")
        elif name.startswith("re-localized"):
            out[name] = (f"the localizer never held an error < {RELOC_OK_M:g} m for {RELOC_HOLD_S:g} s after the "
                         f"kidnap (median error after it {fmt(s.get('reloc_error_m'))} m; SLAM re-anchors "
                         f"{s.get('slam_reanchors', 0)})")
        elif name.startswith("IoT device"):
            out[name] = (f"devices mapped {s.get('devices_mapped', '0')}; errors {s.get('device_errors_m', {})}; "
                         f"channel switches of the robot: {s.get('channel_switches', 0)}")
        elif name.startswith("CSI drops"):
            by = {}
            for p in a.packets:
                for k, v in p.csi_drops.items():
                    if k != "mac_filter":
                        by[f"{p.receiver}:{k}"] = v
            out[name] = "drops " + ", ".join(f"{k} {v}" for k, v in sorted(by.items()))
        elif name.startswith("published CSI frames"):
            short = [f"{p.receiver} {p.frames_recorded}/{p.frames_published}" for p in a.packets
                     if p.frames_recorded < p.frames_published]
            out[name] = "the recorder missed frames of " + (", ".join(short) or "no receiver (bearings short)")
        else:
            out[name] = "see the report"
    return out


__all__ = ["AOA_ERROR_MAX_DEG", "AP_ERROR_MAX_M", "ATE_GAIN_MIN_ODOM_M", "ATE_GAIN_MIN_X", "DEVICE_ERROR_MAX_M",
           "RELOC_HOLD_S", "RELOC_OK_M", "TRACK_ERROR_MAX_M", "acceptance_checks", "failure_reasons"]
