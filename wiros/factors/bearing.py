"""Bearing factors: robot-side, AP-side and the two-way (P2SLAM) pair.

Model. An observer (robot body or AP) with Pose2 ``x_o`` carries an array mounted at ``mount`` (yaw offset ``φ``,
lever arm ``l_o``). It measures the local bearing ``θ`` (AoA, or AoD for a transmitting array: same convention,
:mod:`wiros.convention`) toward a target whose antenna sits at ``p`` (a Point2, or a Pose2 plus a lever arm ``l_t``)::

    a = t_o + R(ψ_o) l_o,    θ_pred = atan2(p − a) − ψ_o − φ,    error = wrap(θ_pred − θ_meas)

which is the error of GTSAM's own BearingFactor (``measured.localCoordinates(predicted)``).

Which GTSAM factor is built:

- no lever arm on either end -> native ``BearingFactor2D`` (target Point2) or ``BearingFactorPose2`` (target Pose2)
  with the measurement rotated into the body frame, ``Rot2(θ + φ)``. These are ~10-100x faster than Python factors.
- a lever arm, or the ``mixture`` mirror policy -> :class:`OffsetBearingFactor`, a Python ``CustomFactor`` with an
  analytic Jacobian. Native 2-D bearing factors have no body-to-sensor offset, and expressing one with an extra
  sensor-pose variable and a hard BetweenFactor doubles the variables per pose; a CustomFactor is the smaller cost.

Mirror ambiguity of linear arrays (``θ ≡ π − θ``; the array reports ``[−π/2, π/2]``), policy ``mirror``:

- ``"none"``: use the measurement as reported (2-D arrays, or when the target is known to be in front).
- ``"estimate"``: pick the branch nearer the bearing predicted from ``values`` (the current estimate) when the factor
  is built; the factor is then native. Rebuild the factor to re-choose (as the apps do when they re-linearise).
- ``"mixture"``: a max-mixture of the two branches, re-chosen at every linearisation (the branch with the smaller
  residual wins; equal weights). Needs the CustomFactor.
"""

from __future__ import annotations

import math
from enum import Enum
from typing import Sequence

import gtsam
import numpy as np

from wiros.convention import wrap_angle
from wiros.factors.errors import FactorError
from wiros.factors.mount import CENTRED, ArrayMount
from wiros.factors.noise import bearing_noise

_J = np.array([[0.0, -1.0], [1.0, 0.0]])


class Mirror(str, Enum):
    """Mirror-ambiguity policy for linear-array bearings (see the module docs)."""

    NONE = "none"
    ESTIMATE = "estimate"
    MIXTURE = "mixture"


def mirror_twin(local_rad: float) -> float:
    """The other branch ``π − θ`` of a linear-array bearing, wrapped to ``[−π, π)``."""
    return float(wrap_angle(math.pi - float(local_rad)))


def resolve_mirror(measured_local_rad: float, predicted_local_rad: float) -> float:
    """The branch of ``{θ, π − θ}`` nearest the predicted local bearing."""
    twin = mirror_twin(measured_local_rad)
    e0 = abs(wrap_angle(predicted_local_rad - measured_local_rad))
    e1 = abs(wrap_angle(predicted_local_rad - twin))
    return float(measured_local_rad) if e0 <= e1 else twin


def _target_position(values: gtsam.Values, key: int, is_point: bool, lever: np.ndarray) -> tuple[np.ndarray, gtsam.Pose2 | None]:
    if is_point:
        return np.asarray(values.atPoint2(key), dtype=float), None
    pose = values.atPose2(key)
    return np.asarray(pose.transformFrom(lever), dtype=float), pose


