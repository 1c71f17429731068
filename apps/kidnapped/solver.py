"""The kidnapped-robot localizer used by the CLI, the ROS node and the tests (ROS-free).

:func:`localize` turns APs + bearings into :class:`Fix` rows in ``snapshot`` mode (:mod:`kidnapped.snapshot`) or
``track`` mode (:mod:`kidnapped.track`). AP-side bearings are those received at an AP (``rx_id`` of an AP in the APS
file) from the robot (``txmac == robot_id`` when given). Robot-side bearings (``rx_id == robot_id``, ``txmac`` = an
AP's MAC) make the robot yaw observable: ``yaw = circular mean(world bearing robot->AP − AoA)`` at the fix.

Snapshot mode associates the APs' bearings either by time (``association="time"``: sliding windows of ``window_s``)
or by frame (``"seq"``: one fix per :class:`kidnapped.associate.Transmission`, for routers with unsynchronised
clocks); ``"auto"`` picks ``seq`` when the routers share sequence numbers. :func:`summarize` condenses the fixes of a
static transmitter into one position with an honest covariance. Time-associated bearings are first corrected by each
link's causal bias estimate (:func:`kidnapped.linkbias.calibrate_bearings`; ``link_bias`` in snapshot mode,
``track_link_bias`` in track mode); seq-associated fixes are not.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass

import numpy as np

from wiros.bearing.types import Bearing
from wiros.errors import ParameterError
from kidnapped.aps import AccessPoint
from kidnapped.associate import ap_side, associate, resolve_mode, transmission_arrays
from kidnapped.config import LocalizerConfig
from kidnapped.linkbias import calibrate_bearings
from kidnapped.snapshot import BearingArrays, snapshot_batch, snapshot_rows
from kidnapped.track import Odometry, track_batch

MODES = ("snapshot", "track")
FIX_COLUMNS = ("t", "x", "y", "yaw", "sigma_xy", "cov_xx", "cov_xy", "cov_yy", "txmac", "n_aps")
SUMMARY_COLUMNS = ("txmac", "n_fixes", "x", "y", "cov_xx", "cov_xy", "cov_yy", "ellipse_a_m", "ellipse_b_m",
                   "ellipse_angle_deg")
_NAN = float("nan")


@dataclass
class Fix:
    """One position fix: ``sigma_xy = sqrt(trace(cov) / 2)`` (m), ``cov_*`` the 2x2 covariance (m², NaN when
    unknown), ``txmac`` the transmitter ("" when the fix mixes or does not know it), ``n_aps`` APs used (0 =
    unknown, e.g. track mode)."""

    t: float
    x: float
    y: float
    yaw: float | None
    sigma_xy: float
    cov_xx: float = _NAN
    cov_xy: float = _NAN
    cov_yy: float = _NAN
    txmac: str = ""
    n_aps: int = 0


@dataclass
class LocalizeReport:
    """What :func:`localize_report` did: ``association`` used ("seq" or "time"), ``n_groups`` transmissions (seq) or
    epochs (time; track: keyframes with output), ``n_ap_bearings`` AP-side bearings, ``reason`` why there is no fix
    ("" when there are fixes)."""

    fixes: list[Fix]
    association: str
    n_groups: int
    n_ap_bearings: int
    reason: str = ""


def split_bearings(aps: list[AccessPoint], bearings: list[Bearing], robot_id: str | None):
    """AP-side bearings as :class:`BearingArrays` (dropping other links), robot-side bearings as a list."""
    macs = {a.mac: i for i, a in enumerate(aps) if a.mac}
    rid = robot_id.lower() if robot_id else None
    rows = sorted(((b.t, a, b.aoa_rad, b.sigma_aoa_rad) for a, b in ap_side(bearings, aps, robot_id)),
                  key=lambda r: r[0])
    robot_side = [(b, macs[b.txmac.lower()]) for b in bearings
                  if rid is not None and b.rx_id.lower() == rid and b.txmac.lower() in macs]
    arr = np.array(rows, dtype=float).reshape(-1, 4)
    return BearingArrays(arr[:, 0], arr[:, 1].astype(int), arr[:, 2], arr[:, 3]), robot_side


def _yaws(aps, robot_side, t: np.ndarray, xy: np.ndarray, window_s: float) -> list[float | None]:
    if not robot_side:
        return [None] * len(t)
    rt = np.array([b.t for b, _ in robot_side])
    order = np.argsort(rt)
    rt = rt[order]
    rows = [robot_side[i] for i in order]
    out: list[float | None] = []
    for ti, p in zip(t, xy):
        lo, hi = np.searchsorted(rt, ti - window_s), np.searchsorted(rt, ti, side="right")
        if hi <= lo:
            out.append(None)
            continue
        c = s = 0.0
        for b, a in rows[lo:hi]:
            ax, ay = aps[a].xy_m
            yaw = math.atan2(ay - p[1], ax - p[0]) - b.aoa_rad
            c, s = c + math.cos(yaw), s + math.sin(yaw)
        out.append(math.atan2(s, c))
    return out


def _ids(values) -> str:
    v = sorted(set(values))
    return str(v[:10])[:-1] + (", ...]" if len(v) > 10 else "]")


def _no_fix_reason(aps, bearings, robot_id, association, groups, cfg: LocalizerConfig, mode: str) -> str:
    if not bearings:
        return "no bearings"
    at_aps = [b for b in bearings if b.rx_id in {a.rx_id for a in aps}]
    if not at_aps:
        return (f"no bearing's rx_id matches an AP in the APS file (rx_ids in bearings: "
                f"{_ids(b.rx_id for b in bearings)}; APs: {_ids(a.rx_id for a in aps)})")
    if robot_id and not ap_side(bearings, aps, robot_id):
        return f"no AP-side bearing has txmac {robot_id!r} (txmacs at the APs: {_ids(b.txmac for b in at_aps)})"
    if association == "seq":
        if not groups:
            return "no AP-side bearing carries a sequence number (seq == 0); use --associate time"
        return (f"no transmission heard by >= {cfg.min_aps} APs ({len(groups)} transmissions, each heard by at most "
                f"{max(tr.n_aps for tr in groups)})")
    if mode == "track":
        return f"the tracker never initialised (no snapshot fix from >= {cfg.min_aps} APs)"
    return f"no {cfg.window_s:g} s window with bearings from >= {cfg.min_aps} APs"


def localize_report(aps: list[AccessPoint], bearings: list[Bearing], mode: str = "snapshot",
                    robot_id: str | None = None, config: LocalizerConfig | None = None,
                    association: str = "auto", odom: Odometry | None = None) -> LocalizeReport:
    """:func:`localize` with a report of the association used, the number of groups and, without fixes, why."""
    if mode not in MODES:
        raise ParameterError(f"mode must be one of {MODES}, got {mode!r}")
    if odom is not None and mode != "track":
        raise ParameterError("odometry is used by track mode only (snapshot fixes are independent of the motion)")
    cfg = config or LocalizerConfig()
    if mode == "track":
        if association == "seq":
            raise ParameterError("seq association is for snapshot mode (track mode fuses bearings in time)")
        assoc = resolve_mode("time" if association == "auto" else association, bearings, aps, robot_id)
    else:
        assoc = resolve_mode(association, bearings, aps, robot_id)
    b, robot_side = split_bearings(aps, bearings, robot_id)
    track_yaw = None
    groups = associate(bearings, aps, robot_id, "seq") if assoc == "seq" else []
    if assoc == "seq":
        r = snapshot_rows(aps, *transmission_arrays(groups, len(aps)), cfg)
        t, xy, cov, n_aps = r.t, r.xy, r.cov, r.n_aps
        txmacs = np.array([g.txmac for g in groups], dtype=object)
    else:
        b = calibrate_bearings(aps, b, cfg.for_mode(mode))
        if mode == "snapshot":
            r = snapshot_batch(aps, b, np.unique(b.t), cfg)
            t, xy, cov, n_aps = r.t, r.xy, r.cov, r.n_aps
        else:
            tr = track_batch(aps, b, cfg, odom)
            t, xy, cov, n_aps = tr.t, tr.xy, tr.cov.reshape(-1, 2, 2), np.zeros(len(tr.t), dtype=int)
            track_yaw = tr.yaw
        macs = {robot_id.lower()} if robot_id else {bb.txmac.lower() for _, bb in ap_side(bearings, aps)}
        txmacs = np.full(len(t), next(iter(macs)) if len(macs) == 1 else "", dtype=object)
    n_groups = len(t)
    ok = np.isfinite(xy[:, 0])
    t, xy, cov, n_aps, txmacs = t[ok], xy[ok], cov[ok], n_aps[ok], txmacs[ok]
    yaws = _yaws(aps, robot_side, t, xy, cfg.window_s)
    if track_yaw is not None:               # robot-side bearings first; else the odometry track's heading
        yaws = [y if y is not None or not math.isfinite(ty) else float(ty) for y, ty in zip(yaws, track_yaw[ok])]
    sig = np.sqrt(np.clip(np.trace(cov, axis1=1, axis2=2) / 2.0, 0.0, None))
    fixes = [Fix(float(ti), float(p[0]), float(p[1]), yw, float(s), float(c[0, 0]), float(c[0, 1]), float(c[1, 1]),
                 str(m), int(n)) for ti, p, s, c, yw, m, n in zip(t, xy, sig, cov, yaws, txmacs, n_aps)]
    reason = "" if fixes else _no_fix_reason(aps, bearings, robot_id, assoc, groups, cfg, mode)
    return LocalizeReport(fixes, assoc, n_groups, len(b.t), reason)


def localize(aps: list[AccessPoint], bearings: list[Bearing], mode: str = "snapshot", robot_id: str | None = None,
             config: LocalizerConfig | None = None, association: str = "auto",
             odom: Odometry | None = None) -> list[Fix]:
    """Fixes from bearings. Snapshot: one per AP-side bearing epoch (``association="time"``) or per transmission
    (``"seq"``) with >= ``min_aps`` APs; ``"auto"`` picks ``seq`` when the routers share sequence numbers (see
    :mod:`kidnapped.associate`). Track: one per keyframe once initialised (always time-associated), with the wheel
    ``odom`` when given (see :mod:`kidnapped.track`)."""
    return localize_report(aps, bearings, mode, robot_id, config, association, odom).fixes


@dataclass
class TransmitterSummary:
    """One static transmitter: coordinate-wise median position (m), covariance (m², see :func:`summarize`) and its
    2-sigma ellipse (semi-axes ``2 sqrt(eigenvalue)``; ``angle_deg`` of the major axis from +x, in (-90, 90])."""

    txmac: str
    n_fixes: int
    x: float
    y: float
    cov_xx: float
    cov_xy: float
    cov_yy: float
    ellipse_a_m: float
    ellipse_b_m: float
    ellipse_angle_deg: float


def _inner_scatter(d: np.ndarray, inner_fraction: float, floor_m2: float) -> np.ndarray:
    """Covariance of the offsets ``d (n, 2)`` from the median over the inner ``inner_fraction`` of them by
    Mahalanobis distance (ranked by a per-axis 1.4826·MAD scale, then once more by the result), scaled to be
    consistent for a Gaussian (the inner part of a 2-D Gaussian has a smaller second moment)."""
    n = len(d)
    if n < 2:
        return np.zeros((2, 2))
    k = n if n <= 3 else max(2, math.ceil(inner_fraction * n))
    f = k / n
    # inner f of a 2-D Gaussian: r² ~ chi²(2) = Exp(mean 2) truncated at q = −2 ln(1 − f)
    consistency = 1.0 if f >= 1 else 2.0 / (2.0 + 2.0 * math.log(1.0 - f) * (1.0 - f) / f)
    reg = (floor_m2 + 1e-12) * np.eye(2)
    S = np.diag((1.4826 * np.median(np.abs(d), axis=0)) ** 2) + reg
    for _ in range(2):
        m2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(S), d)
        inner = d[np.argsort(m2, kind="stable")[:k]]
        S = consistency * inner.T @ inner / k + reg
    return S - reg


def summarize(fixes: list[Fix], inner_fraction: float = 0.8) -> list[TransmitterSummary]:
    """Per-``txmac`` position of a transmitter that stands still (sorted by txmac).

    The per-fix errors of a still transmitter are strongly correlated (the same multipath every frame), so averaging
    N fixes does not shrink the error by sqrt(N): the covariance is NOT divided by the number of fixes. It is the mean
    of the per-fix covariances (the error one fix makes, which the scatter cannot show when it repeats) plus the
    scatter of the fixes around the median (:func:`_inner_scatter`, the inner ``inner_fraction`` by Mahalanobis
    distance, so outlier fixes do not blow it up). A fix without a covariance counts as ``sigma_xy²·I``."""
    if not 0 < inner_fraction <= 1:
        raise ParameterError(f"inner_fraction must be in (0, 1], got {inner_fraction!r}")
    groups: dict[str, list[Fix]] = {}
    for f in fixes:
        groups.setdefault(f.txmac, []).append(f)
    out = []
    for mac in sorted(groups):
        fs = groups[mac]
        xy = np.array([[f.x, f.y] for f in fs], dtype=float)
        covs = np.array([[[f.cov_xx, f.cov_xy], [f.cov_xy, f.cov_yy]]
                         if np.isfinite([f.cov_xx, f.cov_xy, f.cov_yy]).all() else np.eye(2) * f.sigma_xy**2
                         for f in fs], dtype=float)
        med = np.median(xy, axis=0)
        mean_cov = covs.mean(axis=0)
        scatter = _inner_scatter(xy - med, inner_fraction, 1e-6 * float(np.trace(mean_cov)))
        cov = mean_cov + scatter
        lam, vec = np.linalg.eigh(cov)
        angle = math.degrees(math.atan2(vec[1, 1], vec[0, 1]))
        angle = angle - 180.0 if angle > 90.0 else angle + 180.0 if angle <= -90.0 else angle
        a_m, b_m = 2.0 * math.sqrt(max(lam[1], 0.0)), 2.0 * math.sqrt(max(lam[0], 0.0))
        out.append(TransmitterSummary(mac, len(fs), float(med[0]), float(med[1]), float(cov[0, 0]), float(cov[0, 1]),
                                      float(cov[1, 1]), a_m, b_m, angle))
    return out


def _g(v: float) -> str:
    return "" if not math.isfinite(v) else f"{v:.6g}"


def write_fixes_csv(path, fixes: list[Fix]) -> int:
    """FIXES CSV ``t,x,y,yaw,sigma_xy,cov_xx,cov_xy,cov_yy,txmac,n_aps`` (yaw and unknown covariances empty)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(FIX_COLUMNS)
        for f in fixes:
            w.writerow([f"{f.t:.6f}", f"{f.x:.4f}", f"{f.y:.4f}", "" if f.yaw is None else f"{f.yaw:.5f}",
                        f"{f.sigma_xy:.4f}", _g(f.cov_xx), _g(f.cov_xy), _g(f.cov_yy), f.txmac, int(f.n_aps)])
    return len(fixes)


