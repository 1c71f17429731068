"""The fit of :class:`~wiros.sim.bearing_errors.BearingErrorModel` to the WiROS forward-localization recording
(:mod:`wiros.sim.wiros_recording`), and :func:`replay`: the model re-measured along the recording's own path.

:func:`fit_wiros_recording` is what ``bench/bench_error_model.py`` runs to produce
:meth:`BearingErrorModel.wiros_real <wiros.sim.bearing_errors.BearingErrorModel.wiros_real>` (~2-3 min, deterministic);
its docstring gives the five steps.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np
from scipy.optimize import minimize, minimize_scalar
from scipy.special import ndtr

from wiros.sim.bearing_errors import BearingErrorModel, LinkDraw, fold_front_deg, ou_unit, t_quantile, wrap_deg
from wiros.sim.wiros_recording import (ACF_MAX_LAG_M, ACF_STEP_M, MIRROR_MIN_DEG, WirosRecording, acf_length_m,
                                       autocorrelation, load_wiros_recording, mirrored_mask, on_distance_grid)

FIT_DECIMATION = 4           # the fit uses every 4th row of the 50 Hz series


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
    acf_clip = np.mean([autocorrelation(on_distance_grid(np.clip(r, -clip, clip), d), n_lag)[lags]
                        for r, d in zip(resid, dists)], axis=0)
    acf_plain = np.mean([autocorrelation(on_distance_grid(r, d), n_lag)[lags] for r, d in zip(resid, dists)], axis=0)
    return np.concatenate([q, 3.0 * acf_clip, 3.0 * acf_plain])


def fit_wiros_recording(data_dir: str | Path, *, n_seeds: int = 2, n_link_sets: int = 64,
                        verbose: bool = False) -> BearingErrorModel:
    """Fit :class:`BearingErrorModel` to the WiROS forward-localization recording in ``data_dir`` (~2-3 min).

    Uses every 4th row of the 50 Hz held series (unbiased in time, 4x cheaper; see :mod:`wiros.sim.bearing_errors`
    on why not the update instants). Every step is deterministic (fixed seeds):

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
    e_u = [wrap_deg(p - t) for t, p in zip(th_u, pr_u)]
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
            unit = (ss * t_quantile(ndtr(ou_unit(e1, d, sl)), sdof)
                    + fs * t_quantile(ndtr(ou_unit(e2, d, fl)), fdof))
            meas = fold_front_deg(fold_front_deg(th) + b + s / gm * unit)
            out.append((wrap_deg(meas - th) - b) * gm / s)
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
        return acf_length_m(np.mean([autocorrelation(on_distance_grid(flags[i].astype(float), d_u[i]), max_lag)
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
    sets = [[LinkDraw.draw(np.random.default_rng([k, 17, i]), d_u[i], model) for i in range(len(rec.aps))]
            for k in range(n_link_sets)]

    def gap5(log_factor: float) -> float:
        stats = []
        for drs in sets:
            pooled = np.abs(np.concatenate([wrap_deg(model.measure_draw_deg(dr, th_u[i], True, model.bias_std_deg,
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


__all__ = ["FIT_DECIMATION", "fit_wiros_recording", "replay"]
