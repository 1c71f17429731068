"""IoT device mapping: triangulate every transmitter the robot hears from robot poses + robot-side bearings.

Per device (ROS-free, used by ``wiros iot-map``, the ``iot_mapper`` node and the tests):

1. each bearing gets the robot pose at its time (linear interpolation of the poses CSV; yaw on the circle) and the
   distance the robot had travelled by then (along the pose track);
2. multi-start initialisation: intersections of ray pairs with the widest angular separation, plus the least-squares
   ray intersection; the start with the lowest robust cost wins;
3. robust Gauss-Newton (IRLS, ``robust`` kernel) on the device position and, with ``link_bias_sigma_deg > 0``, one
   constant AoA offset of the link (prior N(0, link_bias_sigma_deg²)): a real link keeps its own offset for a whole
   run; with enough parallax the offset is identifiable and the fix is freed of it, with little the prior holds it
   and its variance stays in the covariance. A bearing's sigma is its reported sigma times one scale learnt from the
   residuals (1.4826 · median |residual / reported sigma|, at least ``sigma_floor_deg``), combined with
   ``pose_sigma_m`` / range (the robot pose is not exact: a bearing taken next to the device cannot pin it to
   millimetres);
4. the bearing errors are modelled as correlated along the distance travelled: a share ``error_corr_fraction``
   persists with correlation ``exp(-Δd / error_corr_length_m)`` (a reflection wrongs the bearing over metres of
   travel), the rest is independent. The fit follows slowly varying errors, so its residuals understate them: the
   learnt scale is divided by the share of the error variance a fit leaves in the residuals under that model
   (``tr((I - P) R (I - P)ᵀ) / n``, P the fit's hat matrix). The covariance is the M-estimator sandwich: the fix
   is a weighted sum of the residuals, and its covariance is that sum's under the correlation model, plus the
   offset's prior, marginalised. Counting correlated bearings as independent makes it far too small;
5. a device is ``unresolved`` (not guessed) when its measured rays span less than ``min_parallax_deg``; when the robot
   positions of the rays that agree with the estimate (inliers, 3 sigma; their central 80 %) span less than
   ``min_parallax_deg`` seen from the estimate (a point on, or just off, the path line "explains" the rays along
   it); when fewer than ``min_inlier_fraction`` of the rays agree; when the bearings' learnt 1-sigma exceeds
   ``max_bearing_sigma_deg`` (they do not locate anything: an uncalibrated array, no line of sight); or when the
   covariance is ill-conditioned or larger than ``max_sigma_m``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from wiros.convention import wrap_angle_array

from wiros.bearing.types import Bearing
from wiros.errors import ParameterError
from wiros.mapping import dataclass_from_mapping
from wiros.poses import interpolate_poses as interp_track
from wiros.poses import read_pose_csv

ROBUST_KINDS = ("cauchy", "huber", "tukey", "geman_mcclure", "none")
_INLIER_Z = 3.0
_PARALLAX_TRIM = 0.1        # the parallax check ignores the outer 10 % of directions on either side
_MAX_STEP_M = 2.0           # Gauss-Newton step cap (the start is already close; avoids jumps through the array)
_SCALE_ROUNDS = 3           # outer rounds: learn the sigma scale, then re-solve


@dataclass
class MapperConfig:
    """Parameters of :func:`map_devices` (``mapper:`` in wiros/config/iot_mapper.yaml, documented there)."""

    min_bearings: int = 5
    min_parallax_deg: float = 15.0
    min_inlier_fraction: float = 0.5
    max_sigma_m: float = 1.5
    robust: str = "cauchy"
    robust_k: float = 1.5
    sigma_floor_deg: float = 2.0
    max_starts: int = 12
    array_yaw_offset_deg: float = 0.0
    link_bias_sigma_deg: float = 6.0
    error_corr_length_m: float = 3.0
    error_corr_fraction: float = 0.5
    pose_sigma_m: float = 0.1
    max_bearing_sigma_deg: float = 30.0

    def __post_init__(self) -> None:
        if self.robust not in ROBUST_KINDS:
            raise ParameterError(f"iot mapper: robust must be one of {list(ROBUST_KINDS)}, got {self.robust!r}")
        for name in ("link_bias_sigma_deg", "error_corr_length_m", "pose_sigma_m", "max_bearing_sigma_deg"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ParameterError(f"iot mapper: {name} must be a finite number >= 0, got {v!r}")
        f = self.error_corr_fraction
        if not (isinstance(f, (int, float)) and 0.0 <= f <= 1.0):
            raise ParameterError(f"iot mapper: error_corr_fraction must be in [0, 1], got {f!r}")

    @classmethod
    def from_dict(cls, data: dict | None) -> "MapperConfig":
        """From the ``mapper`` mapping (None: the defaults); an unknown key raises :class:`ParameterError`."""
        return dataclass_from_mapping(cls, data, lambda unknown, known: ParameterError(
            f"unknown iot mapper parameters {sorted(unknown)}; known: {known}"))


@dataclass
class Device:
    mac: str
    x: float
    y: float
    sigma_x: float
    sigma_y: float
    n_bearings: int
    status: str                 # "ok" or "unresolved"
    cov: np.ndarray | None = None


def interpolate_poses(poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Robot (x, y, yaw) at times ``t`` from a (N, 4) ``t,x,y,yaw`` array; NaN outside the pose time span."""
    out, inside = interp_track(poses, np.asarray(t, dtype=float))
    out[~inside] = np.nan
    return out


