"""A bearing-level error model fitted to real WiROS AoA errors (issue #15 item 1).

The CSI simulator's bearings are far better than real ones: real rooms add reflections that wrong a bearing for
seconds, per-link offsets that last the whole run, and ULA mirror flips at end-fire. :class:`BearingErrorModel`
draws such errors directly at the bearing level, one *link* (receiver, transmitter) at a time, along a path given by
the cumulative distance the moving radio has travelled.

Generative model (angles in degrees; per link, per measurement ``n`` at distance travelled ``d_n``)::

    b  ~ N(bias_mean_deg, bias_std_deg²)                 (a) per-link constant bias
    s  = exp(scale_log_std · N(0, 1))                    per-link scale (links differ: AP medians 6-12°)
    z(d), y(d)  independent unit Ornstein-Uhlenbeck processes over distance travelled,
          corr(z(d), z(d')) = exp(-|d - d'| / slow_corr_length_m), y likewise with fast_corr_length_m
    x_n = slow_scale_deg · F_t⁻¹(Φ(z(d_n)); slow_dof)    (b) slowly varying, heavy-tailed (Gaussian copula of z)
    w_n = fast_scale_deg · F_t⁻¹(Φ(y(d_n)); fast_dof)    (c) fast Student-t part: independent per measurement
          when fast_corr_length_m = 0; the fit gives it ~0.1 m (the estimator's own smoothing window)
    e_n = b + s · (x_n + w_n)

For a linear array (``linear=True``; it resolves the front half-plane [-90°, 90°]) the measurement is then

    θf = fold(θ)                                         (d) front/back fold: behind-array angles are mirrored
    m(d)  a second unit OU (length mirror_corr_length_m); the link reports the end-fire mirror -θf while
          Φ(m(d_n)) < p(|θf|),  p(a) = mirror_max_prob / (1 + exp(-(a - mirror_mid_deg) / mirror_width_deg))
    meas_n = quantize(fold(±θf + e_n))                   on the estimator grid linspace(-90°, 90°, grid_points)

and the returned error is ``wrap(meas_n - θ)``, so the fold is part of the error, as in the real data. For other
arrays, ``meas_n = wrap(θ + e_n)``. The copula keeps (b)'s heavy tail persistent (a reflection holds for a stretch
of travel) while its correlation length stays close to ``slow_corr_length_m``. Two scales are needed: the real
error autocorrelation drops quickly over the first ~0.1 m and then decays slowly over metres.

Sample-and-hold: the recording reports its ~12 Hz estimates held on a 50 Hz odometry clock (holds of 1-2 cm of
travel). The true update instants are not observable (an update that lands on the same grid value looks like a
hold, so "value changed" rows over-sample noisy stretches: their median |error| is 8.2° against 7.4° on all rows).
The model is therefore fitted to the held series itself, whose hold is absorbed by the fast component's correlation
length (~0.2 m, well above the hold); no separate hold step is modelled.

The default :meth:`BearingErrorModel.wiros_real` holds parameters fitted by :func:`fit_wiros_recording` to the
WiROS forward-localization recording (4 APs, 317 m of robot path). Only these fitted summary numbers are kept here,
no data. :func:`write_model_bearings` turns the simulator's ground-truth AoAs into bearings CSVs with these errors
(``wiros sim ... --bearing-errors``).
"""

from __future__ import annotations

import functools
import math
import zlib
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import numpy.typing as npt
import yaml
from scipy.optimize import minimize, minimize_scalar
from scipy.special import expit, ndtr, stdtrit

from wiros.errors import InputFileError, ParameterError

WIROS_APS = ("149", "151", "225", "227")
ACF_STEP_M = 0.05            # distance grid of the autocorrelation estimate
ACF_MAX_LAG_M = 20.0
WINDOW_M = 10.0              # "long window" of the bias-drift statistic
MIRROR_MIN_DEG = 30.0        # below this |θ| a mirror flip is indistinguishable from an ordinary error
NOMINAL_SPEED_MPS = 0.236    # the recording's mean robot speed; distance proxy for links with no moving radio
FIT_DECIMATION = 4           # the fit uses every 4th row of the 50 Hz series
_OU_CHUNK = 30.0             # max distance / length per closed-form OU chunk (keeps exp() in range)


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return (np.asarray(a, dtype=float) + 180.0) % 360.0 - 180.0


def fold_front_deg(a: np.ndarray) -> np.ndarray:
    """Fold angles (deg) into a ULA's front half-plane [-90°, 90°] (θ and 180° - θ look the same to a ULA)."""
    w = _wrap_deg(a)
    return np.where(w > 90.0, 180.0 - w, np.where(w < -90.0, -180.0 - w, w))