def read_fixes(path) -> list[Fix]:
    """Fixes from a FIXES CSV, old (``t,x,y,yaw,sigma_xy``) or new (:data:`FIX_COLUMNS`); missing columns read as
    NaN / "" / 0."""
    def num(r: dict, k: str) -> float:
        return float(r[k]) if r.get(k) not in (None, "") else _NAN

    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [Fix(float(r["t"]), float(r["x"]), float(r["y"]), float(r["yaw"]) if r["yaw"] else None,
                float(r["sigma_xy"]), num(r, "cov_xx"), num(r, "cov_xy"), num(r, "cov_yy"), r.get("txmac") or "",
                int(r["n_aps"]) if r.get("n_aps") else 0) for r in rows]


def read_fixes_csv(path, full: bool = False) -> np.ndarray:
    """(N, 5) array t, x, y, yaw (NaN if empty), sigma_xy of an old or new FIXES CSV; ``full``: (N, 9) with
    cov_xx, cov_xy, cov_yy (NaN in old files), n_aps appended."""
    rows = [[f.t, f.x, f.y, _NAN if f.yaw is None else f.yaw, f.sigma_xy, f.cov_xx, f.cov_xy, f.cov_yy, f.n_aps]
            for f in read_fixes(path)]
    arr = np.array(rows, dtype=float).reshape(-1, 9)
    return arr if full else arr[:, :5]


def write_summary_csv(path, summaries: list[TransmitterSummary]) -> int:
    """SUMMARY CSV with :data:`SUMMARY_COLUMNS` (one row per transmitter)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(SUMMARY_COLUMNS)
        for s in summaries:
            w.writerow([s.txmac, s.n_fixes, f"{s.x:.4f}", f"{s.y:.4f}", _g(s.cov_xx), _g(s.cov_xy), _g(s.cov_yy),
                        f"{s.ellipse_a_m:.4f}", f"{s.ellipse_b_m:.4f}", f"{s.ellipse_angle_deg:.2f}"])
    return len(summaries)


__all__ = ["FIX_COLUMNS", "Fix", "LocalizeReport", "MODES", "SUMMARY_COLUMNS", "TransmitterSummary", "localize",
           "localize_report", "read_fixes", "read_fixes_csv", "split_bearings", "summarize", "write_fixes_csv",
           "write_summary_csv"]
