"""The SLAM back end's own GTSAM pieces: its variable keys, the odometry edge with a heading bias, the sensor pose
of a robot-side bearing with a link bias and that bias's chain, and the iSAM2 relinearisation thresholds of every key
type.

Native factors only (the legacy :class:`BiasedOdometry` CustomFactor is kept for A/B benchmarks); see the model in
:mod:`wiros_slam.backend`.
"""

from __future__ import annotations

import gtsam
import numpy as np

from wiros.convention import wrap_angle

from .config import SlamConfig

X = gtsam.symbol_shorthand.X
A = gtsam.symbol_shorthand.A
BIAS = gtsam.symbol_shorthand.B(0)     # odometry heading bias (rad per metre), a gtsam Vector of size 1
# robot-side bias of AP j's bearings (SlamConfig.link_bias_sigma_rad): one bias D(j·V_STRIDE + k) (rad, Vector of
# size 1) per pass by the AP (k: its first sensor pose), chained from pass to pass, and at each of its sensor-pose
# keyframes k the sensor pose V(j·V_STRIDE + k) (Pose2): keyframe k turned by the pass's bias
D = gtsam.symbol_shorthand.D
V = gtsam.symbol_shorthand.V
V_STRIDE = 1 << 40
_SENSOR_YAW_RELIN_RAD = 0.1           # relinearisation threshold of the sensor poses' yaw and of their biases
_TIE_SIGMA = 1e-3                      # (m, rad) of the sensor-pose ties: as good as a hard constraint
_FREE_YAW_SIGMA_RAD = 10.0             # yaw sigma of the translation-only odometry BetweenFactorPose2 (≈ no information)
_BIAS_CHAIN_FLOOR_RAD = 1e-4           # sigma of one step of the bias chain with no random walk (a constant bias)


