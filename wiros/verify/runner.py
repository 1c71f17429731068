"""``wiros verify`` as a function: read every recording once, feed the sections, write report.html + summary.json.

Each recording is streamed once (:func:`wiros.verify.stream.iter_recording`) into the accumulators its roles ask for
(:mod:`wiros.verify.runs`): stability bins, channel segments, and decimated preprocessed frames for the bearing
sections. Damaged recordings contribute the frames before the damage and a warning naming the file; a section
without the inputs it needs is left out with a note saying what would enable it.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.bearing.algorithms import ALGORITHMS, make_estimator
from wiros.bearing.calibration import Calibration, CalibrationStore, interpolate_poses, read_poses_csv
from wiros.bearing.errors import BearingError, CalibrationError
from wiros.bearing.pipeline import DEFAULT_ALGORITHM
from wiros.bearing.preprocess import preprocess
from wiros.csi.capture import CaptureStats
from wiros.errors import WirosError
from wiros.verify.evaluation import (DEFAULT_CAP, Decimator, Group, Sample, algorithm_accuracy, attach_truth,
                                     calibrate_group, error_stats, errors_deg)
from wiros.verify.runs import Run, RunSet
from wiros.verify.stability import DEFAULT_BIN_S, DEFAULT_MAX_BINS, StabilityAccumulator, fit_drift
from wiros.verify.stream import iter_recording, recording_size_bytes
from wiros.verify.switches import SwitchAccumulator

SUMMARY_VERSION = 1
MAX_LINKS = 16
STATIC_TOLERANCE_M = 0.05
STATIC_TOLERANCE_DEG = 2.0
MIN_STABILITY_FRAMES = 20
MIN_STABILITY_BINS = 3
ACCURACY_FRAMES = 200


@dataclass
class VerifyOptions:
    rssi_threshold_dbm: float = -65.0
    algorithms: tuple[str, ...] = ALGORITHMS
    efficacy_algorithm: str = DEFAULT_ALGORITHM
    bin_s: float = DEFAULT_BIN_S
    max_bins: int = DEFAULT_MAX_BINS
    frames_per_group: int = DEFAULT_CAP
    accuracy_frames: int = ACCURACY_FRAMES
    progress: bool = True


@dataclass
class _RunData:
    run: Run
    n_frames: int = 0
    stats: CaptureStats = field(default_factory=CaptureStats)
    stability: dict = field(default_factory=dict)           # (rx, mac, chan, bw) -> StabilityAccumulator
    switches: SwitchAccumulator | None = None
    groups: dict = field(default_factory=dict)              # (mac, rx, chan, bw) -> (Group, Decimator)
    below_rssi: int = 0
    bad_csi: Counter = field(default_factory=Counter)
    damaged: str | None = None


class Report:
    """Collects warnings, notes and section results (the summary.json content)."""

    def __init__(self) -> None:
        self.warnings: list[str] = []
        self.notes: dict[str, list[str]] = {"stability": [], "calibration": [], "accuracy": [], "switching": []}
        self.sections: dict = {}

    def warn(self, msg: str) -> None:
        self.warnings.append(msg)

    def note(self, section: str, msg: str) -> None:
        self.notes[section].append(msg)


def _read(run: Run, opts: VerifyOptions, report: Report, index: int) -> _RunData:
    data = _RunData(run)
    if "drive" in run.roles:
        data.switches = SwitchAccumulator()
    want_stab = "stability" in run.roles
    want_bearing = bool(run.roles & {"calibration", "test"})
    bar = None
    if opts.progress:
        from tqdm import tqdm

        bar = tqdm(total=recording_size_bytes(run.path), unit="B", unit_scale=True, desc=run.name, leave=False,
                   disable=None)

    def make_sample(frame) -> Sample | None:
        try:
            return Sample(preprocess(frame), frame.rssi_dbm)
        except BearingError as exc:
            data.bad_csi[getattr(exc, "reason", "bad_csi")] += 1
            return None

    try:
        for frame in iter_recording(run.path, stats=data.stats, on_bytes=bar.update if bar is not None else None):
            data.n_frames += 1
            mac = str(frame.txmac).lower()
            if want_stab:
                key = (frame.rx_id, mac, int(frame.chan), int(frame.bw_mhz))
                acc = data.stability.get(key)
                if acc is None and len(data.stability) < MAX_LINKS:
                    try:
                        acc = data.stability[key] = StabilityAccumulator(key[3], opts.bin_s, opts.max_bins)
                    except BearingError as exc:
                        data.bad_csi[getattr(exc, "reason", "bad_csi")] += 1
                if acc is not None:
                    acc.add(frame)
            if data.switches is not None:
                data.switches.add(frame)
            if want_bearing and (run.mac is None or mac == run.mac):
                if frame.rssi_dbm is not None and frame.rssi_dbm < opts.rssi_threshold_dbm:
                    data.below_rssi += 1
                    continue
                gkey = (mac, frame.rx_id, int(frame.chan), int(frame.bw_mhz))
                entry = data.groups.get(gkey)
                if entry is None:
                    if len(data.groups) >= MAX_LINKS:
                        continue
                    entry = data.groups[gkey] = (Group(index, *gkey), Decimator(opts.frames_per_group))
                entry[0].n_seen += 1
                entry[1].offer(lambda: make_sample(frame))
    except WirosError as exc:
        data.damaged = str(exc)
        report.warn(f"{exc} -- analysed the {data.n_frames} frames read before it")
    finally:
        if bar is not None:
            bar.close()
    for group, dec in data.groups.values():
        group.samples = dec.items
    if data.n_frames == 0 and data.damaged is None:
        drops = dict(data.stats.drops) or "none"
        report.warn(f"{run.path}: no CSI frames in the recording (decoder drops: {drops})")
    return data


def _poses(path: Path | None, cache: dict) -> np.ndarray | None:
    if path is None:
        return None
    if path not in cache:
        cache[path] = read_poses_csv(path)
    return cache[path]


# ---------------------------------------------------------------------------------------------------------------
# sections


def _stability(datas: list[_RunData], report: Report, pose_cache: dict) -> list[dict]:
    results = []
    if not any("stability" in d.run.roles for d in datas):
        report.note("stability", "no stability run: give a recording of a static transmitter-receiver pair "
                                 "(minutes to hours; role: stability in a manifest)")
    for d in datas:
        run = d.run
        if "stability" not in run.roles:
            continue
        name = str(run.path)
        if not d.stability or d.n_frames == 0:
            report.note("stability", f"{name}: no usable frames")
            continue
        if not run.explicit and d.switches is not None and len({s.locked_mac for s in d.switches.segments}) > 1:
            report.note("stability", f"{name}: switches between APs during the recording (a drive), not used for "
                                     f"stability")
            continue
        key, acc = max(d.stability.items(), key=lambda kv: kv[1].n_frames)
        others = [(k, a.n_frames) for k, a in d.stability.items() if k != key and a.n_frames]
        same_link = [(k, n) for k, n in others if k[:2] == key[:2]]
        if same_link:
            ignored = ", ".join(f"{k[2]}/{k[3]} MHz: {n} frames" for k, n in same_link)
            report.warn(f"{name}: link {key[1]} -> {key[0]} was recorded on {len(same_link) + 1} channel/bandwidth "
                        f"settings; stability uses {key[2]}/{key[3]} MHz ({acc.n_frames} frames) and ignores "
                        f"{ignored} (a stability run must keep one setting)")
        other_tx = sorted({k[1] for k, _ in others if k[:2] != key[:2]})
        if other_tx:
            report.note("stability", f"{name}: also heard {', '.join(other_tx)}; analysed the most frequent link "
                                     f"{key[1]} -> {key[0]}")
        if acc.t0 is None or acc.n_frames < MIN_STABILITY_FRAMES:
            report.note("stability", f"{name}: only {acc.n_frames} usable frames on {key[2]}/{key[3]} MHz "
                                     f"(need {MIN_STABILITY_FRAMES}); drops: {acc.drops or 'none'}")
            continue
        poses = _poses(run.poses, pose_cache)
        if poses is not None:
            span = np.array([acc.t0, acc.t_last])
            inside = (poses[:, 0] >= span[0]) & (poses[:, 0] <= span[1])
            pts, _ = interpolate_poses(poses, np.concatenate([span, poses[inside, 0]]))
            moved = float(np.max(np.linalg.norm(pts[:, :2] - pts[0, :2], axis=1)))
            turned = float(np.rad2deg(np.max(np.abs(np.angle(np.exp(1j * (pts[:, 2] - pts[0, 2])))))))
            if moved > STATIC_TOLERANCE_M or turned > STATIC_TOLERANCE_DEG:
                report.note("stability", f"{name}: the receiver moves {moved:.2f} m / {turned:.1f} deg during the "
                                         f"recording (poses); stability needs a static pair, skipped")
                continue
        series = acc.series()
        if len(series.t_s) < MIN_STABILITY_BINS or len(series.chains) < 2:
            report.note("stability", f"{name}: too short ({len(series.t_s)} time bins, {len(series.chains)} chains)")
            continue
        chains = fit_drift(series)
        results.append({"file": name, "rx_id": key[0], "txmac": key[1], "chan": key[2], "bw_mhz": key[3],
                        "n_frames": acc.n_frames, "duration_s": float(acc.t_last - acc.t0), "bin_s": series.bin_s,
                        "n_bins": int(len(series.t_s)), "reference_chain": series.ref_chain, "drops": acc.drops,
                        "chains": [vars(c) for c in chains], "_series": series})
    return results


def _pick_groups(d: _RunData) -> list[Group]:
    """The groups of the run's transmitter (its ``mac``, else the most frequent one)."""
    groups = [g for g, _ in d.groups.values()]
    if not groups:
        return []
    if d.run.mac is None:
        counts: Counter[str] = Counter()
        for g in groups:
            counts[g.txmac] += g.n_seen
        mac = counts.most_common(1)[0][0]
        groups = [g for g in groups if g.txmac == mac]
    return groups


