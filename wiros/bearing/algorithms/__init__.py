"""Bearing estimators: one base class, one module per algorithm, a name -> class registry.

    from wiros.bearing.algorithms import make_estimator, REGISTRY
    est = make_estimator("music", array)        # fft, aoa_only, full_svd, rx_svd, music, spotfi, aod
    e = est.estimate(window_of_prepared_frames)
"""

from wiros.bearing.algorithms import aoa_only, aod, fft, full_svd, music, rx_svd, spotfi  # noqa: F401 (registers)
from wiros.bearing.algorithms.base import (REGISTRY, BearingEstimator, Estimate, Grid, get_estimator,
                                           make_estimator)
from wiros.bearing.algorithms.aod import estimate_aod

ALGORITHMS = tuple(sorted(REGISTRY))

__all__ = ["ALGORITHMS", "REGISTRY", "BearingEstimator", "Estimate", "Grid", "estimate_aod", "get_estimator",
           "make_estimator"]
