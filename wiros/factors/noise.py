"""Noise models for bearing factors: a 1-D isotropic sigma (radians) wrapped in an optional robust M-estimator, and
how much a bearing counts when a link's errors are correlated over the distance travelled."""

from __future__ import annotations

import math
from collections.abc import Callable

import gtsam

from wiros.factors.errors import BadSigmaError

#: Robust kernels by name. The tuning constant is in units of sigma (whitened residual).
ROBUST_KERNELS: dict[str, Callable[[float], gtsam.noiseModel.mEstimator.Base]] = {
    "huber": gtsam.noiseModel.mEstimator.Huber.Create,
    "cauchy": gtsam.noiseModel.mEstimator.Cauchy.Create,
    "tukey": gtsam.noiseModel.mEstimator.Tukey.Create,
    "geman_mcclure": gtsam.noiseModel.mEstimator.GemanMcClure.Create,
}
DEFAULT_ROBUST_K = {"huber": 1.345, "cauchy": 2.385, "tukey": 4.685, "geman_mcclure": 1.0}


def check_sigma(sigma_rad: float) -> float:
    """Return ``sigma_rad`` as float or raise :class:`BadSigmaError`."""
    s = float(sigma_rad)
    if not (math.isfinite(s) and s > 0.0):
        raise BadSigmaError(f"bearing sigma must be a positive finite number of radians, got {sigma_rad!r}")
    return s


def bearing_noise(sigma_rad: float, robust: str | None = "huber", robust_k: float | None = None) -> gtsam.noiseModel.Base:
    """Noise model for one bearing: ``Isotropic.Sigma(1, sigma_rad)``, robustified by ``robust`` (None/"none" = plain).

    ``robust`` is one of :data:`ROBUST_KERNELS`; ``robust_k`` is the kernel's tuning constant in sigmas (default: the
    95 %-efficiency value for the kernel).
    """
    base = gtsam.noiseModel.Isotropic.Sigma(1, check_sigma(sigma_rad))
    if robust is None or robust == "none":
        return base
    try:
        make = ROBUST_KERNELS[robust]
    except KeyError:
        raise BadSigmaError(f"unknown robust kernel {robust!r}; known: {sorted(ROBUST_KERNELS)} or None") from None
    k = DEFAULT_ROBUST_K[robust] if robust_k is None else float(robust_k)
    return gtsam.noiseModel.Robust.Create(make(k), base)


#: cap of :func:`correlated_count` (a robot standing still: its bearings' errors do not change)
MAX_CORRELATED_COUNT = 1e3


def correlated_count(d_m: float, length_m: float, frac: float) -> float:
    """κ: a link's measurement ``d_m`` metres of travel after its previous one counts 1/κ of an independent one when
    a share ``frac`` of its error variance is correlated as exp(−d / ``length_m``) and the rest is independent:
    ``κ = (1 − f) + f·(1 + ρ)/(1 − ρ)``, ``ρ = exp(−d / L)``, at most :data:`MAX_CORRELATED_COUNT`. 1 for the first
    measurement (``d_m`` infinite), without correlation (``length_m`` or ``frac`` <= 0)."""
    if not math.isfinite(d_m) or length_m <= 0 or frac <= 0:
        return 1.0
    rho = math.exp(-max(d_m, 0.0) / length_m)
    return min((1.0 - frac) + frac * (1.0 + rho) / max(1.0 - rho, 1e-12), MAX_CORRELATED_COUNT)


__all__ = ["MAX_CORRELATED_COUNT", "ROBUST_KERNELS", "bearing_noise", "check_sigma", "correlated_count"]