def _bearing_sections(datas: list[_RunData], array: ArrayGeometry, opts: VerifyOptions, report: Report,
                      pose_cache: dict) -> tuple[dict | None, dict | None]:
    cal_runs = [d for d in datas if "calibration" in d.run.roles]
    test_runs = [d for d in datas if "test" in d.run.roles]
    if not test_runs:
        why = "no test runs: give --poses and --tx (ground truth) or a --manifest with role: test runs"
        report.note("calibration", why)
        report.note("accuracy", why)
        return None, None
    for d in cal_runs + test_runs:
        poses, tx_xy = _poses(d.run.poses, pose_cache), d.run.tx_xy
        assert poses is not None and tx_xy is not None, "calibration and test runs have poses and tx (runs.py)"
        for g in _pick_groups(d):
            n = attach_truth(g, poses, tx_xy, np.deg2rad(d.run.mount_yaw_deg))
            if n:
                report.note("calibration", f"{d.run.path}: {n} kept frames outside the poses' time span ignored")
    computed: dict[tuple, tuple[Calibration, str]] = {}
    for d in cal_runs:
        groups = _pick_groups(d)
        if not groups:
            report.warn(f"{d.run.path}: calibration run without usable frames (below RSSI threshold: "
                        f"{d.below_rssi}, bad CSI: {dict(d.bad_csi) or 'none'})")
        for g in groups:
            try:
                fitted = calibrate_group(g, array)
            except CalibrationError as exc:
                report.warn(f"{d.run.path}: calibration of {g.key} failed: {exc}")
                continue
            computed[g.key + (d.run.reset,)] = (fitted, f"calibration run {d.run.name} (reset {d.run.reset})")
    stores: dict[tuple, CalibrationStore] = {}

    def file_store(run: Run) -> CalibrationStore:
        key = tuple(run.calibration)
        if key not in stores:
            store = CalibrationStore()
            for p in run.calibration:
                try:
                    for c in CalibrationStore.from_paths([p])._by_key.values():
                        store.add(c)
                except WirosError as exc:
                    report.warn(f"calibration file ignored: {exc}")
            stores[key] = store
        return stores[key]

    est = make_estimator(opts.efficacy_algorithm, array)
    per_group = []
    accuracy_pool: list[tuple[Sample, Calibration | None, str]] = []
    for d in test_runs:
        groups = _pick_groups(d)
        if not any(g.samples for g in groups):
            report.warn(f"{d.run.path}: test run without usable frames with ground truth (below RSSI threshold "
                        f"{opts.rssi_threshold_dbm:g} dBm: {d.below_rssi}, bad CSI: {dict(d.bad_csi) or 'none'})")
            continue
        for g in groups:
            if not g.samples:
                continue
            reset = d.run.reset
            cal: Calibration | None = None
            source: str | None = None
            got = computed.get(g.key + (reset,)) or computed.get(("", g.chan, g.bw_mhz, reset))
            if got is not None:
                cal, source = got
            else:
                fc = file_store(d.run).resolve(*g.key)
                if fc is not None:
                    cal, source = fc, "calibration file"
            if cal is None:
                report.note("calibration", f"{d.run.path}: no calibration for rx {g.rx_id} channel {g.chan}/"
                                           f"{g.bw_mhz} MHz (reset {reset}); shown uncalibrated only. Add a "
                                           f"calibration run on this channel for reset {reset} to the manifest, "
                                           f"or pass --calibration FILE for this key")
            stale = [(c, s) for k, (c, s) in computed.items() if k[:3] == g.key and k[3] != reset]
            uncal = errors_deg(g.samples, est, array, None, g.rx_id)
            calibrated = errors_deg(g.samples, est, array, cal, g.rx_id) if cal is not None else np.zeros(0)
            stale_err = np.concatenate([errors_deg(g.samples, est, array, c, g.rx_id) for c, _ in stale]) \
                if stale else np.zeros(0)
            per_group.append({"file": str(d.run.path), "reset": reset, "rx_id": g.rx_id, "txmac": g.txmac,
                              "chan": g.chan, "bw_mhz": g.bw_mhz, "n_frames_seen": g.n_seen,
                              "calibration_source": source, "uncalibrated": error_stats(uncal),
                              "calibrated": error_stats(calibrated),
                              "stale_calibration": error_stats(stale_err) if stale else None,
                              "_err": {"uncalibrated": uncal, "calibrated": calibrated, "stale": stale_err}})
            accuracy_pool.extend((s, cal, g.rx_id) for s in g.samples)
    calibration = None
    if per_group and any(r["calibration_source"] for r in per_group):
        calibration = {"estimator": opts.efficacy_algorithm, "rssi_threshold_dbm": opts.rssi_threshold_dbm,
                       "per_run": per_group,
                       "per_channel": _aggregate(per_group, lambda r: f"{r['chan']}/{r['bw_mhz']}"),
                       "per_reset": _aggregate(per_group, lambda r: str(r["reset"])),
                       "computed_calibrations": sorted(f"{k[0]} {k[1]}/{k[2]} reset {k[3]}" for k in computed)}
    elif per_group:
        report.note("calibration", "no calibration for any test run: add calibration runs (role: calibration) "
                                   "to the manifest or pass --calibration")
    accuracy = None
    if accuracy_pool:
        step = max(1, int(np.ceil(len(accuracy_pool) / opts.accuracy_frames)))
        pool = accuracy_pool[::step]
        res = algorithm_accuracy(pool, array, list(opts.algorithms))
        n_cal = sum(1 for _, c, _ in pool if c is not None)
        if n_cal < len(pool):
            report.note("accuracy", f"{len(pool) - n_cal} of {len(pool)} frames have no calibration (uncalibrated "
                                    f"errors included)")
        accuracy = {"rssi_threshold_dbm": opts.rssi_threshold_dbm, "n_frames": len(pool),
                    "n_calibrated": n_cal,
                    "below_threshold_dropped": int(sum(d.below_rssi for d in test_runs)),
                    "algorithms": {name: {**error_stats(e), "ms_per_packet": float(np.mean(t) * 1e3) if t.size else None}
                                   for name, (e, t) in res.items()},
                    "_err": {name: e for name, (e, _) in res.items()}}
    return calibration, accuracy