class BiasedOdometry:
    """Legacy (``heading_bias_factor="custom"``, kept for A/B benchmarks): a Python CustomFactor on
    ``(x<k-1>, x<k>, b0)`` with error ``e = Log(D(b)⁻¹ · x1⁻¹ x2)``, ``D(b) = (dx, dy, dθ − b·dist)``. Jacobians are the
    between-factor ones at small error. iSAM2 calls it back into Python on every relinearisation of its poses: the
    source of the 0.1-3 s update spikes at ~2,000 keyframes (bench/RESULTS.md)."""

    def __init__(self, delta: gtsam.Pose2) -> None:
        self.dx, self.dy, self.dth = delta.x(), delta.y(), delta.theta()
        self.dist = float(np.hypot(self.dx, self.dy))

    def __call__(self, this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        k1, k2, kb = this.keys()
        x1, x2 = values.atPose2(k1), values.atPose2(k2)
        b = float(values.atVector(kb)[0])
        z = x1.between(x2)
        d = gtsam.Pose2(self.dx, self.dy, self.dth - b * self.dist)
        e = gtsam.Pose2.Logmap(d.between(z))
        if H is not None:
            H[0] = -z.inverse().AdjointMap()
            H[1] = np.eye(3)
            H[2] = np.array([[0.0], [0.0], [self.dist]])
        return e


def odometry_factors(k1: int, k2: int, kb: int, delta: gtsam.Pose2, sigma_xy_m: float, sigma_yaw_rad: float,
                     x1_lin: gtsam.Pose2, x2_lin: gtsam.Pose2, bias_lin_rad_per_m: float) -> list[gtsam.NonlinearFactor]:
    """An odometry edge with a heading bias, as native factors only.

    The model is ``x2 = x1 · (t, dθ − b·dist)`` with the measured increment ``delta = (t, dθ)``, ``dist = |t|``. Its
    two parts separate exactly:

    - translation: ``R1ᵀ (t2 − t1) = t`` does not depend on ``b`` → ``BetweenFactorPose2(x1, x2, delta(b_lin))`` with
      sigmas ``(σ_xy, σ_xy, _FREE_YAW_SIGMA_RAD)``: its yaw row carries ~no information (its residual, milliradians,
      only enters the translation rows at second order through the Pose2 logmap);
    - yaw: ``e = θ2 − θ1 − dθ + b·dist`` is *linear* in the Pose2 tangent (``θ(p·Exp(ξ)) = θ + ξ_θ``) and in ``b``, so
      a Gaussian factor is exact: a ``JacobianFactor`` with rows ``[0 0 −1], [0 0 1], [dist]`` built at the
      linearization point ``(x1_lin, x2_lin, b_lin)`` and wrapped in a ``LinearContainerFactor``, which re-expresses
      it (in C++) at every relinearisation. Valid while each keyframe's yaw stays within ±π of ``x*_lin`` (its
      insertion-time estimate; the container measures yaw from there, wrapped).

    The split replaces the former single 3-key logmap error by its first-order-equivalent (identical at zero
    residual; they differ at mm·mrad).
    """
    dist = float(np.hypot(delta.x(), delta.y()))
    corrected = gtsam.Pose2(delta.x(), delta.y(), delta.theta() - bias_lin_rad_per_m * dist)
    translation = gtsam.BetweenFactorPose2(k1, k2, corrected, gtsam.noiseModel.Diagonal.Sigmas(
        np.array([sigma_xy_m, sigma_xy_m, _FREE_YAW_SIGMA_RAD])))
    # JacobianFactor error is A·δ − rhs; at δ = 0 it must equal e(x_lin)
    e_lin = float(wrap_angle(x2_lin.theta() - x1_lin.theta() - delta.theta() + bias_lin_rad_per_m * dist))
    yaw = gtsam.JacobianFactor(k1, np.array([[0.0, 0.0, -1.0]]), k2, np.array([[0.0, 0.0, 1.0]]),
                               kb, np.array([[dist]]), np.array([-e_lin]), gtsam.noiseModel.Isotropic.Sigma(
                                   1, sigma_yaw_rad))
    lin = gtsam.Values()
    lin.insert(k1, x1_lin)
    lin.insert(k2, x2_lin)
    lin.insert(kb, np.array([bias_lin_rad_per_m]))
    return [translation, gtsam.LinearContainerFactor(yaw, lin)]


def odometry_edge(cfg: SlamConfig, k: int, delta: gtsam.Pose2, x1_est: gtsam.Pose2, bias_rad_per_m: float
                  ) -> tuple[gtsam.Pose2, list[gtsam.NonlinearFactor]]:
    """The odometry edge from keyframe ``k − 1`` (estimate ``x1_est``) to ``k`` with the measured increment
    ``delta``, and keyframe k's initial estimate. Sigmas proportional to the increment (``odom_sigma_*``); with
    ``estimate_heading_bias`` the yaw corrected by the current bias estimate, through :func:`odometry_factors` (or
    the legacy :class:`BiasedOdometry` when ``heading_bias_factor`` is ``custom``)."""
    d = delta
    dist = float(np.hypot(d.x(), d.y()))
    s_xy = max(cfg.odom_sigma_min_xy_m, cfg.odom_sigma_xy_per_m * dist)
    s_yaw = max(cfg.odom_sigma_min_yaw_rad,
                cfg.odom_sigma_yaw_per_rad * abs(d.theta()) + cfg.odom_sigma_yaw_per_m * dist)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_xy, s_xy, s_yaw]))
    if not cfg.estimate_heading_bias:
        return x1_est.compose(d), [gtsam.BetweenFactorPose2(X(k - 1), X(k), d, noise)]
    est = x1_est.compose(gtsam.Pose2(d.x(), d.y(), d.theta() - bias_rad_per_m * dist))
    if cfg.heading_bias_factor == "native":
        return est, odometry_factors(X(k - 1), X(k), BIAS, d, s_xy, s_yaw, x1_est, est, bias_rad_per_m)
    return est, [gtsam.CustomFactor(noise, [X(k - 1), X(k), BIAS], BiasedOdometry(d))]


