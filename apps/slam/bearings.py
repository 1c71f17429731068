"""Bearings in the SLAM back end: which AP a bearing belongs to and on which side, how many of a link's bearings are
kept and how much each counts, and the measurement a keyframe-anchored bearing factor gets.

The back end (:mod:`wiros_slam.backend`) holds one :class:`ApState` per AP and turns every bearing it uses into one
or two :class:`Obs` (AoA, and AoD when given); :func:`keyframe_measurement` and :func:`factor_sigma` give the factor's
measurement and weight.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Protocol

import gtsam
import numpy as np

from wiros.convention import wrap_angle
from wiros.errors import ParameterError
from wiros.factors import resolve_mirror
from wiros.factors.noise import correlated_count

from .config import ApSpec, SlamConfig

_MAX_LINKS = 4096                      # links remembered for bearing_min_interval_s (least recently heard evicted)


class BearingLike(Protocol):
    """What the back end reads from a bearing (``wiros.bearing.types.Bearing`` fits)."""

    t: float
    rx_id: str
    txmac: str
    rssi_dbm: float
    aoa_rad: float
    sigma_aoa_rad: float


@dataclass
class Obs:
    """One bearing, attached to keyframe ``kf`` with the odometry increment ``delta`` from it to the bearing time."""

    robot_side: bool
    kf: int
    delta: gtsam.Pose2
    local_rad: float        # AoA in the receiving array's frame (robot array or AP array)
    sigma_rad: float
    linear: bool
    kappa: float = 1.0      # correlation inflation of the information (see SlamConfig.bearing_corr_length_m)


@dataclass
class ApState:
    """What the back end knows of one AP: its spec, its graph index ``a<index>``, the bearings buffered until it is
    initialised, and its latest estimate (position, yaw, 3x3 marginal in GTSAM's tangent) and link-bias states."""

    spec: ApSpec
    index: int
    initialised: bool = False
    buffer: list[Obs] = field(default_factory=list)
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


class LinkTable:
    """Which AP a bearing belongs to: robot-side (received by the robot ``robot_id`` from an AP's MAC) or AP-side
    (received by an AP's ``rx_id`` from the robot's MAC, or from any MAC that is not an AP's when it is unknown)."""

    def __init__(self, aps: list[ApState], robot_id: str, robot_mac: str | None) -> None:
        self.robot_id, self.robot_mac = robot_id, robot_mac
        self._ap_by_mac = {s.spec.mac.lower(): s for s in aps}
        self._ap_by_rx = {s.spec.rx_id: s for s in aps}
        if len(self._ap_by_mac) != len(aps) or len(self._ap_by_rx) != len(aps):
            raise ParameterError("AP MACs and rx_ids must be unique")

    def classify(self, b: BearingLike) -> tuple[ApState, bool] | None:
        """(the AP, robot_side) of bearing ``b``, or None when it belongs to no AP of the map."""
        mac = str(b.txmac).lower()
        if str(b.rx_id) == self.robot_id and mac in self._ap_by_mac:
            return self._ap_by_mac[mac], True
        ap = self._ap_by_rx.get(str(b.rx_id))
        if ap is not None and (mac == self.robot_mac if self.robot_mac else mac not in self._ap_by_mac):
            return ap, False
        return None


class LinkThinner:
    """At most one bearing per ``(rx_id, txmac)`` link per ``bearing_min_interval_s`` (0 keeps all). Remembers the
    ``_MAX_LINKS`` most recently heard links."""

    def __init__(self, cfg: SlamConfig) -> None:
        self.cfg = cfg
        self._last_t: OrderedDict[tuple[str, str], float] = OrderedDict()

    def admit(self, b: BearingLike) -> bool:
        """Keep bearing ``b``? (False: its link had a kept bearing less than the interval before.)"""
        if not self.cfg.bearing_min_interval_s > 0:
            return True
        link = (b.rx_id, b.txmac.lower())
        last = self._last_t.get(link)
        # (1 ns slack: a stream at exactly 1/interval keeps every sample despite float rounding)
        if last is not None and 0.0 <= b.t - last < self.cfg.bearing_min_interval_s - 1e-9:
            return False
        self._last_t[link] = float(b.t)
        self._last_t.move_to_end(link)
        if len(self._last_t) > _MAX_LINKS:
            self._last_t.popitem(last=False)
        return True


class LinkCorrelation:
    """How much a link's new bearing counts (``bearing_corr_length_m`` L, ``bearing_corr_frac`` f): its errors
    persist over metres of travel, so a bearing ``d`` metres after the link's previous one counts as 1/κ of an
    independent one, ``κ = (1 − f) + f·(1 + ρ)/(1 − ρ)``, ``ρ = exp(−d / L)``."""

    def __init__(self, cfg: SlamConfig) -> None:
        self.cfg = cfg
        self._last_dist_m: dict[tuple[str, str, bool], float] = {}

    def kappa(self, link: tuple[str, str, bool], dist_m: float) -> float:
        """Correlation inflation of a link's new bearing at path length ``dist_m`` (1 = independent)."""
        last = self._last_dist_m.get(link)
        self._last_dist_m[link] = dist_m
        if last is None:
            return 1.0
        return correlated_count(dist_m - last, self.cfg.bearing_corr_length_m, self.cfg.bearing_corr_frac)


def make_obs(cfg: SlamConfig, robot_side: bool, k: int, delta: gtsam.Pose2, angle_rad: float, sigma_rad: float,
             ap: ApState) -> Obs:
    """The observation of a bearing ``angle_rad`` at keyframe ``k`` (+ ``delta``): its sigma floored at
    ``bearing_sigma_min_rad`` and scaled by ``bearing_sigma_scale``; the receiving array's linearity."""
    sigma = max(cfg.bearing_sigma_min_rad, sigma_rad) * cfg.bearing_sigma_scale
    if robot_side:
        return Obs(True, k, delta, float(wrap_angle(angle_rad)), sigma, cfg.robot_array_linear)
    return Obs(False, k, delta, float(wrap_angle(angle_rad)), sigma, ap.spec.array_linear)


def pick_twin(local_rad: float, linear: bool, predicted_rad: float) -> float:
    """The measured local bearing, or for a linear array its mirror twin when that is nearer the prediction."""
    return resolve_mirror(local_rad, predicted_rad) if linear else local_rad


def keyframe_measurement(cfg: SlamConfig, ap: ApState, o: Obs, kf: gtsam.Pose2, robot_cov: np.ndarray
                         ) -> tuple[float, float, float]:
    """(measurement for the keyframe-anchored factor, innovation, prediction sigma), all radians.

    The bearing was taken at x(t) = kf ∘ delta; the factor sits on the keyframe ``kf`` (its current estimate;
    ``robot_cov`` its marginal). The measured ray is moved to the keyframe's antenna using the current range estimate
    (exact direction, error second-order in the range).
    """
    mount = cfg.robot_mount
    ant_t = kf.compose(o.delta).compose(mount.pose2())        # robot array pose at the bearing time (world)
    ant_k = kf.compose(mount.pose2())                         # ... at the keyframe
    apx = ap.xy
    assert apx is not None
    rng = max(float(np.hypot(apx[0] - ant_t.x(), apx[1] - ant_t.y())), 0.3)
    pos_var = 0.5 * (np.trace(ap.cov[:2, :2]) + np.trace(robot_cov[:2, :2]))
    if o.robot_side:
        c = ap.bias_rad if cfg.link_bias_sigma_rad > 0 else 0.0     # the link's bias, as estimated
        pred_t = float(wrap_angle(np.arctan2(apx[1] - ant_t.y(), apx[0] - ant_t.x()) - ant_t.theta() + c))
        meas_t = pick_twin(o.local_rad, o.linear, pred_t)
        ray = meas_t - c
        hit = ant_t.transformFrom(rng * np.array([np.cos(ray), np.sin(ray)]))   # point on the ray (world)
        loc = ant_k.transformTo(np.asarray(hit))
        meas = float(np.arctan2(loc[1], loc[0])) + c
        pred_var = pos_var / rng ** 2 + robot_cov[2, 2]
    else:
        pred_t = float(wrap_angle(np.arctan2(ant_t.y() - apx[1], ant_t.x() - apx[0]) - ap.yaw))
        meas_t = pick_twin(o.local_rad, o.linear, pred_t)
        ap_pose = gtsam.Pose2(apx[0], apx[1], ap.yaw)
        hit = ap_pose.transformFrom(rng * np.array([np.cos(meas_t), np.sin(meas_t)]))
        shift = np.asarray(ant_k.translation()) - np.asarray(ant_t.translation())
        loc = ap_pose.transformTo(np.asarray(hit) + shift)
        meas = float(np.arctan2(loc[1], loc[0]))
        pred_var = pos_var / rng ** 2 + ap.cov[2, 2]
    return meas, float(wrap_angle(meas_t - pred_t)), float(np.sqrt(pred_var))


def factor_sigma(cfg: SlamConfig, o: Obs) -> tuple[float, float]:
    """(sigma (rad), robust kernel threshold (in units of that sigma)) of the bearing factor of ``o``.

    The information is divided by κ (``o.kappa``) while the kernel keeps its threshold at ``robust_k`` per-bearing
    sigmas; with ``link_bias_sigma_rad`` the reported sigma is taken without the link's bias, which the bias state
    (robot side) or the AP yaw carries.
    """
    root = float(np.sqrt(o.kappa))
    sigma = o.sigma_rad
    if cfg.link_bias_sigma_rad > 0:
        sigma = float(np.sqrt(max(sigma ** 2 - cfg.link_bias_sigma_rad ** 2, 0.25 * sigma ** 2)))
    return sigma * root, cfg.robust_k * o.sigma_rad / sigma