def _aggregate(rows: list[dict], key) -> dict:
    out: dict[str, dict] = {}
    for r in rows:
        out.setdefault(key(r), {"uncalibrated": [], "calibrated": [], "stale": []})
        for kind in ("uncalibrated", "calibrated", "stale"):
            out[key(r)][kind].append(r["_err"][kind])
    return {k: {kind: error_stats(np.concatenate(v) if v else np.zeros(0)) for kind, v in d.items()}
            | {"_err": {kind: np.concatenate(v) if v else np.zeros(0) for kind, v in d.items()}}
            for k, d in sorted(out.items(), key=lambda kv: [int(x) if x.isdigit() else x for x in kv[0].split('/')])}


def _switching(datas: list[_RunData], report: Report, pose_cache: dict) -> list[dict]:
    out = []
    for d in datas:
        if d.switches is None or not d.switches.segments:
            continue
        events = d.switches.events()
        if not events:
            if d.run.explicit:
                report.note("switching", f"{d.run.path}: stays on channel {d.switches.segments[0].chan}; no switch "
                                         f"events")
            continue
        downs = np.array([e.downtime_s for e in events])
        poses = _poses(d.run.poses, pose_cache)
        if poses is None:
            report.note("switching", f"{d.run.path}: no poses; the path map needs --poses (timeline only)")
        out.append({"file": str(d.run.path), "n_frames": d.n_frames,
                    "segments": [{"chan": s.chan, "bw_mhz": s.bw_mhz, "t_first": s.t_first, "t_last": s.t_last,
                                  "n_frames": s.n_frames, "locked_mac": s.locked_mac,
                                  "locked_rssi_dbm": s.mean_rssi(s.locked_mac)} for s in d.switches.segments],
                    "switches": [{**vars(e), "downtime_s": e.downtime_s} for e in events],
                    "n_switches": len(events), "median_downtime_s": float(np.median(downs)),
                    "max_downtime_s": float(np.max(downs)), "_poses": poses})
    if not out:
        report.note("switching", "no recording changes channel: give a recording of a drive with automatic "
                                 "switching (role: drive), with --poses for the path map")
    return out


