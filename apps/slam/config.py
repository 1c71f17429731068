"""The SLAM back end's configuration: :class:`SlamConfig` (its tuning, validated), :class:`ApSpec` (an AP it may
meet) and loading SlamConfig (and the node's own parameters) from ``wiros/config/slam_node.yaml``-style YAML."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wiros.errors import InputFileError, ParameterError
from wiros.factors import CENTRED, ArrayMount
from wiros.io import read_yaml
from wiros.mapping import check_keys, field_names
from wiros.resources import config_path

DEFAULT_CONFIG = config_path("slam_node.yaml")


@dataclass
class SlamConfig:
    """Tuning of :class:`~wiros_slam.backend.SlamBackend`. Defaults suit a ground robot at ~0.5 m/s with ~7° median
    bearing error and the error structure of real WiROS bearings (per-link bias, errors correlated over metres of
    travel: the ``wiros_real`` model of :mod:`wiros.sim.bearing_errors`, bench/RESULTS.md "SLAM under real bearing
    errors")."""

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
    heading_bias_factor: str = "native"    # "native" (factors.odometry_factors) or "custom" (legacy, A/B)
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


def slam_config_from_dict(d: dict[str, Any]) -> SlamConfig:
    """``slam`` section -> SlamConfig; ``*_deg`` keys fill the matching ``*_rad`` field; unknown keys are errors."""
    fields = field_names(SlamConfig)
    degrees = {name[:-4] + "_deg" for name in fields if name.endswith("_rad")}
    d = d or {}
    check_keys(d, fields | degrees, lambda unknown, _: ParameterError(f"unknown slam parameter {unknown[0]!r}"))
    kw: dict[str, Any] = {}
    for key, value in d.items():
        name = key
        if key.endswith("_deg") and key[:-4] + "_rad" in fields:
            name, value = key[:-4] + "_rad", math.radians(float(value))
        if name == "robot_mount":
            value = value if isinstance(value, ArrayMount) else ArrayMount.from_dict(value)
        kw[name] = value
    return SlamConfig(**kw)


def load_config(path: str | Path | None = None) -> tuple[SlamConfig, dict[str, Any]]:
    """(SlamConfig, node section) from a YAML file (default: the packaged slam_node.yaml)."""
    path = Path(path) if path else DEFAULT_CONFIG
    doc = read_yaml(path) or {}
    if not isinstance(doc, dict):
        raise InputFileError(path, "expected a mapping with sections slam and node")
    try:
        return slam_config_from_dict(doc.get("slam") or {}), dict(doc.get("node") or {})
    except (ParameterError, TypeError) as exc:
        raise InputFileError(path, str(exc)) from None
