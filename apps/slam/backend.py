"""The iSAM2 back end of wiros SLAM (P2SLAM-style): odometry keyframes plus robot-side and AP-side bearings.

ROS-free; the ``wiros slam`` CLI, the ``slam_node`` and the tests all drive :class:`SlamBackend`.

Model:

- Variables: robot keyframes ``x<k>`` (Pose2) and access points ``a<j>`` (Pose2: position *and* array yaw unknown).
- Gauge: a tight prior on ``x0`` at the first odometry pose, so the map frame is the odometry frame at start and no
  trajectory alignment is needed (or allowed) when scoring.
- Odometry: between consecutive keyframes (selected by distance, angle or time), with a diagonal noise proportional
  to the increment. With the heading bias ``b`` (rad/m, variable ``b0``) the measured increment's yaw is corrected by
  ``-b·dist``; every odometry edge is then two native GTSAM factors (see :func:`_odometry_factors`): a
  ``BetweenFactorPose2`` for the translation (yaw left free) and an exactly linear yaw factor on
  ``(x<k-1>, x<k>, b0)`` held in a ``LinearContainerFactor``. No Python callback runs when iSAM2 relinearises.
- Bearings: ``BearingFactorPose2`` robot→AP (AoA at the robot) and AP→robot (AoA at the AP). A bearing is attached
  to the nearest keyframe in time; the odometry increment between the keyframe and the bearing time is folded into
  the measurement using the current estimate of the range (exact for the ray direction, second-order in the range).
- Robustness: RSSI threshold, innovation (Mahalanobis) gating against the current estimate once an AP is settled,
  and an M-estimator (Cauchy by default) on every bearing factor.
- New APs: bearings are buffered until a multi-ray intersection has enough parallax (:mod:`wiros_slam.apinit`); the AP
  then enters with a weak prior (or the APS YAML prior when asked), so iSAM2 never sees an indeterminate system.

Real bearing errors (issue #15; :meth:`SlamConfig.before_issue15` turns all of this off):

- Correlation: a link's errors persist over metres of travel, so its bearings are not independent. Each one counts
  as 1/κ of an independent bearing, κ from the robot's travel since the link's previous one
  (``bearing_corr_length_m``, ``bearing_corr_frac``): its sigma is inflated by √κ while the kernel and the gate
  keep the per-bearing scale. The AP initialisation counts its rays the same way, and an AP enters only once its
  robot-side rays place it within ``init_max_region_m`` (:func:`wiros_slam.apinit.ray_region_radius_m`).
- Per-link bias: the AP-side bearings' constant bias is the AP's (unknown) yaw. The robot-side bearings of AP ``j``
  get a bias state ``d<j,·>`` (prior ``link_bias_sigma_rad``), one per pass by the AP, chained from pass to pass,
  through native factors only: a robot-side bearing is a ``BearingFactorPose2`` from a sensor pose ``v<j,k>`` (the
  keyframe turned by the bias, one per ``sensor_pose_spacing_m`` of travel) tied to ``x<k>`` and ``d`` exactly
  (:func:`_sensor_pose_factors`).
- Re-anchoring: far, consistent fixes are not taken for a kidnap while the AP-side bearings held meanwhile fit the
  map's pose better than the fixes' (``reanchor_check_bearings``).
"""

from __future__ import annotations

import bisect
import dataclasses
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Protocol

import gtsam
import numpy as np

from wiros.convention import wrap_angle
from wiros.errors import ParameterError
from wiros.factors import CENTRED, ArrayMount, bearing_factor, weak_pose_prior

from .apinit import init_ap_pose, ray_region_radius_m

X = gtsam.symbol_shorthand.X
A = gtsam.symbol_shorthand.A
BIAS = gtsam.symbol_shorthand.B(0)     # odometry heading bias (rad per metre), a gtsam Vector of size 1
# robot-side bias of AP j's bearings (SlamConfig.link_bias_sigma_rad): one bias D(j·_V_STRIDE + k) (rad, Vector of
# size 1) per pass by the AP (k: its first sensor pose), chained from pass to pass, and at each of its sensor-pose
# keyframes k the sensor pose V(j·_V_STRIDE + k) (Pose2): keyframe k turned by the pass's bias
D = gtsam.symbol_shorthand.D
V = gtsam.symbol_shorthand.V
_V_STRIDE = 1 << 40
_VETO_MIN_BEARINGS = 4                 # AP-side bearings needed to veto a re-anchor (SlamConfig.reanchor_check_bearings)
_VETO_MARGIN = 0.1                     # ... and their mean robust cost must favour the map by this much
_SENSOR_YAW_RELIN_RAD = 0.1           # relinearisation threshold of the sensor poses' yaw and of their biases
_PASS_GAP_M = 10.0                     # sensor poses of an AP this far apart belong to different passes
_BIAS_CHAIN_FLOOR_RAD = 1e-4           # sigma of one step of the bias chain with no random walk (a constant bias)
_TIE_SIGMA = 1e-3                      # (m, rad) of the sensor-pose ties: as good as a hard constraint
_MAX_KAPPA = 1e3                       # cap of the correlation inflation (a robot standing still)
_MAX_LINKS = 4096                      # links remembered for bearing_min_interval_s (least recently heard evicted)


_FREE_YAW_SIGMA_RAD = 10.0             # yaw sigma of the translation-only odometry BetweenFactorPose2 (≈ no information)


class _BiasedOdometry:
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


