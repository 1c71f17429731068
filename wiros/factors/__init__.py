"""GTSAM bearing factors built from :class:`wiros.bearing.Bearing` measurements.

Public API::

    from wiros.factors import (ArrayMount, Mirror, bearing_noise, bearing_factor, robot_bearing_factor,
                               ap_bearing_factor, two_way_factors, factor_from_bearing, weak_pose_prior)

- :func:`bearing_factor` (``observer Pose2 -> target Pose2|Point2``): the general one; native ``BearingFactor2D`` /
  ``BearingFactorPose2`` when no lever arm, else a CustomFactor with analytic Jacobians.
- :func:`robot_bearing_factor`: robot-side AoA toward an AP/device; :func:`ap_bearing_factor`: AP-side AoA/AoD toward
  the robot; :func:`two_way_factors`: the P2SLAM pair between robot and AP poses.
- :class:`ArrayMount`: yaw offset + lever arm of an array on its carrier; :class:`Mirror`: linear-array mirror policy
  (``none`` / ``estimate`` / ``mixture``).
- :func:`bearing_noise`: ``Isotropic(σ)`` wrapped in Huber/Cauchy/Tukey/Geman-McClure.
- :func:`weak_pose_prior` / :func:`weak_point_prior` / :func:`known_pose_prior`: keep iSAM2 well posed when an AP is
  first seen.

Error convention: ``wrap(predicted_local − measured_local)`` radians, with angles as in :mod:`wiros.convention`.
"""

from __future__ import annotations

import gtsam

from wiros.factors.bearing import (Mirror, OffsetBearingFactor, ap_bearing_factor, bearing_factor, mirror_twin,
                                   predicted_local_bearing, resolve_mirror, robot_bearing_factor, two_way_factors)
from wiros.factors.errors import BadSigmaError, FactorError
from wiros.factors.mount import CENTRED, ArrayMount
from wiros.factors.noise import ROBUST_KERNELS, bearing_noise, check_sigma
from wiros.factors.priors import known_pose_prior, weak_point_prior, weak_pose_prior


def factor_from_bearing(bearing, observer_key: int, target_key: int, *, use: str = "aoa",
                        **kwargs) -> gtsam.NonlinearFactor:
    """A :func:`bearing_factor` from a :class:`wiros.bearing.Bearing` (``use="aoa"`` or ``"aod"``), sigma from it."""
    if use == "aod":
        if bearing.aod_rad is None:
            raise FactorError(f"bearing from {bearing.txmac} at {bearing.rx_id} has no AoD")
        sigma = bearing.sigma_aod_rad if bearing.sigma_aod_rad is not None else bearing.sigma_aoa_rad
        return bearing_factor(observer_key, target_key, bearing.aod_rad, sigma, **kwargs)
    return bearing_factor(observer_key, target_key, bearing.aoa_rad, bearing.sigma_aoa_rad, **kwargs)


__all__ = [
    "ArrayMount", "BadSigmaError", "CENTRED", "FactorError", "Mirror", "OffsetBearingFactor", "ROBUST_KERNELS",
    "ap_bearing_factor", "bearing_factor", "bearing_noise", "check_sigma", "factor_from_bearing", "known_pose_prior",
    "mirror_twin", "predicted_local_bearing", "resolve_mirror", "robot_bearing_factor", "two_way_factors",
    "weak_point_prior", "weak_pose_prior",
]