def distance_travelled_m(poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Cumulative path length (m) of a time-sorted (N, 4) ``t,x,y,yaw`` track at times ``t`` (interpolated)."""
    step = np.linalg.norm(np.diff(poses[:, 1:3], axis=0), axis=1)
    return np.interp(np.asarray(t, dtype=float), poses[:, 0], np.r_[0.0, np.cumsum(step)])


def _robust_cost(p, origins, world, sigma, k):
    d = p[None, :] - origins
    res = wrap_angle_array(np.arctan2(d[:, 1], d[:, 0]) - world)
    z = res / sigma
    return float(np.sum(np.log1p((z / k) ** 2)))


def _starts(origins, world, max_starts):
    u = np.stack([np.cos(world), np.sin(world)], 1)
    nrm = np.stack([-u[:, 1], u[:, 0]], 1)
    M = nrm.T @ nrm + 1e-9 * np.eye(2)
    starts = [np.linalg.solve(M, (nrm * (nrm * origins).sum(1, keepdims=True)).sum(0))]
    rng = np.random.default_rng(0)
    n = len(world)
    for _ in range(max_starts * 4):
        if len(starts) > max_starts:
            break
        i, j = rng.choice(n, 2, replace=False)
        D = np.stack([u[i], -u[j]], 1)
        if abs(np.linalg.det(D)) < math.sin(math.radians(10.0)):
            continue
        s, r = np.linalg.solve(D, origins[j] - origins[i])
        if s > 0 and r > 0:
            starts.append(origins[i] + s * u[i])
    return starts


def circular_spread_rad(angles: np.ndarray) -> float:
    """Width of the smallest arc that holds all ``angles``."""
    a = np.sort(np.mod(angles, 2 * np.pi))
    gaps = np.diff(np.r_[a, a[0] + 2 * np.pi])
    return float(2 * np.pi - gaps.max())


def central_spread_rad(angles: np.ndarray, trim: float = _PARALLAX_TRIM) -> float:
    """Width of the central ``1 - 2 trim`` of ``angles`` around their circular mean (all of them when the mean is
    undefined): the parallax of the bulk of the rays, which a few rays next to the estimate cannot fake."""
    a = np.asarray(angles, dtype=float)
    c, s = np.cos(a).sum(), np.sin(a).sum()
    if math.hypot(c, s) < 1e-9 * len(a):
        return circular_spread_rad(a)
    rel = wrap_angle_array(a - math.atan2(s, c))
    lo, hi = np.quantile(rel, [trim, 1.0 - trim])
    return float(hi - lo)


def robust_weights(z: np.ndarray, kind: str, k: float) -> np.ndarray:
    """IRLS weights ψ(z)/z of the ``kind`` kernel (constant ``k`` in sigmas) at whitened residuals ``z``."""
    a = np.abs(np.asarray(z, dtype=float))
    if kind == "none":
        return np.ones_like(a)
    if kind == "huber":
        return np.where(a <= k, 1.0, k / np.maximum(a, 1e-300))
    if kind == "cauchy":
        return 1.0 / (1.0 + (a / k) ** 2)
    if kind == "tukey":
        return np.where(a <= k, (1.0 - (a / k) ** 2) ** 2, 0.0)
    if kind == "geman_mcclure":
        return k ** 4 / (k ** 2 + a ** 2) ** 2
    raise ParameterError(f"unknown robust kernel {kind!r}; known: {list(ROBUST_KINDS)}")


def exp_kernel_form(v: np.ndarray, distance_m: np.ndarray, length_m: float) -> np.ndarray:
    """``Σ_ij v_i v_jᵀ exp(-|d_i - d_j| / length_m)`` for rows ``v`` (N, p) at non-decreasing distances, in O(N).

    The exponential (Ornstein-Uhlenbeck) kernel is Markov: ``c_i = Σ_{j<i} v_j exp(-(d_i - d_j)/L)`` follows a
    one-step recursion, evaluated here in closed form chunk by chunk (chunks of 30 lengths keep exp() in range).
    ``length_m = 0``: ``vᵀv``.
    """
    v = np.asarray(v, dtype=float)
    out = v.T @ v
    if length_m <= 0 or len(v) < 2:
        return out
    s = (np.asarray(distance_m, dtype=float) - float(distance_m[0])) / length_m
    carry = np.zeros(v.shape[1])            # Σ_{j before the chunk} v_j exp(-(s_chunk0 - s_j))
    i, n = 0, len(s)
    while i < n:
        j = max(int(np.searchsorted(s, s[i] + 30.0, side="right")), i + 1)
        ss = s[i:j] - s[i]
        e = np.exp(ss)[:, None]
        inclusive = np.cumsum(v[i:j] * e, axis=0)
        c = (inclusive - v[i:j] * e + carry) * np.exp(-ss)[:, None]
        out += v[i:j].T @ c + c.T @ v[i:j]
        if j < n:
            carry = (carry + inclusive[-1]) * math.exp(-(s[j] - s[i]))
        i = j
    return out


def _corr_form(a: np.ndarray, b: np.ndarray, dist: np.ndarray, cfg: MapperConfig) -> np.ndarray:
    """``Σ_ij a_i b_jᵀ R_ij`` with the error correlation ``R = (1 - f) I + f exp(-|Δd| / L)`` (module docstring)."""
    f, p = cfg.error_corr_fraction, a.shape[1]
    both = exp_kernel_form(np.c_[a, b], dist, cfg.error_corr_length_m)[:p, p:] if f > 0 else 0.0
    return (1.0 - f) * a.T @ b + f * both


def _residual_share(jn: np.ndarray, w: np.ndarray, prior: np.ndarray, dist: np.ndarray, cfg: MapperConfig) -> float:
    """Share of the bearing-error variance left in the residuals of the (weighted, linearised) fit:
    ``tr((I - P) R (I - P)ᵀ) / n`` with the fit's hat matrix ``P = J A⁻¹ JᵀW``. Independent errors lose ``p`` of
    ``n`` units; slowly varying ones lose far more (the fit follows them), so the residuals understate the error."""
    n = len(jn)
    wj = jn * w[:, None]
    Ai = np.linalg.inv(wj.T @ jn + prior)
    tr_pr = float(np.trace(Ai @ _corr_form(wj, jn, dist, cfg)))
    tr_prp = float(np.trace(Ai @ _corr_form(wj, wj, dist, cfg) @ Ai @ (jn.T @ jn)))
    return float(np.clip((n - 2.0 * tr_pr + tr_prp) / n, 0.02, 1.0))


@dataclass
class _Fit:
    xy: np.ndarray
    cov: np.ndarray
    z: np.ndarray               # whitened residuals at the estimate
    bearing_sigma_rad: float    # the bearings' learnt 1-sigma (median over the device's bearings)


def _fit(origins: np.ndarray, world: np.ndarray, sigma_rep: np.ndarray, dist: np.ndarray, p0: np.ndarray,
         cfg: MapperConfig) -> _Fit:
    """Robust fit of (x, y) and, with ``link_bias_sigma_deg > 0``, the link's offset (prior N(0, sigma²)), and the
    fix's covariance under the correlated-error model, the offset marginalised (module docstring)."""
    sb = math.radians(cfg.link_bias_sigma_deg)
    estimate_bias = sb > 0
    n_par = 3 if estimate_bias else 2
    prior = np.zeros((n_par, n_par))
    if estimate_bias:
        prior[2, 2] = 1.0 / sb ** 2
    floor = math.radians(cfg.sigma_floor_deg)
    theta = np.r_[np.asarray(p0, float), 0.0][:n_par]

    def linearise(th: np.ndarray, scale: float):
        d = th[None, :2] - origins
        r2 = np.maximum(d[:, 0] ** 2 + d[:, 1] ** 2, 1e-12)
        pred = np.arctan2(d[:, 1], d[:, 0]) + (th[2] if estimate_bias else 0.0)
        e = wrap_angle_array(pred - world)
        sig = np.sqrt(np.maximum(scale * sigma_rep, floor) ** 2 + cfg.pose_sigma_m ** 2 / r2)
        jac = np.stack([-d[:, 1] / r2, d[:, 0] / r2, np.ones(len(e))], 1)[:, :n_par]
        return e, sig, jac

    scale = 1.0
    for _ in range(_SCALE_ROUNDS):
        e, sig, jac = linearise(theta, scale)
        share = _residual_share(jac / sig[:, None], robust_weights(e / sig, cfg.robust, cfg.robust_k), prior,
                                dist, cfg)
        scale = 1.4826 * float(np.median(np.abs(e) / sigma_rep)) / math.sqrt(share)     # learnt from the residuals
        for _ in range(30):
            e, sig, jac = linearise(theta, scale)
            z = e / sig
            wt = robust_weights(z, cfg.robust, cfg.robust_k) / sig ** 2
            H = (jac * wt[:, None]).T @ jac + prior
            g = (jac * (wt * e)[:, None]).sum(0) + prior @ theta
            step = np.linalg.solve(H + 1e-12 * np.eye(n_par), g)
            norm = float(np.linalg.norm(step[:2]))
            if norm > _MAX_STEP_M:
                step *= _MAX_STEP_M / norm
            theta = theta - step
            if norm < 1e-5:
                break
    e, sig, jac = linearise(theta, scale)
    z = e / sig
    w = robust_weights(z, cfg.robust, cfg.robust_k)
    jn = jac / sig[:, None]
    # M-estimator sandwich: the weights shrink with |z|, so the information is Σψ'/Σw of the IRLS one
    h = 1e-4
    dpsi = ((z + h) * robust_weights(z + h, cfg.robust, cfg.robust_k)
            - (z - h) * robust_weights(z - h, cfg.robust, cfg.robust_k)) / (2 * h)
    c = float(np.clip(np.sum(dpsi) / max(np.sum(w), 1e-300), 0.1, 1.0))
    H = c * (jn * w[:, None]).T @ jn + prior
    g_rows = jn * w[:, None]                 # how each whitened residual moves the estimate (times H⁻¹)
    share = _residual_share(jn, w, prior, dist, cfg)
    v = float(np.sum((w * z) ** 2) / max(np.sum(w ** 2), 1e-300)) / share     # variance of the weighted errors
    meat = v * _corr_form(g_rows, g_rows, dist, cfg) + prior
    Hi = np.linalg.inv(H)
    cov = (Hi @ meat @ Hi)[:2, :2]
    bearing_sigma = float(np.median(np.maximum(scale * sigma_rep, floor)))
    return _Fit(theta[:2].copy(), 0.5 * (cov + cov.T), z, bearing_sigma)


def map_device(mac: str, poses_at: np.ndarray, bearings: list[Bearing], cfg: MapperConfig,
               distance_m: np.ndarray | None = None) -> Device:
    """Triangulate one device from its bearings (time order) and the robot poses at their times (rows of
    ``poses_at``); ``distance_m``: the robot's distance travelled at each bearing (default: along ``poses_at``)."""
    ok = np.all(np.isfinite(poses_at), axis=1)
    poses_at = poses_at[ok]
    if distance_m is None:
        dist = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(poses_at[:, :2], axis=0), axis=1))][: len(poses_at)]
    else:
        dist = np.asarray(distance_m, dtype=float)[ok]
    bearings = [b for b, k in zip(bearings, ok) if k]
    n = len(bearings)
    unresolved = Device(mac, math.nan, math.nan, math.nan, math.nan, n, "unresolved")
    if n < cfg.min_bearings:
        return unresolved
    yaw_off = math.radians(cfg.array_yaw_offset_deg)
    aoa = np.array([b.aoa_rad for b in bearings])
    sigma = np.maximum([b.sigma_aoa_rad for b in bearings], math.radians(cfg.sigma_floor_deg))
    origins = poses_at[:, :2]
    world = poses_at[:, 2] + yaw_off + aoa
    if circular_spread_rad(world) < math.radians(cfg.min_parallax_deg):     # all rays nearly parallel
        return unresolved
    starts = _starts(origins, world, cfg.max_starts)
    p0 = min(starts, key=lambda p: _robust_cost(p, origins, world, sigma, cfg.robust_k))
    try:
        fit = _fit(origins, world, sigma, dist, p0, cfg)
        ev = np.linalg.eigvalsh(fit.cov)
    except np.linalg.LinAlgError:
        return unresolved
    inl = np.abs(fit.z) < _INLIER_Z
    d = origins[inl] - fit.xy[None, :]
    parallax = central_spread_rad(np.arctan2(d[:, 1], d[:, 0])) if inl.sum() >= 2 else 0.0
    trusted = (parallax >= math.radians(cfg.min_parallax_deg) and inl.mean() >= cfg.min_inlier_fraction
               and fit.bearing_sigma_rad <= math.radians(cfg.max_bearing_sigma_deg)
               and bool(np.all(np.isfinite(ev))) and ev.min() > 0 and math.sqrt(ev.max()) <= cfg.max_sigma_m)
    if not trusted:
        return Device(mac, math.nan, math.nan, math.nan, math.nan, n, "unresolved", fit.cov)
    return Device(mac, float(fit.xy[0]), float(fit.xy[1]), math.sqrt(fit.cov[0, 0]), math.sqrt(fit.cov[1, 1]), n,
                  "ok", fit.cov)