def sensor_pose_factors(kx: int, kv: int, kc: int, x_lin: gtsam.Pose2, c_lin_rad: float
                        ) -> tuple[gtsam.Pose2, list[gtsam.NonlinearFactor]]:
    """The sensor pose ``v = x · (0, 0, −c)`` of a robot keyframe ``x`` for one AP's robot-side bearings with that
    AP's bias ``c``, as native factors; returns v's initial value and the factors.

    A robot-side bearing ``z`` with bias is ``z = atan2(a − t) − θ − φ + c``: the native ``BearingFactorPose2`` from
    ``v`` (yaw ``θ − c``) expresses it exactly. ``v`` is tied to ``x`` by a ``BetweenFactorPose2`` on the
    translation (yaw row free) and by the exactly linear ``θ_v − θ_x + c = 0`` as a ``JacobianFactor`` in a
    ``LinearContainerFactor`` (as the odometry's yaw, :func:`odometry_factors`), both with ``_TIE_SIGMA``.
    """
    v_lin = x_lin.compose(gtsam.Pose2(0.0, 0.0, -c_lin_rad))
    translation = gtsam.BetweenFactorPose2(kx, kv, gtsam.Pose2(0.0, 0.0, -c_lin_rad), gtsam.noiseModel.Diagonal.Sigmas(
        np.array([_TIE_SIGMA, _TIE_SIGMA, _FREE_YAW_SIGMA_RAD])))
    yaw = gtsam.JacobianFactor(kx, np.array([[0.0, 0.0, -1.0]]), kv, np.array([[0.0, 0.0, 1.0]]),
                               kc, np.array([[1.0]]), np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, _TIE_SIGMA))
    lin = gtsam.Values()
    lin.insert(kx, x_lin)
    lin.insert(kv, v_lin)
    lin.insert(kc, np.array([c_lin_rad]))
    return v_lin, [translation, gtsam.LinearContainerFactor(yaw, lin)]


def link_bias_factor(cfg: SlamConfig, prev_key: int | None, key: int, gap_m: float) -> gtsam.NonlinearFactor:
    """The factor on ``key``, the link-bias state of an AP's new pass: its prior ``link_bias_sigma_rad`` on the AP's
    first pass, else a step of the chain from the previous pass's state ``prev_key``, ``gap_m`` metres of travel
    before (random walk ``link_bias_walk_rad_per_sqrt_m``, at least ``_BIAS_CHAIN_FLOOR_RAD``)."""
    if prev_key is None:
        return gtsam.PriorFactorVector(key, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(1, cfg.link_bias_sigma_rad))
    walk = cfg.link_bias_walk_rad_per_sqrt_m ** 2 * gap_m
    return gtsam.BetweenFactorVector(prev_key, key, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(
        1, float(np.sqrt(walk + _BIAS_CHAIN_FLOOR_RAD ** 2))))


def relinearize_thresholds(cfg: SlamConfig) -> gtsam.ISAM2ThresholdMap:
    """Per-variable-type iSAM2 relinearisation thresholds (Pose2 tangent order x, y, yaw) for every key type used."""
    yaw = cfg.relinearize_threshold
    xy = yaw if cfg.relinearize_threshold_xy_m is None else cfg.relinearize_threshold_xy_m
    thresholds = gtsam.ISAM2ThresholdMap()
    # every symbol character in the graph needs an entry (iSAM2 looks it up unchecked)
    for chr_ in (chr(gtsam.Symbol(X(0)).chr()), chr(gtsam.Symbol(A(0)).chr())):
        thresholds.insert((chr_, np.array([xy, xy, yaw])))
    thresholds.insert((chr(gtsam.Symbol(BIAS).chr()), np.array([yaw])))
    # a sensor pose's yaw enters its bearings linearly (only their xy Jacobian turns with it); its bias D only
    # linear factors: neither needs relinearising for small changes
    thresholds.insert((chr(gtsam.Symbol(V(0)).chr()), np.array([xy, xy, _SENSOR_YAW_RELIN_RAD])))
    thresholds.insert((chr(gtsam.Symbol(D(0)).chr()), np.array([_SENSOR_YAW_RELIN_RAD])))
    return thresholds