def ou_unit(eps: np.ndarray, distance_m: np.ndarray, length_m: float) -> np.ndarray:
    """Unit-variance Ornstein-Uhlenbeck samples at (non-decreasing) distances from standard normals ``eps``.

    ``x_n = a_n x_{n-1} + sqrt(1 - a_n²) eps_n`` with ``a_n = exp(-(d_n - d_{n-1}) / length_m)``, ``x_0 = eps_0``
    (stationary start), evaluated in closed form chunk by chunk. ``length_m = 0`` gives white noise.
    """
    eps = np.asarray(eps, dtype=float)
    d = np.asarray(distance_m, dtype=float)
    if length_m <= 0 or len(d) < 2:
        return eps.copy()
    s = (d - d[0]) / length_m
    c = np.sqrt(-np.expm1(-2.0 * np.diff(s, prepend=s[0])))     # sqrt(1 - a²), accurate for tiny steps
    c[0] = 1.0
    out = np.empty_like(eps)
    x_prev, s_prev, i = 0.0, s[0], 0
    n = len(s)
    while i < n:
        j = int(np.searchsorted(s, s[i] + _OU_CHUNK, side="right"))
        j = max(j, i + 1)
        ss = s[i:j] - s[i]
        acc = np.cumsum(np.exp(ss) * c[i:j] * eps[i:j])
        out[i:j] = np.exp(-ss) * acc + np.exp(-(s[i:j] - s_prev)) * x_prev * (i > 0)
        x_prev, s_prev, i = out[j - 1], s[j - 1], j
    return out


def _t_quantile(u: np.ndarray, dof: float) -> np.ndarray:
    u = np.clip(u, 1e-12, 1.0 - 1e-12)
    if math.isinf(dof):
        from scipy.special import ndtri
        return ndtri(u)
    return stdtrit(dof, u)


