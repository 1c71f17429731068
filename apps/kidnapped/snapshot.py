"""Snapshot (kidnapped-robot) fixes: a global robot position from AP-side bearings, with no prior and no guess.

Per epoch (each new bearing time) the bearings of the last ``window_s`` seconds are gathered per AP (``per_ap =
"latest"``: sample-and-hold of the newest one; ``"all"``: every estimate in the window, newest first, at most
``max_per_ap``). The fix minimises the robust (Cauchy/Huber) cost of angular residuals
``wrap(atan2(p − ap) − (yaw_ap + aoa))/σ`` over ``p`` in the region around the APs:

1. multi-start: the weighted least-squares line intersection, every pairwise ray intersection of the newest bearings,
   and the centre of the region;
2. iteratively-reweighted Gauss-Newton (Levenberg damping) from each start, all epochs and starts at once (NumPy);
3. the start with the lowest robust cost wins; its Gauss-Newton covariance gives ``cov`` (m²) and
   ``sigma_xy = sqrt(trace(cov) / 2)``.

:func:`snapshot_rows` solves the same problem for rows that already hold at most one bearing per AP (one column per
AP, e.g. one transmission of :mod:`kidnapped.associate` per row) instead of time windows; both paths share
:func:`_solve_rows` (effective sigma, start points, :func:`solve_batch`).

This is the same model as :func:`wiros.factors.ap_bearing_factor` on a Point2 robot with known AP poses, evaluated in
NumPy because a recording has ~10^5 epochs: one small GTSAM graph per epoch costs ~1 ms of Python each.
Linear arrays: ``sigma`` grows toward endfire (``σ / max(cos θ, cos_floor)``, the ULA's beam widening) and, with
``mirror="mixture"``, each residual takes the nearer of ``θ`` and ``π − θ`` (the factor layer's max-mixture).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wiros.convention import wrap_angle_array

from kidnapped.aps import AccessPoint
from kidnapped.config import LocalizerConfig


@dataclass
class BearingArrays:
    """AP-side bearings as flat arrays, sorted by time: ``ap_index`` into the AP list, ``aoa_rad``, ``sigma_rad``."""

    t: np.ndarray
    ap_index: np.ndarray
    aoa_rad: np.ndarray
    sigma_rad: np.ndarray


@dataclass
class SnapshotResult:
    """Batched fixes: one row per epoch time ``t``; ``n_aps`` APs used; ``cost`` = robust cost per bearing;
    ``cov_xx``/``cov_xy``/``cov_yy`` the fix covariance in m² (NaN where there is no fix, like ``xy``)."""

    t: np.ndarray
    xy: np.ndarray
    sigma_xy: np.ndarray
    n_aps: np.ndarray
    cost: np.ndarray
    cov_xx: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cov_xy: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cov_yy: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def empty(cls, t: np.ndarray, n_aps: np.ndarray) -> "SnapshotResult":
        """All-NaN result at times ``t`` (filled by :meth:`store`)."""
        n = len(t)
        nan = lambda: np.full(n, np.nan)  # noqa: E731
        return cls(t, np.full((n, 2), np.nan), nan(), n_aps, nan(), nan(), nan(), nan())

    def store(self, idx: np.ndarray, xy: np.ndarray, cov: np.ndarray, cost: np.ndarray) -> None:
        """Write solved rows ``idx``: positions ``xy (n, 2)``, covariances ``cov (n, 2, 2)``, ``cost (n,)``."""
        self.xy[idx] = xy
        self.sigma_xy[idx] = np.sqrt(np.clip(np.trace(cov, axis1=1, axis2=2) / 2.0, 0, None))
        self.cost[idx] = cost
        self.cov_xx[idx], self.cov_xy[idx], self.cov_yy[idx] = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]

    @property
    def cov(self) -> np.ndarray:
        """Covariances as ``(N, 2, 2)`` (m²)."""
        return np.stack([np.stack([self.cov_xx, self.cov_xy], -1), np.stack([self.cov_xy, self.cov_yy], -1)], -2)


def region_of(aps: list[AccessPoint], margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    xy = np.array([a.xy_m for a in aps], dtype=float)
    return xy.min(axis=0) - margin_m, xy.max(axis=0) + margin_m


def gather_windows(b: BearingArrays, n_aps: int, epochs: np.ndarray, cfg: LocalizerConfig):
    """Padded per-epoch windows: ``ap (N, K)``, ``aoa (N, K)``, ``sigma (N, K)``, ``valid (N, K)``,
    ``newest (N, A)`` (index of each AP's newest bearing in the flat arrays, −1 if none)."""
    per = 1 if cfg.per_ap == "latest" else cfg.max_per_ap
    cols_ap, cols_idx = [], []
    newest = np.full((len(epochs), n_aps), -1, dtype=np.int64)
    for a in range(n_aps):
        idx = np.flatnonzero(b.ap_index == a)
        ta = b.t[idx]
        hi = np.searchsorted(ta, epochs, side="right")                   # exclusive end
        lo = np.searchsorted(ta, epochs - cfg.window_s, side="left")
        for j in range(per):
            k = hi - 1 - j
            ok = k >= lo
            cols_idx.append(np.where(ok, idx[np.clip(k, 0, max(len(idx) - 1, 0))] if len(idx) else -1, -1))
            cols_ap.append(np.full(len(epochs), a))
        newest[:, a] = cols_idx[-per]
    flat = np.stack(cols_idx, axis=1)
    valid = flat >= 0
    if len(b.t) == 0:                          # nothing to gather (e.g. a gap in the stream): every slot invalid
        zeros = np.zeros(flat.shape)
        return np.stack(cols_ap, axis=1), zeros, zeros.copy(), valid, newest, zeros.copy()
    safe = np.where(valid, flat, 0)
    age = np.where(valid, epochs[:, None] - b.t[safe], 0.0)
    return np.stack(cols_ap, axis=1), b.aoa_rad[safe], b.sigma_rad[safe], valid, newest, age


def _effective_sigma(aoa: np.ndarray, sigma: np.ndarray, linear: np.ndarray, cfg: LocalizerConfig) -> np.ndarray:
    s = np.maximum(sigma, np.deg2rad(cfg.sigma_floor_deg))
    if cfg.endfire_inflation:
        s = np.where(linear, s / np.maximum(np.cos(aoa), np.cos(np.deg2rad(cfg.endfire_limit_deg))), s)
    return s


def _rho_w(z: np.ndarray, cfg: LocalizerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Robust cost rho(z) and IRLS weight w(z) of whitened residuals z."""
    k = cfg.robust_k
    if cfg.robust == "cauchy":
        return 0.5 * k * k * np.log1p((z / k) ** 2), 1.0 / (1.0 + (z / k) ** 2)
    if cfg.robust == "huber":
        a = np.abs(z)
        return np.where(a <= k, 0.5 * z * z, k * a - 0.5 * k * k), np.where(a <= k, 1.0, k / np.maximum(a, 1e-12))
    return 0.5 * z * z, np.ones_like(z)


def _residuals(p, ap_xy, beta, mirror):
    d = p[..., None, :] - ap_xy                                          # (N, S, K, 2)
    r2 = np.maximum(np.einsum("...i,...i->...", d, d), 1e-6)
    ang = np.arctan2(d[..., 1], d[..., 0])
    res = wrap_angle_array(ang - beta)
    if mirror is not None:
        twin = wrap_angle_array(ang - mirror)
        res = np.where(np.abs(twin) < np.abs(res), twin, res)
    return res, d, r2


def solve_batch(ap_xy, beta, sigma, valid, starts, lo, hi, cfg: LocalizerConfig, mirror_beta=None, age=None,
                share=None):
    """Robust IRLS from each start. ``ap_xy (N, K, 2)``, ``beta``/``sigma``/``valid``/``age`` ``(N, K)`` (world
    bearings; age in s), ``starts (N, S, 2)``. Returns ``xy (N, 2)``, ``cov (N, 2, 2)``, ``cost (N,)``.

    ``share (N, K)``: the fraction of one independent bearing that a slot is worth (bearings of one AP within a
    window share one bearing's information when their errors are correlated); it scales the weights and the cost,
    not the robust kernel's argument.

    A held bearing of age ``a`` seen from range ``r`` gets ``σ² + (v a / r)²``: the robot may have moved ``v a``
    (``cfg.speed_prior_m_s``) since it was measured. ``r`` comes from the current iterate."""
    p = np.clip(starts.copy(), lo, hi)
    A_ = ap_xy[:, None]
    B = beta[:, None]
    M = None if mirror_beta is None else mirror_beta[:, None]
    motion2 = ((cfg.speed_prior_m_s * (0.0 if age is None else age)) ** 2 * valid)[:, None]
    var0 = (sigma**2)[:, None]
    W0 = (valid / sigma**2)[:, None] * np.ones(p.shape[:2] + (1,))
    sh = (np.ones_like(sigma) if share is None else share)[:, None]
    lam = np.full(p.shape[:2], 1e-3)
    cost = np.full(p.shape[:2], np.inf)
    for _ in range(cfg.n_iter):
        res, d, r2 = _residuals(p, A_, B, M)
        W0 = valid[:, None] / (var0 + motion2 / r2)
        z = res * np.sqrt(W0)
        rho, w = _rho_w(z, cfg)
        cost = (rho * sh * (W0 > 0)).sum(-1)
        J = np.stack([-d[..., 1], d[..., 0]], axis=-1) / r2[..., None]    # d res / d p
        ww = (w * W0 * sh)[..., None]
        H = np.einsum("...ki,...kj->...ij", J * ww, J)
        g = np.einsum("...ki,...k->...i", J * ww, res)
        H = H + (lam[..., None, None] + 1e-9) * np.eye(2) * (np.trace(H, axis1=-2, axis2=-1)[..., None, None] / 2 + 1e-9)
        step = -np.linalg.solve(H, g[..., None])[..., 0]
        p_new = np.clip(p + step, lo, hi)
        res_n, _, _ = _residuals(p_new, A_, B, M)
        cost_n = (_rho_w(res_n * np.sqrt(W0), cfg)[0] * sh * (W0 > 0)).sum(-1)
        better = cost_n <= cost
        p = np.where(better[..., None], p_new, p)
        lam = np.where(better, lam * 0.3, lam * 10.0)
        cost = np.where(better, cost_n, cost)
    best = np.argmin(cost, axis=1)
    n = np.arange(len(best))
    xy = p[n, best]
    res, d, r2 = _residuals(xy[:, None], A_, B, M)
    Wf = (valid[:, None] / (var0 + motion2 / r2))[:, 0]
    J = (np.stack([-d[..., 1], d[..., 0]], axis=-1) / r2[..., None])[:, 0]
    _, w = _rho_w(res[:, 0] * np.sqrt(Wf), cfg)
    shf = sh[:, 0]
    H = np.einsum("nki,nkj->nij", J * (w * Wf * shf)[..., None], J) + 1e-9 * np.eye(2)
    cov = np.linalg.inv(H)
    nb = np.maximum(valid.sum(-1), 1)
    return xy, cov, cost[n, best] / nb


def _starts(ap_xy_newest, beta_newest, have, lo, hi):
    """Multi-start points per epoch: WLS line intersection, pairwise ray intersections, region centre."""
    N, A_, _ = ap_xy_newest.shape
    u = np.stack([np.cos(beta_newest), np.sin(beta_newest)], -1)
    nrm = np.stack([-u[..., 1], u[..., 0]], -1) * have[..., None]
    Mm = np.einsum("nai,naj->nij", nrm, nrm) + 1e-6 * np.eye(2)
    bb = np.einsum("nai,naj,naj->ni", nrm, nrm, ap_xy_newest)
    starts = [np.linalg.solve(Mm, bb[..., None])[..., 0], np.broadcast_to((lo + hi) / 2, (N, 2))]
    for i in range(A_):
        for j in range(i + 1, A_):
            # p = a_i + s u_i = a_j + r u_j
            D = np.stack([u[:, i], -u[:, j]], -1)
            det = np.linalg.det(D)
            okd = np.abs(det) > 1e-3
            Dsafe = np.where(okd[:, None, None], D, np.eye(2))
            sr = np.linalg.solve(Dsafe, (ap_xy_newest[:, j] - ap_xy_newest[:, i])[..., None])[..., 0]
            cand = ap_xy_newest[:, i] + sr[:, :1] * u[:, i]
            ok = okd & have[:, i] & have[:, j] & (sr[:, 0] > 0) & (sr[:, 1] > 0)
            starts.append(np.where(ok[:, None], cand, starts[0]))
    return np.clip(np.stack(starts, axis=1), lo, hi)


def _solve_rows(aps: list[AccessPoint], apk: np.ndarray, aoa: np.ndarray, sigma: np.ndarray, valid: np.ndarray,
                newest_aoa: np.ndarray, have: np.ndarray, cfg: LocalizerConfig, age: np.ndarray | None = None,
                starts: np.ndarray | None = None):
    """The shared core of both snapshot paths. Rows of padded bearings ``apk``/``aoa``/``sigma``/``valid``/``age``
    ``(N, K)`` (AP index, local AoA, 1-sigma, slot used, age in s) and each AP's newest AoA ``newest_aoa (N, A)``
    (``have`` marks which exist) for the start points, unless ``starts (N, S, 2)`` are given. Returns ``xy (N, 2)``,
    ``cov (N, 2, 2)``, ``cost (N,)``."""
    lo, hi = region_of(aps, cfg.region_margin_m)
    ap_xy_all = np.array([a.xy_m for a in aps], dtype=float)
    ap_yaw = np.array([a.yaw_rad for a in aps], dtype=float)
    ap_lin = np.array([a.linear for a in aps], dtype=bool)
    lin = ap_lin[apk]
    beta = ap_yaw[apk] + aoa
    mirror = None
    if cfg.mirror == "mixture":
        mirror = np.where(lin, ap_yaw[apk] + (np.pi - aoa), beta)
    sigma_eff = _effective_sigma(aoa, sigma, lin, cfg)
    if starts is None:
        beta_new = ap_yaw[None, :] + newest_aoa
        starts = _starts(np.broadcast_to(ap_xy_all, (len(beta_new),) + ap_xy_all.shape), beta_new, have, lo, hi)
    share = None
    if cfg.per_ap_weight == "one":
        # an AP's bearings in the window share one bearing's information: their errors persist for metres
        onehot = (apk[..., None] == np.arange(len(aps))) & valid[..., None]            # (N, K, A)
        n_per_ap = onehot.sum(1)                                                      # (N, A)
        share = np.where(valid, 1.0 / np.maximum(np.take_along_axis(n_per_ap, apk, axis=1), 1), 0.0)
    return solve_batch(ap_xy_all[apk], beta, sigma_eff, valid, starts, lo, hi, cfg, mirror, age, share=share)


def snapshot_batch(aps: list[AccessPoint], b: BearingArrays, epochs: np.ndarray, cfg: LocalizerConfig,
                   chunk: int = 4000) -> SnapshotResult:
    """Fixes at ``epochs`` (sorted times); epochs with fewer than ``cfg.min_aps`` APs in the window get NaN."""
    out = SnapshotResult.empty(epochs, np.zeros(len(epochs), dtype=int))
    for s in range(0, len(epochs), chunk):
        e = min(s + chunk, len(epochs))
        ep = epochs[s:e]
        apk, aoa, sigma, valid, newest, age = gather_windows(b, len(aps), ep, cfg)
        n_aps = (newest >= 0).sum(1)
        out.n_aps[s:e] = n_aps
        use = n_aps >= cfg.min_aps
        if not use.any():
            continue
        newest = newest[use]
        p, cov, c = _solve_rows(aps, apk[use], aoa[use], sigma[use], valid[use], b.aoa_rad[np.maximum(newest, 0)],
                                newest >= 0, cfg, age[use])
        out.store(np.arange(s, e)[use], p, cov, c)
    return out


def snapshot_rows(aps: list[AccessPoint], t: np.ndarray, aoa_rad: np.ndarray, sigma_rad: np.ndarray,
                  valid: np.ndarray, cfg: LocalizerConfig, chunk: int = 4000,
                  starts_xy: np.ndarray | None = None) -> SnapshotResult:
    """Fixes from rows of simultaneous bearings: ``aoa_rad``/``sigma_rad``/``valid`` ``(N, A)``, column ``a`` = AP
    ``a`` (at most one bearing per AP and row, no hold so no age). Rows with fewer than ``cfg.min_aps`` get NaN.
    ``starts_xy (N, 2)``: solve each row from this one start (warm start) instead of the multi-start."""
    valid = np.asarray(valid, dtype=bool)
    # padding slots must stay finite: they are masked by ``valid`` but still enter the arithmetic
    aoa = np.where(valid, aoa_rad, 0.0)
    sigma = np.where(valid, sigma_rad, 1.0)
    n_aps = valid.sum(1)
    out = SnapshotResult.empty(np.asarray(t, dtype=float), n_aps)
    apk_row = np.arange(len(aps))
    for s in range(0, len(out.t), chunk):
        rows = np.arange(s, min(s + chunk, len(out.t)))
        rows = rows[n_aps[rows] >= cfg.min_aps]
        if len(rows) == 0:
            continue
        apk = np.broadcast_to(apk_row, (len(rows), len(aps)))
        starts = None if starts_xy is None else np.asarray(starts_xy, dtype=float)[rows][:, None]
        p, cov, c = _solve_rows(aps, apk, aoa[rows], sigma[rows], valid[rows], aoa[rows], valid[rows], cfg,
                                starts=starts)
        out.store(rows, p, cov, c)
    return out


__all__ = ["BearingArrays", "SnapshotResult", "gather_windows", "region_of", "snapshot_batch", "snapshot_rows",
           "solve_batch"]