def verify(runset: RunSet, array: ArrayGeometry, out_dir: str | Path, options: VerifyOptions | None = None) -> dict:
    """Run every section the inputs allow; write ``report.html``, PNG figures and ``summary.json`` into ``out_dir``.
    Returns the summary (as written)."""
    from wiros.bearing.blas import limit_blas_threads
    from wiros.verify import render

    limit_blas_threads(1)
    opts = options or VerifyOptions()
    unknown = set(opts.algorithms) - set(ALGORITHMS)
    if unknown:
        raise WirosError(f"unknown algorithms {sorted(unknown)}; registered: {', '.join(ALGORITHMS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = Report()
    pose_cache: dict = {}
    for run in runset.runs:
        if run.poses is not None:
            try:
                _poses(run.poses, pose_cache)
            except WirosError as exc:
                report.warn(f"poses ignored: {exc}")
                run.poses = None
                run.roles = run.roles - {"calibration", "test"}
    datas = [_read(run, opts, report, i) for i, run in enumerate(runset.runs)]
    stability = _stability(datas, report, pose_cache)
    calibration, accuracy = _bearing_sections(datas, array, opts, report, pose_cache)
    switching = _switching(datas, report, pose_cache)
    aps = render.load_aps(runset.aps, report) if runset.aps else None
    figures = render.render_all(out, array, stability, calibration, accuracy, switching, aps)
    summary = {
        "version": SUMMARY_VERSION,
        "array": array.name,
        "inputs": [{"file": str(d.run.path), "roles": sorted(d.run.roles), "reset": d.run.reset,
                    "frames": d.n_frames, "datagrams": d.stats.datagrams, "decoder_drops": dict(d.stats.drops),
                    "damaged": d.damaged} for d in datas],
        "warnings": report.warnings,
        "notes": {k: v for k, v in report.notes.items()},
        "sections": {"stability": bool(stability), "calibration": calibration is not None,
                     "accuracy": accuracy is not None, "switching": bool(switching)},
        "stability": _public(stability),
        "calibration": _public(calibration),
        "accuracy": _public(accuracy),
        "switching": _public(switching),
        "figures": figures,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=_json_default))
    render.write_html(out / "report.html", summary)
    return summary


def _public(obj):
    """Drop the private (underscore) entries used for plotting."""
    if isinstance(obj, dict):
        return {k: _public(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, list):
        return [_public(v) for v in obj]
    return obj


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)


__all__ = ["VerifyOptions", "verify"]