@dataclass(frozen=True)
class BearingErrorModel:
    """Parameters of the generative bearing-error model (module docstring). Angles in degrees, lengths in metres."""

    bias_mean_deg: float = 0.0
    bias_std_deg: float = 5.0
    scale_log_std: float = 0.0
    slow_scale_deg: float = 4.0
    slow_dof: float = 3.0
    slow_corr_length_m: float = 0.5
    fast_scale_deg: float = 2.0
    fast_dof: float = 3.0
    fast_corr_length_m: float = 0.0
    mirror_max_prob: float = 0.0
    mirror_mid_deg: float = 70.0
    mirror_width_deg: float = 5.0
    mirror_corr_length_m: float = 0.2
    grid_points: int = 360

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
                raise ParameterError(f"bearing error model: {f.name} must be a number, got {v!r}")
        finite = [f.name for f in fields(self) if f.name not in ("slow_dof", "fast_dof")]
        bad = [n for n in finite if not math.isfinite(getattr(self, n))]
        if bad:
            raise ParameterError(f"bearing error model: {bad} must be finite")
        for name in ("bias_std_deg", "scale_log_std", "slow_scale_deg", "fast_scale_deg", "slow_corr_length_m",
                     "fast_corr_length_m", "mirror_corr_length_m"):
            if getattr(self, name) < 0:
                raise ParameterError(f"bearing error model: {name} must be >= 0, got {getattr(self, name)}")
        for name in ("slow_dof", "fast_dof"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"bearing error model: {name} must be > 0 (inf = Gaussian), "
                                     f"got {getattr(self, name)}")
        if not 0.0 <= self.mirror_max_prob <= 1.0:
            raise ParameterError(f"bearing error model: mirror_max_prob must be in [0, 1], got {self.mirror_max_prob}")
        if self.mirror_width_deg <= 0:
            raise ParameterError(f"bearing error model: mirror_width_deg must be > 0, got {self.mirror_width_deg}")
        if self.grid_points != int(self.grid_points) or (self.grid_points != 0 and self.grid_points < 2):
            raise ParameterError(f"bearing error model: grid_points must be 0 (no grid) or an integer >= 2, "
                                 f"got {self.grid_points}")

    # construction ------------------------------------------------------------------------------------------
    @classmethod
    def wiros_real(cls) -> "BearingErrorModel":
        """The model fitted to the WiROS forward-localization recording (4 ULA APs, 317 m robot path).

        Fitted by ``.venv/bin/python bench/bench_error_model.py`` (it calls
        ``fit_wiros_recording('../shared/data/wiros_forward_localization')`` and prints these numbers).
        """
        return cls(**_WIROS_REAL)

    @classmethod
    def from_dict(cls, data: dict) -> "BearingErrorModel":
        """Build from a mapping of parameter names (unknown keys raise :class:`ParameterError`)."""
        if not isinstance(data, dict):
            raise ParameterError(f"bearing error model must be a mapping, got {type(data).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ParameterError(f"bearing error model: unknown parameters {unknown}; known: {sorted(names)}")
        kw: dict[str, Any] = {k: (float(v) if isinstance(v, str) and k.endswith("dof") else v) for k, v in data.items()}
        return cls(**kw)

    @classmethod
    def from_yaml(cls, path: str | Path) -> "BearingErrorModel":
        """Load from a YAML file holding the :meth:`to_dict` mapping (optionally under a ``bearing_errors`` key)."""
        from wiros.io import read_yaml

        data = read_yaml(path)
        if isinstance(data, dict) and isinstance(data.get("bearing_errors"), dict):
            data = data["bearing_errors"]
        return cls.from_dict(data)

    @classmethod
    def resolve(cls, spec: "str | Path | BearingErrorModel") -> "BearingErrorModel":
        """``'wiros_real'`` (the fitted default), a YAML path, or a model (returned as is)."""
        if isinstance(spec, BearingErrorModel):
            return spec
        if str(spec) == "wiros_real":
            return cls.wiros_real()
        return cls.from_yaml(spec)

    def to_dict(self) -> dict:
        """Plain mapping of the parameters (YAML-safe; infinite dof as the float ``inf``)."""
        return {k: (int(v) if k == "grid_points" else float(v)) for k, v in asdict(self).items()}

    def to_yaml(self, path: str | Path) -> None:
        Path(path).write_text(yaml.safe_dump(self.to_dict(), sort_keys=False))

    # sampling ----------------------------------------------------------------------------------------------
    def mirror_probability(self, abs_aoa_deg: np.ndarray) -> np.ndarray:
        """Probability that a linear array reports the end-fire mirror -θ at true |θ| (deg, front half-plane)."""
        a = np.asarray(abs_aoa_deg, dtype=float)
        return self.mirror_max_prob * expit((a - self.mirror_mid_deg) / self.mirror_width_deg)

    def measure(self, rng: np.random.Generator, distance_m: np.ndarray, true_aoa_rad: npt.ArrayLike,
                linear: bool) -> np.ndarray:
        """Measured AoAs (rad) of one link along a path: ``true_aoa_rad`` (N,) at cumulative distances
        ``distance_m`` (N,, non-decreasing) of the moving radio. Linear arrays report in [-π/2, π/2]."""
        d = np.asarray(distance_m, dtype=float)
        theta = np.rad2deg(np.asarray(true_aoa_rad, dtype=float))
        if d.ndim != 1 or theta.shape != d.shape:
            raise ParameterError(f"distance_m and true_aoa_rad must be equal-length 1-D arrays, "
                                 f"got {d.shape} and {theta.shape}")
        if not (np.all(np.isfinite(d)) and np.all(np.isfinite(theta))):
            raise ParameterError("distance_m and true_aoa_rad must be finite")
        if np.any(np.diff(d) < 0):
            raise ParameterError("distance_m must be non-decreasing (cumulative distance travelled)")
        draw = _LinkDraw.draw(rng, d, self)
        return np.deg2rad(self._measure_deg(draw, theta, linear, self.bias_std_deg, self.scale_log_std, 1.0))

    def _measure_deg(self, draw: "_LinkDraw", theta_deg: np.ndarray, linear: bool, bias_std_deg: float,
                     scale_log_std: float, scale_factor: float) -> np.ndarray:
        # link-level parameters as arguments: the fit varies them over fixed unit draws (common random numbers)
        bias = self.bias_mean_deg + bias_std_deg * draw.bias_z
        scale = scale_factor * math.exp(scale_log_std * draw.scale_z)
        err = bias + scale * (self.slow_scale_deg * draw.slow + self.fast_scale_deg * draw.fast)
        if not linear:
            return _wrap_deg(theta_deg + err)
        front = fold_front_deg(theta_deg)
        mirrored = draw.mirror_u < self.mirror_probability(np.abs(front))
        meas = fold_front_deg(np.where(mirrored, -front, front) + err)
        if self.grid_points:
            step = 180.0 / (self.grid_points - 1)
            meas = -90.0 + np.round((meas + 90.0) / step) * step
        return meas

    def sample(self, rng: np.random.Generator, distance_m: np.ndarray, true_aoa_rad: np.ndarray,
               linear: bool) -> np.ndarray:
        """Per-measurement AoA errors (rad, ``wrap(measured - true)``) of one link; see :meth:`measure`."""
        meas = self.measure(rng, distance_m, true_aoa_rad, linear)
        return np.deg2rad(_wrap_deg(np.rad2deg(meas) - np.rad2deg(np.asarray(true_aoa_rad, dtype=float))))

    def sigma_deg(self, kind: str = "robust", *, n_links: int = 400, n_per_link: int = 500) -> float:
        """The model's 1-sigma AoA error (deg) at broadside, marginal over links (bias included).

        ``kind='robust'``: 1.4826 · MAD of the marginal error (the Gaussian sigma that fits its core; the default,
        because a Student-t tail makes the std huge or infinite); ``kind='std'``: the sample std. Monte Carlo with a
        fixed seed, so it is deterministic (and cached: the model is frozen, a call costs seconds).
        """
        if kind not in ("robust", "std"):
            raise ParameterError(f"sigma kind must be 'robust' or 'std', got {kind!r}")
        return _marginal_sigma_deg(self, kind, n_links, n_per_link)

    def _marginal_sigma_deg(self, kind: str, n_links: int, n_per_link: int) -> float:
        rng = np.random.default_rng(20261215)
        d = np.arange(n_per_link) * max(self.slow_corr_length_m, 0.01) * 0.5
        errs = np.concatenate([self.sample(rng, d, np.zeros(n_per_link), linear=False) for _ in range(n_links)])
        errs = np.rad2deg(errs)
        if kind == "std":
            return float(np.std(errs))
        return float(1.4826 * np.median(np.abs(errs - np.median(errs))))


@functools.lru_cache(maxsize=16)
def _marginal_sigma_deg(model: BearingErrorModel, kind: str, n_links: int, n_per_link: int) -> float:
    return model._marginal_sigma_deg(kind, n_links, n_per_link)


@dataclass(frozen=True)
class _LinkDraw:
    """The random part of one link: unit bias/scale normals, unit-scale slow and fast t samples, mirror uniforms."""

    bias_z: float
    scale_z: float
    slow: np.ndarray
    fast: np.ndarray
    mirror_u: np.ndarray

    @classmethod
    def draw(cls, rng: np.random.Generator, distance_m: np.ndarray, model: BearingErrorModel) -> "_LinkDraw":
        n = len(distance_m)
        bias_z, scale_z = rng.standard_normal(2)
        slow = _t_quantile(ndtr(ou_unit(rng.standard_normal(n), distance_m, model.slow_corr_length_m)),
                           model.slow_dof)
        fast = _t_quantile(ndtr(ou_unit(rng.standard_normal(n), distance_m, model.fast_corr_length_m)),
                           model.fast_dof)
        mirror_u = ndtr(ou_unit(rng.standard_normal(n), distance_m, model.mirror_corr_length_m))
        return cls(float(bias_z), float(scale_z), slow, fast, mirror_u)


# Fitted by fit_wiros_recording('../shared/data/wiros_forward_localization'), printed by
# `.venv/bin/python bench/bench_error_model.py` (step-3 loss 0.205, step-5 factor 1.051); 4 significant digits.
_WIROS_REAL: dict = dict(
    bias_mean_deg=0.0, bias_std_deg=5.909, scale_log_std=0.5047,
    slow_scale_deg=4.406, slow_dof=2.247, slow_corr_length_m=3.299,
    fast_scale_deg=3.383, fast_dof=1.388, fast_corr_length_m=0.2092,
    mirror_max_prob=1.0, mirror_mid_deg=87.23, mirror_width_deg=14.56, mirror_corr_length_m=0.2895,
    grid_points=360,
)


# --------------------------------------------------------------------------------------------------------------
# the recording, its statistics, and the fit
# --------------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class WirosRecording:
    """The forward-localization recording, rebuilt: per AP the true and estimated AoA (rad) on the 50 Hz clock.

    ``distance_m`` is the robot's cumulative path length (path from the least-squares intersection of the 4 true
    bearings ``yaw_i + gnd_i``); ``updated[i]`` marks the rows where AP i's estimate changed value (a subset of the
    real updates: an update that repeats the grid value is invisible).
    """

    t_s: np.ndarray
    distance_m: np.ndarray
    aps: tuple[str, ...]
    true_rad: tuple[np.ndarray, ...]
    pred_rad: tuple[np.ndarray, ...]
    updated: tuple[np.ndarray, ...]


def load_wiros_recording(data_dir: str | Path) -> WirosRecording:
    """Read ``gnd/gnd_<ap>.npz`` and ``pred/<ap>-synced_aoa.npz`` of the 4 APs from ``data_dir``."""
    data_dir = Path(data_dir)
    gnd, pred = [], []
    for ap in WIROS_APS:
        for rel in (f"gnd/gnd_{ap}.npz", f"pred/{ap}-synced_aoa.npz"):
            if not (data_dir / rel).is_file():
                raise InputFileError(data_dir / rel, "file not found")
        gnd.append(np.load(data_dir / f"gnd/gnd_{ap}.npz"))
        pred.append(np.load(data_dir / f"pred/{ap}-synced_aoa.npz")["aoa"].astype(float))
    t = np.asarray(gnd[0]["t"], dtype=float)
    normal_sum = np.zeros((len(t), 2, 2))
    rhs = np.zeros((len(t), 2))
    for g in gnd:
        bearing = float(g["yaw"]) + g["gnd"]
        nrm = np.stack([-np.sin(bearing), np.cos(bearing)], axis=1)
        normal_sum += nrm[:, :, None] * nrm[:, None, :]
        rhs += nrm * (nrm @ np.asarray(g["xy"], dtype=float))[:, None]
    xy = np.linalg.solve(normal_sum, rhs[..., None])[..., 0]
    dist = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    updated = tuple(np.concatenate([[True], np.diff(p) != 0]) for p in pred)
    return WirosRecording(t, dist, WIROS_APS, tuple(np.asarray(g["gnd"], dtype=float) for g in gnd), tuple(pred),
                          updated)


def hold_at_updates(values: np.ndarray, updated: np.ndarray) -> np.ndarray:
    """Sample-and-hold: ``values`` (one per True in ``updated``) repeated until the next update."""
    idx = np.cumsum(np.asarray(updated, dtype=bool)) - 1
    return np.asarray(values)[np.maximum(idx, 0)]


def mirrored_mask(true_rad: np.ndarray, measured_rad: np.ndarray) -> np.ndarray:
    """Measurements that reported the end-fire mirror: |θ| >= 30° (front-folded) and closer to -θ than to θ."""
    th = fold_front_deg(np.rad2deg(true_rad))
    me = np.rad2deg(np.asarray(measured_rad, dtype=float))
    return (np.abs(th) >= MIRROR_MIN_DEG) & (np.abs(_wrap_deg(me + th)) < np.abs(_wrap_deg(me - th)))


def _on_grid(x: np.ndarray, distance_m: np.ndarray, step_m: float = ACF_STEP_M) -> np.ndarray:
    """Values held (last sample at or before) on a uniform distance grid."""
    d = np.asarray(distance_m, dtype=float)
    grid = np.arange(d[0], d[-1], step_m)
    idx = np.searchsorted(d, grid, side="right") - 1
    return np.asarray(x, dtype=float)[np.clip(idx, 0, len(d) - 1)]


def autocorrelation(x: np.ndarray, max_lag: int) -> np.ndarray:
    """Biased sample autocorrelation (mean removed) at lags 0..max_lag-1 (FFT)."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = len(x)
    f = np.fft.rfft(x, 2 * n)
    r = np.fft.irfft(f * np.conj(f))[:max_lag] / n
    return r / r[0] if r[0] > 0 else np.zeros(max_lag)


def acf_length_m(acf: np.ndarray, step_m: float = ACF_STEP_M) -> float:
    """First distance (linearly interpolated) at which the autocorrelation falls below 1/e."""
    below = np.flatnonzero(acf < 1.0 / math.e)
    if len(below) == 0:
        return float("inf")
    k = int(below[0])
    if k == 0:
        return 0.0
    frac = (acf[k - 1] - 1.0 / math.e) / (acf[k - 1] - acf[k])
    return float((k - 1 + frac) * step_m)


def error_statistics(true_rad: Sequence[np.ndarray], measured_rad: Sequence[np.ndarray],
                     distance_m: np.ndarray | Sequence[np.ndarray]) -> dict:
    """The statistics the bench compares, from per-link true and measured AoAs along distance travelled.

    Errors are ``wrap(measured - true)`` in degrees. Keys: ``median_deg``/``p90_deg``/``ratio`` of the pooled
    |error|; ``acf_len_m`` (the pooled autocorrelation, i.e. the per-link curves averaged, falls below 1/e) and
    ``acf_len_link_m`` (per link); ``bias_spread_deg`` = std (ddof=1) over links of each link's median signed
    error; ``window_spread_deg`` = std over all 10 m windows (every link) of the window-mean error;
    ``mirror_frac`` = fraction of measurements with |θ| >= 30° that report the mirror (:func:`mirrored_mask`);
    ``median_link_deg`` per link.
    """
    n_links = len(true_rad)
    dists = [np.asarray(distance_m)] * n_links if isinstance(distance_m, np.ndarray) else list(distance_m)
    errs = [_wrap_deg(np.rad2deg(np.asarray(m) - np.asarray(t))) for t, m in zip(true_rad, measured_rad)]
    pooled = np.abs(np.concatenate(errs))
    max_lag = int(ACF_MAX_LAG_M / ACF_STEP_M)
    acfs: list[np.ndarray] = []
    windows: list[np.floating] = []
    for e, d in zip(errs, dists):
        acfs.append(autocorrelation(_on_grid(e, d), max_lag))
        edges = np.arange(d[0], d[-1] + WINDOW_M, WINDOW_M)
        which = np.searchsorted(edges, d, side="right") - 1
        windows.extend(e[which == w].mean() for w in range(len(edges) - 1) if np.any(which == w))
    eligible = np.concatenate([np.abs(fold_front_deg(np.rad2deg(t))) >= MIRROR_MIN_DEG for t in true_rad])
    mirrored = np.concatenate([mirrored_mask(t, m) for t, m in zip(true_rad, measured_rad)])
    med = float(np.median(pooled))
    p90 = float(np.percentile(pooled, 90))
    return {
        "median_deg": med, "p90_deg": p90, "ratio": p90 / med,
        "acf_len_m": acf_length_m(np.mean(acfs, axis=0)),
        "acf_len_link_m": [acf_length_m(a) for a in acfs],
        "bias_spread_deg": float(np.std([np.median(e) for e in errs], ddof=1)) if n_links > 1 else 0.0,
        "window_spread_deg": float(np.std(windows, ddof=1)) if len(windows) > 1 else 0.0,
        "mirror_frac": float(mirrored.sum() / max(eligible.sum(), 1)),
        "median_link_deg": [float(np.median(np.abs(e))) for e in errs],
    }


def replay(model: BearingErrorModel, rec: WirosRecording, seed: int) -> list[np.ndarray]:
    """The model's measured AoAs (rad) along the recording's own path: one link per AP, drawn at every row (same
    distances, same true AoAs)."""
    return [model.measure(np.random.default_rng([seed, int(ap)]), rec.distance_m, rec.true_rad[i], linear=True)
            for i, ap in enumerate(rec.aps)]


def _logistic_fit(abs_deg: np.ndarray, flipped: np.ndarray) -> tuple[float, float, float]:
    """Binomial maximum likelihood of p(a) = pmax / (1 + exp(-(a - mid) / width)) over eligible samples."""
    def nll(v: np.ndarray) -> float:
        pmax, mid, width = 1.0 / (1.0 + math.exp(-v[0])), v[1], math.exp(v[2])
        p = np.clip(pmax / (1.0 + np.exp(-(abs_deg - mid) / width)), 1e-9, 1 - 1e-9)
        return -float(np.sum(np.where(flipped, np.log(p), np.log1p(-p))))
    res = minimize(nll, np.array([0.0, 70.0, math.log(5.0)]), method="Nelder-Mead",
                   options={"xatol": 1e-4, "fatol": 1e-3, "maxiter": 2000})
    return 1.0 / (1.0 + math.exp(-res.x[0])), float(res.x[1]), math.exp(res.x[2])


_QUANTILES = (25, 50, 75, 90, 95, 99)
_ACF_LAGS_M = (0.05, 0.1, 0.25, 0.5, 1.5, 5.0)


def _residual_stats(resid: Sequence[np.ndarray], dists: Sequence[np.ndarray]) -> np.ndarray:
    """Fit targets of the normalized residual: log |r| quantiles, and the autocorrelation at a few lags of the
    residual as is and clipped to ±3·median |r| (the clipped one describes the core, the plain one the tail)."""
    pooled = np.abs(np.concatenate(resid))
    q = np.log(np.percentile(pooled, _QUANTILES))
    clip = 3.0 * np.median(pooled)
    lags = [int(round(lag / ACF_STEP_M)) for lag in _ACF_LAGS_M]
    n_lag = max(lags) + 1
    acf_clip = np.mean([autocorrelation(_on_grid(np.clip(r, -clip, clip), d), n_lag)[lags]
                        for r, d in zip(resid, dists)], axis=0)
    acf_plain = np.mean([autocorrelation(_on_grid(r, d), n_lag)[lags] for r, d in zip(resid, dists)], axis=0)
    return np.concatenate([q, 3.0 * acf_clip, 3.0 * acf_plain])


def fit_wiros_recording(data_dir: str | Path, *, n_seeds: int = 2, n_link_sets: int = 64,
                        verbose: bool = False) -> BearingErrorModel:
    """Fit :class:`BearingErrorModel` to the WiROS forward-localization recording in ``data_dir`` (~2-3 min).

    Uses every 4th row of the 50 Hz held series (unbiased in time, 4x cheaper; see the module docstring on why not
    the update instants). Every step is deterministic (fixed seeds):

    1. Mirror flips: samples with |θ| >= 30° closer to -θ than to θ (:func:`mirrored_mask`); ``mirror_max_prob``,
       ``mirror_mid_deg``, ``mirror_width_deg`` start from the binomial maximum-likelihood logistic in |θ|.
    2. Per link, without the flips (method of moments): bias b_i = median signed error; ``bias_std_deg`` = RMS of
       the b_i and ``bias_mean_deg`` = 0 (a common offset of unrelated links has no physical cause; the 4 APs' mean,
       -3 ± 3°, is not significant). Residual r_i = e_i - b_i, scale s_i = median |r_i|, ``scale_log_std`` = std
       (ddof=1) of log s_i; residuals are normalized to the geometric-mean link, r_i · gm(s) / s_i.
    3. Slow + fast part (``slow_*``, ``fast_*``): method of simulated moments. Each AP is re-measured with its own
       b_i, s_i at the recording's own distances and true AoAs (front fold, no flips), with common random
       numbers (seeds 0..n_seeds-1, inverse-CDF sampling: a smooth objective), and Nelder-Mead matches the log |r|
       quantiles 25/50/75/90/95/99 and the residual autocorrelation (plain and ±3·median-clipped) at
       0.05/0.1/0.25/0.5/1.5/5 m.
    4. Mirror persistence and rate: ``mirror_corr_length_m`` by grid search (0.02-3 m) so that the replayed
       flip-indicator autocorrelation length matches the recording's, then ``mirror_mid_deg`` is shifted until the
       replayed fraction of flips (|θ| >= 30°) matches (ordinary large errors also count as flips, so the
       maximum-likelihood logistic alone over-predicts).
    5. A common factor on ``slow_scale_deg`` and ``fast_scale_deg`` (bounded 1-D search) that best matches, in
       log, the expected pooled median and p90 |e| over ``n_link_sets`` random sets of 4 links (bias and scale
       drawn, unit draws fixed) to the recording's: step 3 fits the recording's own 4 links, but the default
       draws new links. The model's pooled p90/median (~3.3) is below the recording's (4.3), so the factor
       splits the gap, weighting the median's log gap twice the p90's (median a little high, p90 low). Freeing ``scale_log_std`` too closes it, but only
       with implausible link spreads (x3.8 per sigma against the observed 6-12° AP medians), so it stays at its
       moment estimate.
    """
    rec = load_wiros_recording(data_dir)
    ups = [np.arange(0, len(rec.t_s), FIT_DECIMATION)] * len(rec.aps)
    d_u = [rec.distance_m[u] for u in ups]
    th_u = [np.rad2deg(t[u]) for t, u in zip(rec.true_rad, ups)]
    pr_u = [np.rad2deg(p[u]) for p, u in zip(rec.pred_rad, ups)]
    e_u = [_wrap_deg(p - t) for t, p in zip(th_u, pr_u)]
    flip = [mirrored_mask(np.deg2rad(t), np.deg2rad(p)) for t, p in zip(th_u, pr_u)]
    elig = [np.abs(fold_front_deg(t)) >= MIRROR_MIN_DEG for t in th_u]

    # 1. mirror probability (initial)
    abs_th = np.concatenate([np.abs(fold_front_deg(t)) for t in th_u])
    el = np.concatenate(elig)
    pmax, mid, width = _logistic_fit(abs_th[el], np.concatenate(flip)[el])

    # 2. per-link bias and scale
    bias = np.array([np.median(e[~f]) for e, f in zip(e_u, flip)])
    resid = [e[~f] - b for e, f, b in zip(e_u, flip, bias)]
    scales = np.array([np.median(np.abs(r)) for r in resid])
    gm = float(np.exp(np.mean(np.log(scales))))
    dists = [d[~f] for d, f in zip(d_u, flip)]
    thetas = [t[~f] for t, f in zip(th_u, flip)]
    target = _residual_stats([r * gm / s for r, s in zip(resid, scales)], dists)

    # 3. slow + fast part: simulated moments with common random numbers
    crn = []
    for k in range(n_seeds):
        rng = np.random.default_rng([k, 15])
        crn.append([(rng.standard_normal(len(d)), rng.standard_normal(len(d))) for d in dists])

    def simulate(v: np.ndarray, k: int) -> list[np.ndarray]:
        ss, sdof, sl, fs, fdof, fl = np.exp(v)
        out = []
        for (e1, e2), d, th, b, s in zip(crn[k], dists, thetas, bias, scales):
            unit = (ss * _t_quantile(ndtr(ou_unit(e1, d, sl)), sdof)
                    + fs * _t_quantile(ndtr(ou_unit(e2, d, fl)), fdof))
            meas = fold_front_deg(fold_front_deg(th) + b + s / gm * unit)
            out.append((_wrap_deg(meas - th) - b) * gm / s)
        return out

    def loss(v: np.ndarray) -> float:
        # dof within 0.37..150, lengths within 7 mm..55 m, the fast part shorter than the slow one
        if not (-1.0 < v[1] < 5.0 and -1.0 < v[4] < 5.0 and -5.0 < v[2] < 4.0 and -5.0 < v[5] < v[2]):
            return 1e6
        sims = [_residual_stats(simulate(v, k), dists) for k in range(n_seeds)]
        return float(np.sum((np.mean(sims, axis=0) - target) ** 2))

    v0 = np.log([0.8 * gm, 2.0, 2.0, 0.6 * gm, 3.0, 0.1])
    res = minimize(loss, v0, method="Nelder-Mead", options={"xatol": 1e-3, "fatol": 1e-5, "maxiter": 900})
    ss, sdof, sl, fs, fdof, fl = (float(x) for x in np.exp(res.x))
    if verbose:
        print(f"step 3: simulated-moments loss {res.fun:.4g} after {res.nfev} evaluations")
    model = BearingErrorModel(bias_mean_deg=0.0, bias_std_deg=float(np.sqrt(np.mean(bias ** 2))),
                              scale_log_std=float(np.std(np.log(scales), ddof=1)), slow_scale_deg=ss, slow_dof=sdof,
                              slow_corr_length_m=sl, fast_scale_deg=fs, fast_dof=fdof, fast_corr_length_m=fl,
                              mirror_max_prob=pmax, mirror_mid_deg=mid, mirror_width_deg=width)

    # 4. mirror persistence, then rate
    with_flips = [i for i, f in enumerate(flip) if f.sum() >= 50]
    max_lag = int(ACF_MAX_LAG_M / ACF_STEP_M)

    def flip_len(flags: Sequence[np.ndarray]) -> float:
        return acf_length_m(np.mean([autocorrelation(_on_grid(flags[i].astype(float), d_u[i]), max_lag)
                                     for i in with_flips], axis=0))

    def replay_flags(m: BearingErrorModel) -> list[list[np.ndarray]]:
        return [[mirrored_mask(np.deg2rad(th_u[i]),
                               m.measure(np.random.default_rng([k, 16, i]), d_u[i], np.deg2rad(th_u[i]), True))
                 for i in range(len(rec.aps))] for k in range(n_seeds)]

    target_len = flip_len(flip)
    target_frac = float(np.concatenate(flip).sum() / el.sum())
    best = (float("inf"), model.mirror_corr_length_m)
    for length in np.geomspace(0.02, 3.0, 16):
        lens = [flip_len(f) for f in replay_flags(replace(model, mirror_corr_length_m=float(length)))]
        gap = abs(math.log(np.mean(lens) / target_len))
        if gap < best[0]:
            best = (gap, float(length))
    model = replace(model, mirror_corr_length_m=best[1])
    for _ in range(4):
        frac = np.mean([np.concatenate(f).sum() / el.sum() for f in replay_flags(model)])
        model = replace(model, mirror_mid_deg=model.mirror_mid_deg + width * math.log(frac / target_frac))
    if verbose:
        print(f"step 4: flip autocorrelation length {target_len:.3f} m -> latent {best[1]:.3f} m; "
              f"flip fraction {target_frac:.4f} -> mid {model.mirror_mid_deg:.2f} deg")


    # 5. overall scale: expected pooled median and p90 |e| over random link sets (log gaps weighted 2:1)
    pooled_real = np.abs(np.concatenate(e_u))
    target5 = np.log([np.median(pooled_real), np.percentile(pooled_real, 90)])
    sets = [[_LinkDraw.draw(np.random.default_rng([k, 17, i]), d_u[i], model) for i in range(len(rec.aps))]
            for k in range(n_link_sets)]

    def gap5(log_factor: float) -> float:
        stats = []
        for drs in sets:
            pooled = np.abs(np.concatenate([_wrap_deg(model._measure_deg(dr, th_u[i], True, model.bias_std_deg,
                                                                         model.scale_log_std,
                                                                         math.exp(log_factor)) - th_u[i])
                                            for i, dr in enumerate(drs)]))
            stats.append([np.median(pooled), np.percentile(pooled, 90)])
        return float(np.sum(np.array([2.0, 1.0]) * (np.log(np.mean(stats, axis=0)) - target5) ** 2))

    res5 = minimize_scalar(gap5, bounds=(math.log(0.3), math.log(3.0)), method="bounded", options={"xatol": 1e-3})
    factor = math.exp(res5.x)
    if verbose:
        print(f"step 5: core scale factor {factor:.4f} (weighted squared log-gap {res5.fun:.3g})")
    return replace(model, slow_scale_deg=model.slow_scale_deg * factor, fast_scale_deg=model.fast_scale_deg * factor)


# --------------------------------------------------------------------------------------------------------------
# simulator output
# --------------------------------------------------------------------------------------------------------------
def _link_seed(seed: int, rx_id: str, tx_mac: str) -> list[int]:
    return [int(seed), 15, zlib.crc32(rx_id.encode()), zlib.crc32(tx_mac.encode())]


def path_distance_m(t_s: np.ndarray, trajectory_t_s: np.ndarray | None = None,
                    trajectory_xy_m: np.ndarray | None = None,
                    nominal_speed_mps: float = NOMINAL_SPEED_MPS) -> np.ndarray:
    """Cumulative distance travelled at times ``t_s``: along the trajectory if given (interpolated), else
    ``t · nominal_speed_mps`` (a static link: its multipath still changes as people and doors move, so time stands
    in for travel at the recording's mean speed)."""
    t = np.asarray(t_s, dtype=float)
    if trajectory_t_s is None or trajectory_xy_m is None:
        return np.maximum(t, 0.0) * nominal_speed_mps
    xy = np.asarray(trajectory_xy_m, dtype=float)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return np.interp(t, np.asarray(trajectory_t_s, dtype=float), cum)


def write_model_bearings(path: str | Path, truth_rows: Sequence[tuple], *, rx_id: str, chan: int, bw_mhz: int,
                         linear: bool, model: BearingErrorModel, seed: int,
                         trajectories: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
                         receiver_trajectory: tuple[np.ndarray, np.ndarray] | None = None) -> int:
    """Write ``bearings_model_<rx_id>.csv`` content to ``path`` from the simulator's LoS truth rows
    ``(t, tx_mac, seq, aoa_rad, aod_rad, distance_m)`` with the model's errors; returns the rows written.

    Each transmitter is one link with its own seeded draw (``seed``, rx_id, MAC). Distance travelled comes from the
    moving radio: the receiver's trajectory if it moves, else the transmitter's (``trajectories[tx_mac] = (t, xy)``),
    else time × :data:`NOMINAL_SPEED_MPS`. ``sigma_deg`` is the model's robust 1-sigma
    (:meth:`BearingErrorModel.sigma_deg`); AoD is left empty (the model covers AoA only).
    """
    from wiros.bearing.io import write_bearings_csv
    from wiros.bearing.types import Bearing

    sigma_rad = math.radians(model.sigma_deg("robust"))
    by_tx: dict[str, list[int]] = {}
    for k, row in enumerate(truth_rows):
        by_tx.setdefault(row[1], []).append(k)
    meas = np.empty(len(truth_rows))
    for mac, idx in by_tx.items():
        t = np.array([truth_rows[k][0] for k in idx], dtype=float)
        traj = receiver_trajectory or (trajectories or {}).get(mac)
        dist = path_distance_m(t, *(traj or (None, None)))
        order = np.argsort(t, kind="stable")
        m = np.empty(len(idx))
        m[order] = model.measure(np.random.default_rng(_link_seed(seed, rx_id, mac)), dist[order],
                                 np.array([truth_rows[k][3] for k in idx], dtype=float)[order], linear)
        meas[idx] = m
    bearings = (Bearing(t=float(row[0]), rx_id=rx_id, txmac=row[1], chan=int(chan), bw_mhz=int(bw_mhz),
                        rssi_dbm=float("nan"), aoa_rad=float(meas[k]), sigma_aoa_rad=sigma_rad,
                        algorithm="error_model", seq=int(row[2])) for k, row in enumerate(truth_rows))
    return write_bearings_csv(path, bearings)


__all__ = ["BearingErrorModel", "WirosRecording", "load_wiros_recording", "fit_wiros_recording", "error_statistics",
           "replay", "hold_at_updates", "mirrored_mask", "autocorrelation", "acf_length_m", "ou_unit",
           "fold_front_deg", "path_distance_m", "write_model_bearings", "NOMINAL_SPEED_MPS"]