def _odometry_factors(k1: int, k2: int, kb: int, delta: gtsam.Pose2, sigma_xy_m: float, sigma_yaw_rad: float,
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


def _sensor_pose_factors(kx: int, kv: int, kc: int, x_lin: gtsam.Pose2, c_lin_rad: float
                         ) -> tuple[gtsam.Pose2, list[gtsam.NonlinearFactor]]:
    """The sensor pose ``v = x · (0, 0, −c)`` of a robot keyframe ``x`` for one AP's robot-side bearings with that
    AP's bias ``c``, as native factors; returns v's initial value and the factors.

    A robot-side bearing ``z`` with bias is ``z = atan2(a − t) − θ − φ + c``: the native ``BearingFactorPose2`` from
    ``v`` (yaw ``θ − c``) expresses it exactly. ``v`` is tied to ``x`` by a ``BetweenFactorPose2`` on the
    translation (yaw row free) and by the exactly linear ``θ_v − θ_x + c = 0`` as a ``JacobianFactor`` in a
    ``LinearContainerFactor`` (as the odometry's yaw, :func:`_odometry_factors`), both with ``_TIE_SIGMA``.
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


def _relinearize_thresholds(cfg: "SlamConfig") -> gtsam.ISAM2ThresholdMap:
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


def _rigid_fit_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, float]:
    """Least-squares rotation (rad) and shift taking points ``src`` (N, 2) onto ``dst``; and the RMS residual (m)."""
    cs, cd = src.mean(0), dst.mean(0)
    a, b = src - cs, dst - cd
    rot = float(np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))) if len(src) > 1 else 0.0
    c, s = np.cos(rot), np.sin(rot)
    r = np.array([[c, -s], [s, c]])
    shift = cd - r @ cs
    res = dst - (src @ r.T + shift)
    return rot, shift, float(np.sqrt(np.mean(np.sum(res ** 2, 1))))


def _world_xy_cov(yaw_rad: float, cov_tangent: np.ndarray) -> np.ndarray:
    """The xy block of a Pose2 tangent-space covariance rotated into the world frame (first order)."""
    return _world_pose_cov(yaw_rad, np.asarray(cov_tangent)[:2, :2])


def _world_pose_cov(yaw_rad: float, cov_tangent: np.ndarray) -> np.ndarray:
    """A Pose2 tangent-space (body-frame) covariance, 2x2 (x, y) or 3x3 (x, y, yaw), in the world frame: the
    translation rows and columns rotated by the yaw, the yaw variance unchanged (first order)."""
    cov = np.asarray(cov_tangent, float)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    j = np.eye(cov.shape[0])
    j[:2, :2] = [[c, -s], [s, c]]
    return j @ cov @ j.T


class BearingLike(Protocol):
    """What the back end reads from a bearing (``wiros.bearing.types.Bearing`` fits)."""

    t: float
    rx_id: str
    txmac: str
    rssi_dbm: float
    aoa_rad: float
    sigma_aoa_rad: float


@dataclass
class SlamConfig:
    """Tuning of :class:`SlamBackend`. Defaults suit a ground robot at ~0.5 m/s with ~7° median bearing error and
    the error structure of real WiROS bearings (per-link bias, errors correlated over metres of travel: the
    ``wiros_real`` model of :mod:`wiros.sim.bearing_errors`, bench/RESULTS.md "SLAM under real bearing errors")."""

    kf_dist_m: float = 0.5
    kf_angle_rad: float = np.deg2rad(20.0)
    kf_dt_s: float = 2.0
    odom_sigma_xy_per_m: float = 0.05
    odom_sigma_yaw_per_rad: float = 0.02
    odom_sigma_yaw_per_m: float = 0.005
    odom_sigma_min_xy_m: float = 0.005
    odom_sigma_min_yaw_rad: float = 0.002
    origin_sigma_xy_m: float = 1e-3
    origin_sigma_yaw_rad: float = 1e-3
    robust: str = "cauchy"                 # "cauchy", "huber" or "none"
    robust_k: float = 2.0                  # in units of sigma
    bearing_sigma_min_rad: float = np.deg2rad(2.0)
    bearing_sigma_scale: float = 1.0
    min_rssi_dbm: float = -95.0
    # at most one bearing per (rx_id, txmac) link per this interval (0 = all). Live multipath errors persist over
    # ~0.5-1 s of motion, so a 15 Hz stream is not 15 independent measurements a second; feeding them all made the
    # map overconfident (slam scene, 300 s live run offline: ATE 1.36 m with all, 0.63 m at 0.5 s)
    bearing_min_interval_s: float = 0.5
    gate_k: float = 3.0                    # innovation gate, in combined sigmas
    gate_after_factors: int = 40           # gate an AP's bearings only once it has this many factors
    init_min_bearings: int = 30
    init_min_parallax_rad: float = np.deg2rad(30.0)
    init_max_sigma_m: float = 3.0          # (with bearing_corr_length_m, the fit's sigma counts correlated bearings)
    init_min_inlier_frac: float = 0.7
    init_max_obs: int = 400                # the initialisation uses at most about this many buffered bearings
    init_every: int = 10                   # retry the AP initialisation every this many new buffered bearings
    init_min_robot_side: int = 0           # ... and (unless priors are used) at least this many robot-side bearings
                                           #   (AP-side-only inits are ill-posed on a short straight drive)
    ap_weak_prior_sigma_xy_m: float = 20.0
    ap_weak_prior_sigma_yaw_rad: float = np.pi
    use_ap_priors: bool = False
    ap_prior_sigma_xy_m: float = 0.5
    ap_prior_sigma_yaw_rad: float = np.deg2rad(10.0)
    robot_mount: ArrayMount = CENTRED     # robot array on the base: yaw offset + lever arm
    robot_array_linear: bool = False
    estimate_heading_bias: bool = True   # estimate a constant odometry heading bias (rad/m) jointly
    heading_bias_factor: str = "native"    # "native" (see _odometry_factors) or "custom" (legacy Python factor, A/B)
    heading_bias_prior_rad_per_m: float = 0.005
    # iSAM2 relinearises a variable whose delta exceeds these: yaw (and the bias, rad/m) relinearize_threshold,
    # translation relinearize_threshold_xy_m (None = relinearize_threshold too, uniform as before). 0.1 m costs no
    # accuracy (a bearing's linearisation error is ~(δ/range)²) and ends the update spikes of relinearising the whole
    # trajectory every time it flexes by 2 cm (bench/RESULTS.md "SLAM without spikes")
    relinearize_threshold: float = 0.02
    relinearize_threshold_xy_m: float | None = 0.1
    relinearize_skip: int = 5
    # iSAM2 checks the relinearisation thresholds only in the part of the Bayes tree an update touches (its
    # enablePartialRelinearizationCheck): the bias states of the APs sit in every top clique
    relinearize_partial_check: bool = True
    extra_updates_on_init: int = 3
    cov_refresh_keyframes: int = 10
    reanchor_jump_m: float = 4.0           # a relocalization fix this far from the SLAM pose ...
    reanchor_hold_s: float = 2.0           # ... consistently for this long starts a new segment (kidnap)
    reanchor_max_spread_m: float = 2.0     # ... the fixes of that window agree with the odometry within this
    reanchor_jump_sigmas: float = 3.0      # ... only fixes whose jump exceeds this many of their own sigmas count
    reanchor_min_ap_dist_m: float = 1.5    # ... and none within this of an AP (mapped or known): ill-conditioned
    # ... and not when the AP-side bearings held meanwhile fit the map's pose better than the fixes' (a fix source
    # misled for seconds by a reflection on one of its links is not a kidnap)
    reanchor_check_bearings: bool = True
    # --- real bearing errors (issue #15; before_issue15() turns these off). Defaults: the fit of the real WiROS
    # recording (bench/RESULTS.md "Real bearing-error model": slow part 3.3 m, about half the variance) ---
    # errors correlated over this much robot travel: a link's bearing d metres after its previous one counts as
    # 1/κ of an independent one, κ = (1 − f) + f·(1 + ρ)/(1 − ρ), ρ = exp(−d / L) (its sigma is inflated by √κ; the
    # robust kernel and the innovation gate keep the per-bearing scale). 0 = every bearing independent
    bearing_corr_length_m: float = 3.3
    bearing_corr_frac: float = 0.5         # f: the fraction of a bearing's error variance that is so correlated
    # a constant bias of each AP's robot-side bearings, estimated as a state with this prior sigma (0 = none). The
    # AP-side bearings' bias is absorbed by the AP's own (unknown) yaw; each bearing's own sigma is then taken
    # without it (sqrt(sigma² − this²), at least sigma / 2)
    link_bias_sigma_rad: float = np.deg2rad(5.9)
    # ... its robot-side bearings then attach to one keyframe ("sensor pose") per this much travel (0 = each to its
    # nearest keyframe): every sensor pose is one more variable
    sensor_pose_spacing_m: float = 2.0
    link_bias_walk_rad_per_sqrt_m: float = 0.0   # ... and drift by this random walk from one pass to the next
    # an AP is initialised only once its robot-side rays place it within this radius (m) of the fit at 2 sigma,
    # their information counted with bearing_corr_length_m (apinit.ray_region_radius_m; 0 = no check): rays from a
    # few metres of travel leave the range open, and correlated errors make a false intersection look precise
    init_max_region_m: float = 10.0

    @classmethod
    def before_issue15(cls, **overrides) -> "SlamConfig":
        """The back end as it was before the real-bearing-error changes of issue #15 (A/B benchmarks): those
        features off and ``init_max_sigma_m`` 0.75; ``overrides`` as in the constructor."""
        kw: dict[str, Any] = dict(bearing_corr_length_m=0.0, link_bias_sigma_rad=0.0, init_max_region_m=0.0,
                                  init_max_sigma_m=0.75, relinearize_partial_check=False,
                                  reanchor_check_bearings=False)
        kw.update(overrides)
        return cls(**kw)

    def __post_init__(self) -> None:
        if self.heading_bias_factor not in ("native", "custom"):
            raise ParameterError(f"heading_bias_factor must be native or custom, not {self.heading_bias_factor!r}")
        if self.robust not in ("cauchy", "huber", "none"):
            raise ParameterError(f"robust must be cauchy, huber or none, not {self.robust!r}")
        for name in ("kf_dist_m", "kf_angle_rad", "kf_dt_s", "bearing_sigma_min_rad", "gate_k", "robust_k"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("relinearize_threshold", "relinearize_threshold_xy_m"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ParameterError(f"{name} must be > 0, got {v!r}")
        if not self.bearing_min_interval_s >= 0:
            raise ParameterError(f"bearing_min_interval_s must be >= 0, got {self.bearing_min_interval_s!r}")
        for name in ("bearing_corr_length_m", "link_bias_sigma_rad", "sensor_pose_spacing_m",
                     "link_bias_walk_rad_per_sqrt_m", "init_max_region_m"):
            if not getattr(self, name) >= 0:
                raise ParameterError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.bearing_corr_frac <= 1.0:
            raise ParameterError(f"bearing_corr_frac must be in [0, 1], got {self.bearing_corr_frac!r}")


@dataclass
class ApSpec:
    """An access point as listed in the APS YAML. ``xy_m``/``yaw_rad`` are only used as priors when asked."""

    id: str
    rx_id: str
    mac: str
    xy_m: np.ndarray | None = None
    yaw_rad: float | None = None
    array_linear: bool = False


@dataclass
class _Obs:
    """One bearing, attached to keyframe ``kf`` with the odometry increment ``delta`` from it to the bearing time."""

    robot_side: bool
    kf: int
    delta: gtsam.Pose2
    local_rad: float        # AoA in the receiving array's frame (robot array or AP array)
    sigma_rad: float
    linear: bool
    kappa: float = 1.0      # correlation inflation of the information (see SlamConfig.bearing_corr_length_m)


@dataclass
class _ApState:
    spec: ApSpec
    index: int
    initialised: bool = False
    buffer: list[_Obs] = field(default_factory=list)
    n_since_try: int = 0
    n_factors: int = 0
    xy: np.ndarray | None = None
    yaw: float = 0.0
    cov: np.ndarray = field(default_factory=lambda: np.diag([100.0, 100.0, 10.0]))
    bias_rad: float = 0.0                  # estimate of the robot-side bias (SlamConfig.link_bias_sigma_rad) ...
    bias_key: int | None = None            # ... its latest state D
    bias_dist_m: float = 0.0               # ... the path length where it starts
    sensor_dist_m: float = 0.0             # path length of the latest sensor pose
    sensor_kfs: set[int] = field(default_factory=set)    # keyframes with a sensor pose V for this AP
    sensor_anchor: tuple[int, float] | None = None        # latest sensor-pose keyframe and its path length (m)


class SlamBackend:
    """Incremental P2SLAM-style estimator. Feed odometry and bearings in (roughly) time order."""

    def __init__(self, aps: list[ApSpec], robot_id: str, robot_mac: str | None = None,
                 config: SlamConfig | None = None) -> None:
        self.cfg = config or SlamConfig()
        self.robot_id = robot_id
        self.robot_mac = robot_mac.lower() if robot_mac else None
        self.aps = [_ApState(spec, j) for j, spec in enumerate(aps)]
        self._ap_by_mac = {s.spec.mac.lower(): s for s in self.aps}
        self._ap_by_rx = {s.spec.rx_id: s for s in self.aps}
        if len(self._ap_by_mac) != len(aps) or len(self._ap_by_rx) != len(aps):
            raise ParameterError("AP MACs and rx_ids must be unique")
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(_relinearize_thresholds(self.cfg))
        params.relinearizeSkip = self.cfg.relinearize_skip
        params.enablePartialRelinearizationCheck = self.cfg.relinearize_partial_check
        self.isam = gtsam.ISAM2(params)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        # odometry samples (all) and keyframes
        self._odom_t: list[float] = []
        self._odom_pose: list[gtsam.Pose2] = []
        self._odom_dist: list[float] = []          # cumulative odometry path length (m)
        self._link_last_dist: dict[tuple[str, str, bool], float] = {}   # see bearing_corr_length_m
        self.kf_t: list[float] = []
        self._kf_odom: list[gtsam.Pose2] = []
        self._kf_est: list[gtsam.Pose2] = []       # latest estimate of each keyframe (refreshed lazily)
        self._pending: list[tuple[float, int, BearingLike]] = []
        self._seq = 0
        self._rob_cov = np.diag([1e-6, 1e-6, 1e-6])
        self._bias = 0.0
        self.segment_starts_s: list[float] = []         # times of the re-anchors (kidnaps), see offer_fix
        self._seg_first_kf: list[int] = [0]             # first keyframe of each segment
        self._anchor: tuple[float, gtsam.Pose2, np.ndarray] | None = None   # pending re-anchor (t, pose, sigmas)
        self._fixes: list[tuple[float, np.ndarray, np.ndarray]] = []        # candidate relocalization fixes
        self._suspect_since: float | None = None    # first of the current run of far fixes (see offer_fix)
        self._suspect_last = 0.0                    # ... and the latest
        self.update_times_s: list[float] = []
        self._link_last_t: OrderedDict[tuple[str, str], float] = OrderedDict()   # see bearing_min_interval_s
        self.stats: dict[str, int] = {k: 0 for k in (
            "bearings_in", "thinned", "robot_side", "ap_side", "dropped_unmatched", "dropped_rssi", "dropped_before_odom",
            "dropped_bad_value", "dropped_suspect", "gated", "factors", "buffered", "ap_initialised", "fixes_in",
            "fixes_untrusted", "reanchors", "reanchors_vetoed")}

    # ------------------------------------------------------------------ inputs
    def add_odometry(self, t: float, x: float, y: float, yaw: float) -> int | None:
        """Add an odometry pose (odom frame). Returns the new keyframe index if this sample became a keyframe."""
        if not all(np.isfinite(v) for v in (t, x, y, yaw)):
            self.stats["dropped_bad_value"] += 1
            return None
        if self._odom_t and t <= self._odom_t[-1]:
            return None
        pose = gtsam.Pose2(x, y, yaw)
        self._odom_dist.append(self._odom_dist[-1] + float(np.hypot(x - self._odom_pose[-1].x(),
                                                                    y - self._odom_pose[-1].y()))
                               if self._odom_pose else 0.0)
        self._odom_t.append(t)
        self._odom_pose.append(pose)
        new_kf = None
        if not self.kf_t:
            new_kf = self._add_keyframe(t, pose, first=True)
        elif self._anchor is not None and t >= self._anchor[0]:
            new_kf = self._add_keyframe(t, pose, anchor=self._anchor)
            self._anchor = None
        else:
            d = self._kf_odom[-1].between(pose)
            if (np.hypot(d.x(), d.y()) >= self.cfg.kf_dist_m or abs(d.theta()) >= self.cfg.kf_angle_rad
                    or t - self.kf_t[-1] >= self.cfg.kf_dt_s):
                new_kf = self._add_keyframe(t, pose)
        self._drain_pending()
        if new_kf is not None:
            self._update()
        return new_kf

    def add_bearing(self, b: BearingLike) -> None:
        """Queue a bearing; it is used once odometry covers its time stamp."""
        self.stats["bearings_in"] += 1
        if not (np.isfinite(b.t) and np.isfinite(b.aoa_rad)):
            self.stats["dropped_bad_value"] += 1
            return
        if self._odom_t and b.t < self._odom_t[0]:
            self.stats["dropped_before_odom"] += 1
            return
        if self.cfg.bearing_min_interval_s > 0:
            link = (b.rx_id, b.txmac.lower())
            last = self._link_last_t.get(link)
            # (1 ns slack: a stream at exactly 1/interval keeps every sample despite float rounding)
            if last is not None and 0.0 <= b.t - last < self.cfg.bearing_min_interval_s - 1e-9:
                self.stats["thinned"] += 1
                return
            self._link_last_t[link] = float(b.t)
            self._link_last_t.move_to_end(link)
            if len(self._link_last_t) > _MAX_LINKS:
                self._link_last_t.popitem(last=False)
        self._seq += 1
        bisect.insort(self._pending, (float(b.t), self._seq, b), key=lambda e: (e[0], e[1]))
        if self._odom_t and b.t <= self._odom_t[-1]:
            self._drain_pending()

    def flush(self, n_updates: int = 3) -> None:
        """Use every queued bearing that odometry covers and run a few more iSAM2 iterations.

        The extra iterations relinearise every variable (a Gauss-Newton step on the whole graph, ~0.2 s at 2,000
        keyframes): the final map does not keep the approximation of the incremental ``relinearize_threshold``.
        """
        self._drain_pending()
        self._update()
        for _ in range(max(0, n_updates - 1)):
            self.isam.update(gtsam.NonlinearFactorGraph(), gtsam.Values(), force_relinearize=True)
        self._refresh_estimates()

    def offer_fix(self, t: float, xy_m: np.ndarray, cov_xy: np.ndarray, status: str | None = None) -> bool:
        """A global position fix (e.g. the kidnapped localizer's ``initialpose``). Returns True if it re-anchored.

        Only trustworthy fixes are considered (the others count in ``stats["fixes_untrusted"]``): the source's
        ``status`` must be ``tracking`` when given, the jump from the SLAM pose must exceed ``reanchor_jump_sigmas``
        times the fix's own sigma (largest axis of ``cov_xy``), and the fix must not lie within
        ``reanchor_min_ap_dist_m`` of an AP (mapped estimate or known position): bearings to an AP the robot is next
        to constrain almost nothing, and AoA fixes there collapse onto the AP. Fixes that agree with the SLAM pose are
        ignored. From the first fix that jumps away until a re-anchor or an agreeing fix (at most ``5·hold + 5`` s),
        bearings are held back: they may belong to kidnapped poses. If no re-anchor follows they are used as usual;
        if one does, those before the new segment are dropped (``stats["dropped_suspect"]``). When fixes stay more
        than ``reanchor_jump_m`` away for
        ``reanchor_hold_s`` and agree among themselves (after a rigid fit to the odometry, within
        ``reanchor_max_spread_m``), the robot was moved without its odometry seeing it: the next keyframe starts a new
        segment with a prior at the fitted pose (yaw from the fit; unconstrained when the robot barely moved) and no
        odometry factor across the jump. AP estimates are kept.
        """
        self.stats["fixes_in"] += 1
        xy = np.asarray(xy_m, float).reshape(2)
        if not (np.isfinite(t) and np.all(np.isfinite(xy))) or not self._odom_t or t < self._odom_t[0]:
            self.stats["dropped_bad_value"] += 1
            return False
        if self._anchor is not None or (self.segment_starts_s and t <= self.segment_starts_s[-1]
                                        + self.cfg.reanchor_hold_s):
            return False
        slam_xy = self.map_to_odom().compose(self._odom_at(t))
        jump = float(np.hypot(xy[0] - slam_xy.x(), xy[1] - slam_xy.y()))
        if jump < self.cfg.reanchor_jump_m:
            self._fixes.clear()
            self._suspect_since = None
            return False
        if self._suspect_since is None:         # possibly kidnapped: hold off bearings until this is resolved
            self._suspect_since = float(t)
        self._suspect_last = float(t)
        cov = np.asarray(cov_xy, float).reshape(2, 2)
        sigma = float(np.sqrt(max(np.max(np.linalg.eigvalsh(0.5 * (cov + cov.T))), 0.0))) if np.all(
            np.isfinite(cov)) else np.inf
        if (status is not None and status != "tracking") or jump <= self.cfg.reanchor_jump_sigmas * sigma \
                or self._near_ap(xy):
            self.stats["fixes_untrusted"] += 1
            return False
        self._fixes.append((float(t), xy, np.asarray(cov_xy, float).reshape(2, 2)))
        self._fixes = [f for f in self._fixes if f[0] >= t - 3.0 * self.cfg.reanchor_hold_s]
        if t - self._fixes[0][0] < self.cfg.reanchor_hold_s:
            return False
        odo = np.array([[p.x(), p.y()] for p in (self._odom_at(f[0]) for f in self._fixes)])
        fx = np.array([f[1] for f in self._fixes])
        rot, shift, spread = _rigid_fit_2d(odo, fx)
        if spread > self.cfg.reanchor_max_spread_m:
            self._fixes = self._fixes[len(self._fixes) // 2:]     # not consistent yet: keep the newer half
            return False
        if self.cfg.reanchor_check_bearings and self._held_bearings_favour_map(
                gtsam.Pose2(float(shift[0]), float(shift[1]), rot)):
            # the robot's own bearings still agree with the map, not with the fixes: a wrong fix source (e.g. a
            # reflection on one of its links for a few seconds), not a kidnap
            self.stats["reanchors_vetoed"] += 1
            self._fixes.clear()
            self._suspect_since = None
            return False
        moved = float(np.max(np.hypot(*(odo - odo.mean(0)).T))) if len(odo) > 1 else 0.0
        s_xy = max(float(np.sqrt(max(np.trace(self._fixes[-1][2]) / 2, 0.0))), spread, 0.3)
        s_yaw = float(min(np.pi, np.arctan2(2.0 * s_xy, moved))) if moved > 0 else float(np.pi)
        # the map->odom transform of the new segment; the next keyframe is anchored at it
        self._anchor = (self._odom_t[-1], gtsam.Pose2(float(shift[0]), float(shift[1]), rot),
                        np.array([s_xy, s_xy, s_yaw]))
        # held bearings from the first far fix up to the new segment's start would attach to kidnapped poses
        keep = [e for e in self._pending if not self._suspect_since <= e[0] < self._anchor[0]]
        self.stats["dropped_suspect"] += len(self._pending) - len(keep)
        self._pending = keep
        self._fixes.clear()
        self._suspect_since = None
        self.stats["reanchors"] += 1
        return True

    def _held_bearings_favour_map(self, fix_map_to_odom: gtsam.Pose2) -> bool:
        """Do the AP-side bearings held since the first far fix fit the current map pose better than the pose the
        fixes imply (``fix_map_to_odom`` ∘ odometry), by ``_VETO_MARGIN`` per bearing? Robust (Cauchy) cost of their
        residuals against the initialised APs; AP-side bearings locate the robot without its heading, which the
        fixes barely determine. Needs ``_VETO_MIN_BEARINGS`` bearings, else False (no evidence either way)."""
        assert self._suspect_since is not None
        cur = self.map_to_odom()
        costs = np.zeros(2)
        n = 0
        for t, _, b in self._pending:
            if t < self._suspect_since or t > self._odom_t[-1]:
                continue
            cls = self._classify(b)
            if cls is None or cls[1] or not cls[0].initialised:
                continue
            ap = cls[0]
            apx = ap.xy
            assert apx is not None
            odom = self._odom_at(t)
            sigma = max(self.cfg.bearing_sigma_min_rad, float(b.sigma_aoa_rad) if np.isfinite(
                getattr(b, "sigma_aoa_rad", np.nan)) else np.deg2rad(10.0))
            o = _Obs(False, 0, gtsam.Pose2(), float(wrap_angle(b.aoa_rad)), sigma, ap.spec.array_linear)
            for i, m2o in enumerate((cur, fix_map_to_odom)):
                p = m2o.compose(odom).compose(self.cfg.robot_mount.pose2())
                pred = float(wrap_angle(np.arctan2(p.y() - apx[1], p.x() - apx[0]) - ap.yaw))
                r = float(wrap_angle(self._pick_twin(o, pred) - pred)) / (self.cfg.robust_k * sigma)
                costs[i] += np.log1p(r * r)
            n += 1
        return n >= _VETO_MIN_BEARINGS and bool(costs[1] - costs[0] > _VETO_MARGIN * n)

    def _near_ap(self, xy: np.ndarray) -> bool:
        """Is ``xy`` within ``reanchor_min_ap_dist_m`` of an AP (its SLAM estimate, or its APS position)?"""
        for s in self.aps:
            for p in (s.xy if s.initialised else None, s.spec.xy_m):
                if p is not None and np.hypot(*(np.asarray(p, float)[:2] - xy)) < self.cfg.reanchor_min_ap_dist_m:
                    return True
        return False

    def segments(self) -> list[tuple[float, float]]:
        """(first, last) keyframe time of each segment (a new segment starts at every re-anchor)."""
        if not self.kf_t:
            return []
        firsts = self._seg_first_kf
        lasts = [f - 1 for f in firsts[1:]] + [len(self.kf_t) - 1]
        return [(self.kf_t[a], self.kf_t[b]) for a, b in zip(firsts, lasts)]

    # ------------------------------------------------------------------ outputs
    def keyframes(self) -> tuple[np.ndarray, np.ndarray]:
        """Keyframe times (s) and optimised poses (K, 3) as x, y, yaw in the map frame."""
        self._refresh_estimates()
        poses = np.array([[p.x(), p.y(), p.theta()] for p in self._kf_est]).reshape(-1, 3)
        return np.asarray(self.kf_t), poses

    def corrected_odometry(self) -> tuple[np.ndarray, np.ndarray]:
        """Every odometry sample corrected by the map->odom transform interpolated between its bracketing keyframes."""
        self._refresh_estimates()
        corr = [e.compose(o.inverse()) for e, o in zip(self._kf_est, self._kf_odom)]
        kt = np.asarray(self.kf_t)
        out = np.empty((len(self._odom_t), 3))
        for i, (t, o) in enumerate(zip(self._odom_t, self._odom_pose)):
            k = min(max(bisect.bisect_right(self.kf_t, t) - 1, 0), len(corr) - 1)
            c = corr[k]
            if k + 1 < len(corr) and kt[k + 1] > kt[k]:
                s = (t - kt[k]) / (kt[k + 1] - kt[k])
                c = c.compose(gtsam.Pose2.Expmap(s * gtsam.Pose2.Logmap(c.between(corr[k + 1]))))
            p = c.compose(o)
            out[i] = (p.x(), p.y(), p.theta())
        return np.asarray(self._odom_t), out

    def map_to_odom(self) -> gtsam.Pose2:
        """The correction T_map_odom = est(last keyframe) · odom(last keyframe)⁻¹."""
        if not self.kf_t:
            return gtsam.Pose2()
        est = self.isam.calculateEstimatePose2(X(len(self.kf_t) - 1)) if self.isam.valueExists(
            X(len(self.kf_t) - 1)) else self._kf_est[-1]
        return est.compose(self._kf_odom[-1].inverse())

    def current_pose(self) -> tuple[float, gtsam.Pose2, np.ndarray]:
        """(t, corrected pose of the latest odometry sample, 3x3 covariance (x, y, yaw) of the latest keyframe in
        the map frame, as ROS poses with covariance carry it; GTSAM's marginal is in the body frame)."""
        if not self._odom_t:
            raise ParameterError("no odometry yet")
        pose = self.map_to_odom().compose(self._odom_pose[-1])
        return self._odom_t[-1], pose, _world_pose_cov(pose.theta(), self._rob_cov)

    def heading_bias_rad_per_m(self) -> float:
        """The estimated odometry heading bias (0 when not estimated)."""
        return self._bias

    def ap_estimates(self) -> dict[str, tuple[np.ndarray, float, np.ndarray]]:
        """Initialised APs: id -> (xy_m, yaw_rad, 3x3 covariance of x, y, yaw in the map frame)."""
        out = {}
        for s in self.aps:
            if s.initialised and self.isam.valueExists(A(s.index)):
                p = self.isam.calculateEstimatePose2(A(s.index))
                cov = _world_pose_cov(p.theta(), np.asarray(self.isam.marginalCovariance(A(s.index))))
                out[s.spec.id] = (np.array([p.x(), p.y()]), float(p.theta()), cov)
        return out

    def keyframe_position_covariances(self, ks: list[int]) -> np.ndarray:
        """(len(ks), 2, 2) marginal covariances (m²) of keyframes ``ks``' positions, in the map frame.

        (GTSAM's Pose2 marginals are in the body-frame tangent: the xy block is rotated by the estimated yaw.)"""
        self._refresh_estimates()
        return np.array([_world_xy_cov(self._kf_est[k].theta(), np.asarray(self.isam.marginalCovariance(X(k))))
                         for k in ks]).reshape(-1, 2, 2)

    def ap_position_covariance(self, ap_id: str) -> np.ndarray:
        """2x2 marginal covariance (m², map frame) of an initialised AP's position."""
        s = next((s for s in self.aps if s.spec.id == ap_id), None)
        if s is None or not s.initialised:
            raise ParameterError(f"AP {ap_id!r} is not in the map")
        p = self.isam.calculateEstimatePose2(A(s.index))
        return _world_xy_cov(p.theta(), np.asarray(self.isam.marginalCovariance(A(s.index))))

    # ------------------------------------------------------------------ internals
    def _add_keyframe(self, t: float, odom: gtsam.Pose2, first: bool = False,
                      anchor: tuple[float, gtsam.Pose2, np.ndarray] | None = None) -> int:
        k = len(self.kf_t)
        if anchor is not None:      # a new segment: prior at the relocalized pose, no odometry across the jump
            est = anchor[1].compose(odom)
            self._graph.add(gtsam.PriorFactorPose2(X(k), est, gtsam.noiseModel.Diagonal.Sigmas(anchor[2])))
            self._seg_first_kf.append(k)
            self.segment_starts_s.append(float(t))
        elif first:
            est = odom
            self._graph.add(gtsam.PriorFactorPose2(X(0), odom, gtsam.noiseModel.Diagonal.Sigmas(np.array(
                [self.cfg.origin_sigma_xy_m, self.cfg.origin_sigma_xy_m, self.cfg.origin_sigma_yaw_rad]))))
            if self.cfg.estimate_heading_bias:
                self._values.insert(BIAS, np.zeros(1))
                self._graph.add(gtsam.PriorFactorVector(BIAS, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(
                    1, self.cfg.heading_bias_prior_rad_per_m)))
        else:
            d = self._kf_odom[-1].between(odom)
            dist = float(np.hypot(d.x(), d.y()))
            s_xy = max(self.cfg.odom_sigma_min_xy_m, self.cfg.odom_sigma_xy_per_m * dist)
            s_yaw = max(self.cfg.odom_sigma_min_yaw_rad,
                        self.cfg.odom_sigma_yaw_per_rad * abs(d.theta()) + self.cfg.odom_sigma_yaw_per_m * dist)
            noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([s_xy, s_xy, s_yaw]))
            if self.cfg.estimate_heading_bias:
                d_corr = gtsam.Pose2(d.x(), d.y(), d.theta() - self._bias * dist)
                est = self._kf_est[-1].compose(d_corr)
                if self.cfg.heading_bias_factor == "native":
                    for f in _odometry_factors(X(k - 1), X(k), BIAS, d, s_xy, s_yaw, self._kf_est[-1], est,
                                               self._bias):
                        self._graph.add(f)
                else:
                    self._graph.add(gtsam.CustomFactor(noise, [X(k - 1), X(k), BIAS], _BiasedOdometry(d)))
            else:
                self._graph.add(gtsam.BetweenFactorPose2(X(k - 1), X(k), d, noise))
                est = self._kf_est[-1].compose(d)
        self._values.insert(X(k), est)
        self.kf_t.append(t)
        self._kf_odom.append(odom)
        self._kf_est.append(est)
        return k

    def _odom_at(self, t: float) -> gtsam.Pose2:
        i = bisect.bisect_left(self._odom_t, t)
        if i <= 0:
            return self._odom_pose[0]
        if i >= len(self._odom_t):
            return self._odom_pose[-1]
        t0, t1 = self._odom_t[i - 1], self._odom_t[i]
        p0, p1 = self._odom_pose[i - 1], self._odom_pose[i]
        s = (t - t0) / (t1 - t0)
        return p0.compose(gtsam.Pose2.Expmap(s * gtsam.Pose2.Logmap(p0.between(p1))))

    def _dist_at(self, t: float) -> float:
        return float(np.interp(t, self._odom_t, self._odom_dist))

    def _kappa(self, link: tuple[str, str, bool], dist_m: float) -> float:
        """Correlation inflation of a link's new bearing at path length ``dist_m`` (1 = independent)."""
        length = self.cfg.bearing_corr_length_m
        last = self._link_last_dist.get(link)
        self._link_last_dist[link] = dist_m
        if length <= 0 or last is None:
            return 1.0
        rho = float(np.exp(-max(dist_m - last, 0.0) / length))
        f = self.cfg.bearing_corr_frac
        return float(min((1.0 - f) + f * (1.0 + rho) / max(1.0 - rho, 1e-12), _MAX_KAPPA))

    def _drain_pending(self) -> None:
        if not self._odom_t:
            return
        t_last = self._odom_t[-1]
        hold = self.cfg.reanchor_hold_s
        if self._suspect_since is not None and (t_last - self._suspect_last > 2.0 * hold + 2.0
                                                or t_last - self._suspect_since > 5.0 * hold + 5.0):
            self._suspect_since = None          # no re-anchor came of it: use bearings again
        n = 0
        while n < len(self._pending) and self._pending[n][0] <= t_last:
            if self._suspect_since is not None and self._pending[n][0] >= self._suspect_since:
                break                   # held (time-ordered) until the suspicion is resolved either way
            self._use_bearing(self._pending[n][2])
            n += 1
        if n:
            del self._pending[:n]

    def _classify(self, b: BearingLike) -> tuple[_ApState, bool] | None:
        mac = str(b.txmac).lower()
        if str(b.rx_id) == self.robot_id and mac in self._ap_by_mac:
            return self._ap_by_mac[mac], True
        ap = self._ap_by_rx.get(str(b.rx_id))
        if ap is not None and (mac == self.robot_mac if self.robot_mac else mac not in self._ap_by_mac):
            return ap, False
        return None

    def _use_bearing(self, b: BearingLike) -> None:
        cls = self._classify(b)
        if cls is None:
            self.stats["dropped_unmatched"] += 1
            return
        ap, robot_side = cls
        rssi = getattr(b, "rssi_dbm", None)
        if rssi is not None and np.isfinite(rssi) and rssi < self.cfg.min_rssi_dbm:
            self.stats["dropped_rssi"] += 1
            return
        kt = self.kf_t
        i = bisect.bisect_left(kt, b.t)
        k = i if i < len(kt) and (i == 0 or kt[i] - b.t < b.t - kt[i - 1]) else max(i - 1, 0)
        k = self._same_segment(k, b.t)
        sig = float(b.sigma_aoa_rad) if np.isfinite(getattr(b, "sigma_aoa_rad", np.nan)) else np.deg2rad(10.0)
        dist = self._dist_at(b.t)
        odom_t = self._odom_at(b.t)

        def obs_at(rs: bool, angle: float, sigma: float) -> _Obs:
            kk = self._sensor_kf(ap, k, dist) if rs else k
            return self._make_obs(rs, kk, self._kf_odom[kk].between(odom_t), angle, sigma, ap)

        obs = [obs_at(robot_side, float(b.aoa_rad), sig)]
        obs[0].kappa = self._kappa((str(b.rx_id), str(b.txmac).lower(), False), dist)
        aod = getattr(b, "aod_rad", None)
        if aod is not None and np.isfinite(aod):
            s_aod = getattr(b, "sigma_aod_rad", None)
            s_aod = float(s_aod) if s_aod is not None and np.isfinite(s_aod) else sig
            obs.append(obs_at(not robot_side, float(aod), s_aod))
            obs[1].kappa = self._kappa((str(b.rx_id), str(b.txmac).lower(), True), dist)
        for o in obs:
            self.stats["robot_side" if o.robot_side else "ap_side"] += 1
            if ap.initialised:
                self._add_bearing_factor(ap, o, gate=ap.n_factors >= self.cfg.gate_after_factors)
            else:
                ap.buffer.append(o)
                ap.n_since_try += 1
                self.stats["buffered"] += 1
        # retry every init_every new bearings, but no more often than every 10 % of the buffer (bounded cost)
        if not ap.initialised and ap.n_since_try >= max(self.cfg.init_every, len(ap.buffer) // 10):
            ap.n_since_try = 0
            self._try_init(ap)

    def _sensor_kf(self, ap: _ApState, k: int, dist_m: float) -> int:
        """The keyframe a robot-side bearing of ``ap`` attaches to: with the bias state, the AP's latest sensor-pose
        keyframe while the robot is within ``sensor_pose_spacing_m`` of it (same segment), else ``k``."""
        spacing = self.cfg.sensor_pose_spacing_m
        if self.cfg.link_bias_sigma_rad <= 0 or spacing <= 0:
            return k
        anchor = ap.sensor_anchor
        if (anchor is not None and 0.0 <= dist_m - anchor[1] < spacing
                and self._same_segment(anchor[0], self.kf_t[k]) == anchor[0]):
            return anchor[0]
        ap.sensor_anchor = (k, self._dist_at(self.kf_t[k]))
        return k

    def _same_segment(self, k: int, t: float) -> int:
        """Keyframe ``k`` moved into the segment that contains time ``t`` (never attach across a re-anchor)."""
        for first in self._seg_first_kf[1:]:
            if t < self.kf_t[first] and k >= first:
                return first - 1
            if t >= self.kf_t[first] and k < first:
                k = first
        return k

    def _make_obs(self, robot_side: bool, k: int, delta: gtsam.Pose2, angle_rad: float, sigma_rad: float,
                  ap: _ApState) -> _Obs:
        sigma = max(self.cfg.bearing_sigma_min_rad, sigma_rad) * self.cfg.bearing_sigma_scale
        if robot_side:
            return _Obs(True, k, delta, float(wrap_angle(angle_rad)), sigma, self.cfg.robot_array_linear)
        return _Obs(False, k, delta, float(wrap_angle(angle_rad)), sigma, ap.spec.array_linear)

    def _kf_pose(self, k: int) -> gtsam.Pose2:
        return self._kf_est[k]

    def _measurement(self, ap: _ApState, o: _Obs) -> tuple[float, float, float]:
        """(measurement for the keyframe-anchored factor, innovation, prediction sigma), all radians.

        The bearing was taken at x(t) = kf ∘ delta; the factor sits on the keyframe. The measured ray is moved to the
        keyframe's antenna using the current range estimate (exact direction, error second-order in the range).
        """
        kf = self._kf_pose(o.kf)
        mount = self.cfg.robot_mount
        ant_t = kf.compose(o.delta).compose(mount.pose2())        # robot array pose at the bearing time (world)
        ant_k = kf.compose(mount.pose2())                         # ... at the keyframe
        apx = ap.xy
        assert apx is not None
        rng = max(float(np.hypot(apx[0] - ant_t.x(), apx[1] - ant_t.y())), 0.3)
        pos_var = 0.5 * (np.trace(ap.cov[:2, :2]) + np.trace(self._rob_cov[:2, :2]))
        if o.robot_side:
            c = ap.bias_rad if self.cfg.link_bias_sigma_rad > 0 else 0.0     # the link's bias, as estimated
            pred_t = float(wrap_angle(np.arctan2(apx[1] - ant_t.y(), apx[0] - ant_t.x()) - ant_t.theta() + c))
            meas_t = self._pick_twin(o, pred_t)
            ray = meas_t - c
            hit = ant_t.transformFrom(rng * np.array([np.cos(ray), np.sin(ray)]))   # point on the ray (world)
            loc = ant_k.transformTo(np.asarray(hit))
            meas = float(np.arctan2(loc[1], loc[0])) + c
            pred_var = pos_var / rng ** 2 + self._rob_cov[2, 2]
        else:
            pred_t = float(wrap_angle(np.arctan2(ant_t.y() - apx[1], ant_t.x() - apx[0]) - ap.yaw))
            meas_t = self._pick_twin(o, pred_t)
            ap_pose = gtsam.Pose2(apx[0], apx[1], ap.yaw)
            hit = ap_pose.transformFrom(rng * np.array([np.cos(meas_t), np.sin(meas_t)]))
            shift = np.asarray(ant_k.translation()) - np.asarray(ant_t.translation())
            loc = ap_pose.transformTo(np.asarray(hit) + shift)
            meas = float(np.arctan2(loc[1], loc[0]))
            pred_var = pos_var / rng ** 2 + ap.cov[2, 2]
        return meas, float(wrap_angle(meas_t - pred_t)), float(np.sqrt(pred_var))

    @staticmethod
    def _pick_twin(o: _Obs, pred_rad: float) -> float:
        if not o.linear:
            return o.local_rad
        twin = float(wrap_angle(np.pi - o.local_rad))
        return o.local_rad if abs(wrap_angle(o.local_rad - pred_rad)) <= abs(wrap_angle(twin - pred_rad)) else twin

    def _add_bearing_factor(self, ap: _ApState, o: _Obs, gate: bool) -> bool:
        meas, innov, pred_sigma = self._measurement(ap, o)
        if gate and abs(innov) > self.cfg.gate_k * np.hypot(o.sigma_rad, pred_sigma):
            self.stats["gated"] += 1
            return False
        robust = None if self.cfg.robust == "none" else self.cfg.robust
        # information divided by kappa; the kernel keeps its threshold at robust_k per-bearing sigmas
        root = float(np.sqrt(o.kappa))
        sigma = o.sigma_rad
        if self.cfg.link_bias_sigma_rad > 0:
            # the reported sigma includes the link's bias, which the bias state (robot side) or the AP yaw carries
            sigma = float(np.sqrt(max(sigma ** 2 - self.cfg.link_bias_sigma_rad ** 2, 0.25 * sigma ** 2)))
        sigma, robust_k = sigma * root, self.cfg.robust_k * o.sigma_rad / sigma
        if o.robot_side and self.cfg.link_bias_sigma_rad > 0:
            f = bearing_factor(self._sensor_pose(ap, o.kf), A(ap.index), meas, sigma,
                               observer_mount=self.cfg.robot_mount, robust=robust, robust_k=robust_k)
        elif o.robot_side:
            f = bearing_factor(X(o.kf), A(ap.index), meas, sigma, observer_mount=self.cfg.robot_mount,
                               robust=robust, robust_k=robust_k)
        else:
            f = bearing_factor(A(ap.index), X(o.kf), meas, sigma, target_lever_arm_m=self.cfg.robot_mount.lever_arm_m,
                               robust=robust, robust_k=robust_k)
        self._graph.add(f)
        ap.n_factors += 1
        self.stats["factors"] += 1
        return True

    def _sensor_pose(self, ap: _ApState, k: int) -> int:
        """The key of keyframe ``k``'s sensor pose for ``ap``'s robot-side bearings (created on first use)."""
        kv = V(ap.index * _V_STRIDE + k)
        if k in ap.sensor_kfs:
            return kv
        dist = self._dist_at(self.kf_t[k])
        if ap.bias_key is None or abs(dist - ap.sensor_dist_m) > _PASS_GAP_M:
            # a new pass: a new bias state, equal to the previous pass's (up to the random walk)
            kd = D(ap.index * _V_STRIDE + k)
            self._values.insert(kd, np.array([ap.bias_rad]))
            if ap.bias_key is None:
                self._graph.add(gtsam.PriorFactorVector(kd, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(
                    1, self.cfg.link_bias_sigma_rad)))
            else:
                walk = self.cfg.link_bias_walk_rad_per_sqrt_m ** 2 * abs(dist - ap.bias_dist_m)
                self._graph.add(gtsam.BetweenFactorVector(ap.bias_key, kd, np.zeros(1), gtsam.noiseModel.Isotropic.Sigma(
                    1, float(np.sqrt(walk + _BIAS_CHAIN_FLOOR_RAD ** 2)))))
            ap.bias_key, ap.bias_dist_m = kd, dist
        v_lin, factors = _sensor_pose_factors(X(k), kv, ap.bias_key, self._kf_pose(k), ap.bias_rad)
        self._values.insert(kv, v_lin)
        for f in factors:
            self._graph.add(f)
        ap.sensor_kfs.add(k)
        ap.sensor_dist_m = dist
        return kv

    def _try_init(self, ap: _ApState) -> None:
        step = max(1, len(ap.buffer) // self.cfg.init_max_obs)      # bounded cost: an even subsample
        rob = [o for o in ap.buffer[::step] if o.robot_side]
        aps = [o for o in ap.buffer[::step] if not o.robot_side]
        if len(ap.buffer) < self.cfg.init_min_bearings and not (self.cfg.use_ap_priors and ap.spec.xy_m is not None):
            return
        if len(rob) < self.cfg.init_min_robot_side and not (self.cfg.use_ap_priors and ap.spec.xy_m is not None):
            return

        self._refresh_estimates()
        mount = self.cfg.robot_mount.pose2()

        def pose_t(o: _Obs) -> gtsam.Pose2:          # robot array pose at the bearing time
            return self._kf_pose(o.kf).compose(o.delta).compose(mount)

        if self.cfg.use_ap_priors and ap.spec.xy_m is not None:
            xy = np.asarray(ap.spec.xy_m, float)
            sigma_xy = self.cfg.ap_prior_sigma_xy_m
            yaw = ap.spec.yaw_rad
            if yaw is None:
                if len(aps) < 3:
                    return
                from .apinit import _best_yaw
                pr = np.array([[pose_t(o).x(), pose_t(o).y()] for o in aps])
                d = pr - xy[None, :]
                yaw = _best_yaw(np.arctan2(d[:, 1], d[:, 0]), np.array([o.local_rad for o in aps]),
                                np.array([o.sigma_rad for o in aps]), ap.spec.array_linear)
        else:
            rp = [pose_t(o) for o in rob]
            res = init_ap_pose(
                np.array([[p.x(), p.y()] for p in rp]).reshape(-1, 2),
                np.array([p.theta() + o.local_rad for p, o in zip(rp, rob)]),
                np.array([o.sigma_rad for o in rob]),
                np.array([[pose_t(o).x(), pose_t(o).y()] for o in aps]).reshape(-1, 2),
                np.array([o.local_rad for o in aps]), np.array([o.sigma_rad for o in aps]),
                ap.spec.array_linear)
            # the fit counts its bearings as independent: correlated ones carry 1/kappa of the information each
            n_eff = float(sum(1.0 / o.kappa for o in ap.buffer))
            infl = float(np.sqrt(max(1.0, (len(rob) + len(aps)) / max(n_eff, 1e-9))))
            if res is not None:
                res = dataclasses.replace(res, sigma_xy_m=res.sigma_xy_m * infl)
            if (res is None or res.sigma_xy_m > self.cfg.init_max_sigma_m
                    or res.parallax_rad < self.cfg.init_min_parallax_rad
                    or res.n_inliers < self.cfg.init_min_inlier_frac * res.n_total):
                return
            if self.cfg.init_max_region_m > 0:
                sub = rob[::max(1, len(rob) // 48)]
                n_eff_rob = float(sum(1.0 / o.kappa for o in ap.buffer if o.robot_side))
                sp = [pose_t(o) for o in sub]
                radius = ray_region_radius_m(res.xy_m, np.array([[p.x(), p.y()] for p in sp]).reshape(-1, 2),
                                             np.array([p.theta() + o.local_rad for p, o in zip(sp, sub)]),
                                             np.array([o.sigma_rad for o in sub]), min(1.0, n_eff_rob / max(len(sub), 1)))
                if radius > self.cfg.init_max_region_m:
                    return
            xy, yaw, sigma_xy = res.xy_m, res.yaw_rad, res.sigma_xy_m
        ap.xy = np.asarray(xy, float)
        ap.yaw = float(yaw)
        ap.cov = np.diag([sigma_xy ** 2, sigma_xy ** 2, np.deg2rad(10.0) ** 2])
        self._values.insert(A(ap.index), gtsam.Pose2(ap.xy[0], ap.xy[1], ap.yaw))
        if self.cfg.use_ap_priors and ap.spec.xy_m is not None:
            s_yaw = self.cfg.ap_prior_sigma_yaw_rad if ap.spec.yaw_rad is not None else self.cfg.ap_weak_prior_sigma_yaw_rad
            sig = np.array([self.cfg.ap_prior_sigma_xy_m, self.cfg.ap_prior_sigma_xy_m, s_yaw])
        else:
            sig = np.array([self.cfg.ap_weak_prior_sigma_xy_m, self.cfg.ap_weak_prior_sigma_xy_m,
                            self.cfg.ap_weak_prior_sigma_yaw_rad])
        self._graph.add(weak_pose_prior(A(ap.index), gtsam.Pose2(ap.xy[0], ap.xy[1], ap.yaw), sig[0], sig[2]))
        ap.initialised = True
        self.stats["ap_initialised"] += 1
        for o in ap.buffer:
            self._add_bearing_factor(ap, o, gate=True)
        ap.buffer.clear()
        self._needs_extra = True

    def _update(self) -> None:
        t0 = time.perf_counter()
        self.isam.update(self._graph, self._values)
        if getattr(self, "_needs_extra", False):
            for _ in range(self.cfg.extra_updates_on_init):
                self.isam.update()
            self._needs_extra = False
        self.update_times_s.append(time.perf_counter() - t0)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        k = len(self.kf_t) - 1
        self._kf_est[k] = self.isam.calculateEstimatePose2(X(k))
        if self.cfg.estimate_heading_bias:
            self._bias = float(self.isam.calculateEstimateVector(BIAS)[0])
        for s in self.aps:
            if s.initialised:
                p = self.isam.calculateEstimatePose2(A(s.index))
                s.xy, s.yaw = np.array([p.x(), p.y()]), float(p.theta())
                if s.bias_key is not None:
                    s.bias_rad = float(self.isam.calculateEstimateVector(s.bias_key)[0])
        if k % self.cfg.cov_refresh_keyframes == 0:
            self._rob_cov = np.asarray(self.isam.marginalCovariance(X(k)))
            for s in self.aps:
                if s.initialised:
                    s.cov = np.asarray(self.isam.marginalCovariance(A(s.index)))
        self._estimate_stale = True

    def _refresh_estimates(self) -> None:
        if not getattr(self, "_estimate_stale", False) or not self.kf_t:
            return
        est = self.isam.calculateEstimate()
        for k in range(len(self.kf_t)):
            if est.exists(X(k)):
                self._kf_est[k] = est.atPose2(X(k))
        self._estimate_stale = False
