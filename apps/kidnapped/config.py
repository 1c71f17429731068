"""Parameters of the kidnapped-robot localizer (documented with defaults in ``wiros/config/localizer.yaml``)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from wiros.errors import ParameterError
from wiros.mapping import dataclass_from_mapping


@dataclass
class LocalizerConfig:
    # snapshot
    window_s: float = 3.0
    per_ap: str = "all"
    max_per_ap: int = 16
    min_aps: int = 2
    robust: str = "cauchy"
    robust_k: float = 1.5
    sigma_floor_deg: float = 1.0
    endfire_inflation: bool = True
    endfire_limit_deg: float = 70.0
    mirror: str = "none"
    region_margin_m: float = 3.0
    n_iter: int = 15
    speed_prior_m_s: float = 0.3
    per_ap_weight: str = "one"
    # track
    keyframe_s: float = 0.2
    lag_s: float = 3.0
    walk_sigma_m_rts: float = 0.3
    track_robust_k: float = 0.6
    gate_sigmas: float = 4.0
    lost_window_s: float = 3.0
    lost_inlier_fraction: float = 0.3
    lost_jump_m: float = 3.0
    output_lag_s: float = 1.0
    ap_yaw_sigma_deg: float = 10.0
    motion: str = "random_walk"
    accel_sigma_m_s2: float = 0.2
    adaptive_sigma: bool = False
    adaptive_window: int = 300
    track_cov_floor: str = "snapshot"
    track_per_ap: str = "latest"
    # track mode with wheel odometry (used when odometry is given; kidnapped.track "Odometry")
    track_odometry: str = "auto"
    odom_lag_s: float = 20.0
    odom_sigma_xy_per_m: float = 0.05
    odom_sigma_yaw_per_rad: float = 0.02
    odom_sigma_yaw_per_m: float = 0.005
    odom_sigma_min_xy_m: float = 0.005
    odom_sigma_min_yaw_rad: float = 0.002
    odom_robust_k: float = 1.5
    odom_heading_extent_m: float = 1.0
    bearing_corr_length_m: float = 3.3
    bearing_corr_frac: float = 0.5
    # per-link bias calibration (kidnapped.linkbias)
    link_bias: str = "calibrate"
    track_link_bias: str = "none"
    link_bias_prior_deg: float = 6.0
    link_bias_epoch_s: float = 1.0
    link_bias_update_s: float = 5.0
    link_bias_horizon_s: float = 300.0
    link_bias_corr_s: float = 6.0
    link_bias_min_epochs: int = 10

    def __post_init__(self) -> None:
        for name in ("per_ap", "track_per_ap"):
            if getattr(self, name) not in ("latest", "all"):
                raise ParameterError(f"{name} must be 'latest' or 'all', got {getattr(self, name)!r}")
        if self.robust not in ("cauchy", "huber", "none"):
            raise ParameterError(f"robust must be cauchy, huber or none, got {self.robust!r}")
        if self.motion not in ("random_walk", "constant_velocity"):
            raise ParameterError(f"motion must be random_walk or constant_velocity, got {self.motion!r}")
        if not 0.0 <= self.output_lag_s < self.lag_s:
            raise ParameterError(f"output_lag_s must be in [0, lag_s), got {self.output_lag_s!r}")
        if self.track_cov_floor not in ("snapshot", "none"):
            raise ParameterError(f"track_cov_floor must be snapshot or none, got {self.track_cov_floor!r}")
        if self.per_ap_weight not in ("each", "one"):
            raise ParameterError(f"per_ap_weight must be each or one, got {self.per_ap_weight!r}")
        for name in ("link_bias", "track_link_bias"):
            if getattr(self, name) not in ("none", "calibrate"):
                raise ParameterError(f"{name} must be none or calibrate, got {getattr(self, name)!r}")
        for name in ("link_bias_prior_deg", "link_bias_epoch_s", "link_bias_update_s", "link_bias_horizon_s",
                     "link_bias_corr_s"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.link_bias_min_epochs < 3:
            raise ParameterError(f"link_bias_min_epochs must be >= 3, got {self.link_bias_min_epochs!r}")
        if self.track_odometry not in ("auto", "none"):
            raise ParameterError(f"track_odometry must be auto or none, got {self.track_odometry!r}")
        for name in ("odom_lag_s", "odom_sigma_xy_per_m", "odom_sigma_min_xy_m", "odom_sigma_min_yaw_rad",
                     "odom_robust_k", "odom_heading_extent_m", "bearing_corr_length_m"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} must be positive, got {getattr(self, name)!r}")
        for name in ("odom_sigma_yaw_per_rad", "odom_sigma_yaw_per_m"):
            if not getattr(self, name) >= 0:
                raise ParameterError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if not 0.0 <= self.bearing_corr_frac <= 1.0:
            raise ParameterError(f"bearing_corr_frac must be in [0, 1], got {self.bearing_corr_frac!r}")
        if self.mirror not in ("none", "mixture"):
            raise ParameterError(f"mirror must be none or mixture, got {self.mirror!r}")
        for name in ("window_s", "robust_k", "track_robust_k", "keyframe_s", "lag_s", "walk_sigma_m_rts", "gate_sigmas"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.min_aps < 2 or self.max_per_ap < 1:
            raise ParameterError("min_aps must be >= 2 and max_per_ap >= 1")

    def track_snapshots(self) -> "LocalizerConfig":
        """The config of the snapshot fixes track mode uses (start, re-start, lost check, covariance floor):
        ``per_ap = track_per_ap``."""
        return replace(self, per_ap=self.track_per_ap)

    def for_mode(self, mode: str) -> "LocalizerConfig":
        """The config a ``mode`` ("snapshot" or "track") runs with: track mode calibrates link biases as
        ``track_link_bias`` says (``link_bias`` is snapshot mode's)."""
        return self if mode != "track" else replace(self, link_bias=self.track_link_bias)

    @classmethod
    def from_dict(cls, data: dict | None) -> "LocalizerConfig":
        return dataclass_from_mapping(cls, data, lambda unknown, known: ParameterError(
            f"unknown localizer parameters {sorted(unknown)}; known: {known}"))

    @classmethod
    def from_yaml(cls, path: str | Path | None = None) -> "LocalizerConfig":
        """Load ``path`` (default: the packaged wiros/config/localizer.yaml, section ``localizer``)."""
        from wiros.io import read_yaml

        if path is None:
            from wiros.resources import packaged_config

            path = packaged_config("localizer.yaml")
        data = read_yaml(path) or {}
        return cls.from_dict(data.get("localizer", data))