def map_devices(poses: np.ndarray, bearings: list[Bearing], robot_id: str, cfg: MapperConfig | None = None,
                exclude_macs: set[str] | None = None) -> list[Device]:
    """All devices heard by ``robot_id`` (bearings with ``rx_id == robot_id``), sorted by MAC."""
    cfg = cfg or MapperConfig()
    rid = robot_id.lower()
    mine = [b for b in bearings if b.rx_id.lower() == rid and b.txmac.lower() not in (exclude_macs or set())]
    by_mac: dict[str, list[Bearing]] = {}
    for b in mine:
        by_mac.setdefault(b.txmac.lower(), []).append(b)
    poses = poses[np.argsort(poses[:, 0])]
    out = []
    for mac in sorted(by_mac):
        bs = sorted(by_mac[mac], key=lambda b: b.t)
        t = np.array([b.t for b in bs])
        out.append(map_device(mac, interpolate_poses(poses, t), bs, cfg, distance_travelled_m(poses, t)))
    return out


def read_poses_csv(path) -> np.ndarray:
    """(N, 4) ``t,x,y,yaw`` from a poses CSV, at least two rows (:func:`wiros.poses.read_pose_csv`)."""
    return read_pose_csv(path, min_rows=2)


def write_devices_csv(path, devices: list[Device]) -> None:
    import csv

    def f(v):
        return "" if not math.isfinite(v) else f"{v:.4f}"

    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mac", "x", "y", "sigma_x", "sigma_y", "n_bearings", "status"])
        for d in devices:
            w.writerow([d.mac, f(d.x), f(d.y), f(d.sigma_x), f(d.sigma_y), d.n_bearings, d.status])


__all__ = ["Device", "MapperConfig", "ROBUST_KINDS", "central_spread_rad", "circular_spread_rad", "distance_travelled_m",
           "exp_kernel_form", "interpolate_poses", "map_device", "map_devices", "read_poses_csv", "robust_weights",
           "write_devices_csv"]