def predicted_local_bearing(
    values: gtsam.Values,
    observer_key: int,
    target_key: int,
    *,
    target: str = "pose",
    observer_mount: ArrayMount = CENTRED,
    target_lever_arm_m: Sequence[float] = (0.0, 0.0),
) -> float:
    """The local bearing the observer's array would measure toward the target at ``values``."""
    pose = values.atPose2(observer_key)
    a = np.asarray(pose.transformFrom(np.asarray(observer_mount.lever_arm_m, dtype=float)))
    p, _ = _target_position(values, target_key, target == "point", np.asarray(target_lever_arm_m, dtype=float))
    d = p - a
    return float(wrap_angle(math.atan2(d[1], d[0]) - pose.theta() - observer_mount.yaw_offset_rad))


class OffsetBearingFactor:
    """Error function of the Python bearing factor with lever arms and an optional max-mixture mirror.

    Build it with :func:`bearing_factor`; this class only holds the measurement and evaluates error and Jacobians.
    """

    def __init__(self, local_rad: float, observer_mount: ArrayMount, target_lever_arm_m: Sequence[float],
                 target_is_point: bool, mixture: bool) -> None:
        self.branches = (float(local_rad), mirror_twin(local_rad)) if mixture else (float(local_rad),)
        self.yaw_offset = float(observer_mount.yaw_offset_rad)
        self.lever_o = np.asarray(observer_mount.lever_arm_m, dtype=float)
        self.lever_t = np.asarray(target_lever_arm_m, dtype=float)
        self.target_is_point = target_is_point

    def __call__(self, this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        ko, kt = this.keys()
        pose = values.atPose2(ko)
        c, s = math.cos(pose.theta()), math.sin(pose.theta())
        R = np.array([[c, -s], [s, c]])
        a = np.array([pose.x(), pose.y()]) + R @ self.lever_o
        p, tpose = _target_position(values, kt, self.target_is_point, self.lever_t)
        d = p - a
        r2 = float(d @ d)
        if r2 < 1e-18:
            raise FactorError("bearing factor evaluated with observer and target at the same position")
        pred = math.atan2(d[1], d[0]) - pose.theta() - self.yaw_offset
        err = min((float(wrap_angle(pred - m)) for m in self.branches), key=abs)
        if H is not None:
            g = np.array([-d[1], d[0]]) / r2                       # d atan2(d) / d d
            H[0] = np.array([[*(-g @ R), -g @ R @ _J @ self.lever_o - 1.0]])
            if self.target_is_point:
                H[1] = g.reshape(1, 2)
            else:
                assert tpose is not None, "a Pose2 target has its pose"
                c2, s2 = math.cos(tpose.theta()), math.sin(tpose.theta())
                R2 = np.array([[c2, -s2], [s2, c2]])
                H[1] = np.array([[*(g @ R2), g @ R2 @ _J @ self.lever_t]])
        return np.array([err])


def bearing_factor(
    observer_key: int,
    target_key: int,
    local_bearing_rad: float,
    sigma_rad: float,
    *,
    target: str = "pose",
    observer_mount: ArrayMount = CENTRED,
    target_lever_arm_m: Sequence[float] = (0.0, 0.0),
    mirror: Mirror | str = Mirror.NONE,
    values: gtsam.Values | None = None,
    robust: str | None = "huber",
    robust_k: float | None = None,
) -> gtsam.NonlinearFactor:
    """One bearing measured by ``observer_key`` (a Pose2) toward ``target_key`` (a Pose2, or a Point2 if
    ``target="point"``), as the fastest GTSAM factor that expresses it (see the module docs).

    ``local_bearing_rad`` is in the observer's *array* frame; ``sigma_rad`` scales the (robust) noise model. With
    ``mirror="estimate"``, ``values`` must hold both keys, otherwise the reported branch is kept.
    """
    if target not in ("pose", "point"):
        raise FactorError(f"target must be 'pose' or 'point', got {target!r}")
    theta = float(local_bearing_rad)
    if not math.isfinite(theta):
        raise FactorError(f"bearing must be finite, got {local_bearing_rad!r}")
    mirror = Mirror(mirror)
    noise = bearing_noise(sigma_rad, robust, robust_k)
    lever_t = tuple(float(v) for v in target_lever_arm_m)
    if mirror is Mirror.ESTIMATE and values is not None and values.exists(observer_key) and values.exists(target_key):
        pred = predicted_local_bearing(values, observer_key, target_key, target=target,
                                       observer_mount=observer_mount, target_lever_arm_m=lever_t)
        theta = resolve_mirror(theta, pred)
    # lever_t is a 2-tuple (another length raises in np.hypot); numpy's stubs cannot type a ufunc's star-args call
    if (observer_mount.has_lever_arm
            or np.hypot(*lever_t) > 0.0  # type: ignore[call-overload]
            or mirror is Mirror.MIXTURE):
        fn = OffsetBearingFactor(theta, observer_mount, lever_t, target == "point", mirror is Mirror.MIXTURE)
        return gtsam.CustomFactor(noise, [observer_key, target_key], fn)
    measured = gtsam.Rot2(float(wrap_angle(theta + observer_mount.yaw_offset_rad)))
    if target == "point":
        return gtsam.BearingFactor2D(observer_key, target_key, measured, noise)
    return gtsam.BearingFactorPose2(observer_key, target_key, measured, noise)


def robot_bearing_factor(robot_key: int, target_key: int, aoa_rad: float, sigma_rad: float, *,
                         target: str = "point", robot_mount: ArrayMount = CENTRED,
                         target_lever_arm_m: Sequence[float] = (0.0, 0.0), **kwargs) -> gtsam.NonlinearFactor:
    """Robot-side bearing: AoA measured on the robot's array toward an AP or device (Point2 by default)."""
    return bearing_factor(robot_key, target_key, aoa_rad, sigma_rad, target=target, observer_mount=robot_mount,
                          target_lever_arm_m=target_lever_arm_m, **kwargs)


def ap_bearing_factor(ap_key: int, robot_key: int, bearing_rad: float, sigma_rad: float, *,
                      robot: str = "pose", ap_mount: ArrayMount = CENTRED,
                      robot_lever_arm_m: Sequence[float] = (0.0, 0.0), **kwargs) -> gtsam.NonlinearFactor:
    """AP-side bearing: AoA (or AoD) measured at the AP's array toward the robot (a Pose2, or Point2 if
    ``robot="point"``; ``robot_lever_arm_m`` is where the robot's antenna sits on its body)."""
    return bearing_factor(ap_key, robot_key, bearing_rad, sigma_rad, target=robot, observer_mount=ap_mount,
                          target_lever_arm_m=robot_lever_arm_m, **kwargs)


def two_way_factors(robot_key: int, ap_key: int, robot_aoa_rad: float, ap_bearing_rad: float,
                    sigma_robot_rad: float, sigma_ap_rad: float, *, robot_mount: ArrayMount = CENTRED,
                    ap_mount: ArrayMount = CENTRED, **kwargs) -> list[gtsam.NonlinearFactor]:
    """The P2SLAM two-way pair between a robot Pose2 and an AP Pose2 (AP orientation unknown):
    ``[robot -> AP (robot-side AoA), AP -> robot (AP-side AoA/AoD)]``. Each end's lever arm is used as the other's
    target offset. Keyword arguments (mirror, values, robust, robust_k) go to both factors."""
    return [
        bearing_factor(robot_key, ap_key, robot_aoa_rad, sigma_robot_rad, target="pose", observer_mount=robot_mount,
                       target_lever_arm_m=ap_mount.lever_arm_m, **kwargs),
        bearing_factor(ap_key, robot_key, ap_bearing_rad, sigma_ap_rad, target="pose", observer_mount=ap_mount,
                       target_lever_arm_m=robot_mount.lever_arm_m, **kwargs),
    ]


__all__ = ["Mirror", "OffsetBearingFactor", "ap_bearing_factor", "bearing_factor", "mirror_twin",
           "predicted_local_bearing", "resolve_mirror", "robot_bearing_factor", "two_way_factors"]
