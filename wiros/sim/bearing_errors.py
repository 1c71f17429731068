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

The default :meth:`BearingErrorModel.wiros_real` holds parameters fitted by
:func:`wiros.sim.error_model_fit.fit_wiros_recording` to the WiROS forward-localization recording (4 APs, 317 m of
robot path; read by :mod:`wiros.sim.wiros_recording`). Only these fitted summary numbers are kept here, no data.
:func:`wiros.sim.model_bearings.write_model_bearings` turns the simulator's ground-truth AoAs into bearings CSVs with
these errors (``wiros sim ... --bearing-errors``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import yaml
from scipy.special import expit, ndtr, stdtrit

from wiros.errors import ParameterError
from wiros.mapping import check_keys, field_names

_OU_CHUNK = 30.0             # max distance / length per closed-form OU chunk (keeps exp() in range)


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Angles (deg) wrapped into [-180°, 180°)."""
    return (np.asarray(a, dtype=float) + 180.0) % 360.0 - 180.0


def fold_front_deg(a: np.ndarray) -> np.ndarray:
    """Fold angles (deg) into a ULA's front half-plane [-90°, 90°] (θ and 180° - θ look the same to a ULA)."""
    w = wrap_deg(a)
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


def t_quantile(u: np.ndarray, dof: float) -> np.ndarray:
    """The Student-t quantile function (``dof = inf``: the standard normal one) at probabilities ``u``."""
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
        :func:`wiros.sim.error_model_fit.fit_wiros_recording` on ``../shared/data/wiros_forward_localization`` and
        prints these numbers).
        """
        return cls(**_WIROS_REAL)

    @classmethod
    def from_dict(cls, data: dict) -> "BearingErrorModel":
        """Build from a mapping of parameter names (unknown keys raise :class:`ParameterError`)."""
        if not isinstance(data, dict):
            raise ParameterError(f"bearing error model must be a mapping, got {type(data).__name__}")
        check_keys(data, field_names(cls), lambda unknown, known: ParameterError(
            f"bearing error model: unknown parameters {sorted(unknown)}; known: {known}"))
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
        draw = LinkDraw.draw(rng, d, self)
        return np.deg2rad(self.measure_draw_deg(draw, theta, linear, self.bias_std_deg, self.scale_log_std, 1.0))

    def measure_draw_deg(self, draw: "LinkDraw", theta_deg: np.ndarray, linear: bool, bias_std_deg: float,
                         scale_log_std: float, scale_factor: float) -> np.ndarray:
        """Measured AoAs (deg) of one link from its unit draw at true AoAs ``theta_deg``, with the link-level
        parameters as arguments (the fit varies them over fixed unit draws: common random numbers) and the slow and
        fast scales multiplied by ``scale_factor``."""
        bias = self.bias_mean_deg + bias_std_deg * draw.bias_z
        scale = scale_factor * math.exp(scale_log_std * draw.scale_z)
        err = bias + scale * (self.slow_scale_deg * draw.slow + self.fast_scale_deg * draw.fast)
        if not linear:
            return wrap_deg(theta_deg + err)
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
        return np.deg2rad(wrap_deg(np.rad2deg(meas) - np.rad2deg(np.asarray(true_aoa_rad, dtype=float))))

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
class LinkDraw:
    """The random part of one link: unit bias/scale normals, unit-scale slow and fast t samples, mirror uniforms."""

    bias_z: float
    scale_z: float
    slow: np.ndarray
    fast: np.ndarray
    mirror_u: np.ndarray

    @classmethod
    def draw(cls, rng: np.random.Generator, distance_m: np.ndarray, model: BearingErrorModel) -> "LinkDraw":
        """One link's unit draw along cumulative distances ``distance_m``."""
        n = len(distance_m)
        bias_z, scale_z = rng.standard_normal(2)
        slow = t_quantile(ndtr(ou_unit(rng.standard_normal(n), distance_m, model.slow_corr_length_m)),
                          model.slow_dof)
        fast = t_quantile(ndtr(ou_unit(rng.standard_normal(n), distance_m, model.fast_corr_length_m)),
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


__all__ = ["BearingErrorModel", "LinkDraw", "fold_front_deg", "ou_unit", "t_quantile", "wrap_deg"]
