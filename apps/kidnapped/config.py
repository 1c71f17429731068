"""Parameters of the kidnapped-robot localizer (documented with defaults in ``wiros/config/localizer.yaml``)."""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

from wiros.errors import ParameterError


@dataclass
class LocalizerConfig:
    # snapshot
    window_s: float = 3.0
    per_ap: str = "latest"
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

    def __post_init__(self) -> None:
        if self.per_ap not in ("latest", "all"):
            raise ParameterError(f"per_ap must be 'latest' or 'all', got {self.per_ap!r}")
        if self.robust not in ("cauchy", "huber", "none"):
            raise ParameterError(f"robust must be cauchy, huber or none, got {self.robust!r}")
        if self.motion not in ("random_walk", "constant_velocity"):
            raise ParameterError(f"motion must be random_walk or constant_velocity, got {self.motion!r}")
        if not 0.0 <= self.output_lag_s < self.lag_s:
            raise ParameterError(f"output_lag_s must be in [0, lag_s), got {self.output_lag_s!r}")
        if self.mirror not in ("none", "mixture"):
            raise ParameterError(f"mirror must be none or mixture, got {self.mirror!r}")
        for name in ("window_s", "robust_k", "track_robust_k", "keyframe_s", "lag_s", "walk_sigma_m_rts", "gate_sigmas"):
            if not getattr(self, name) > 0:
                raise ParameterError(f"{name} must be positive, got {getattr(self, name)!r}")
        if self.min_aps < 2 or self.max_per_ap < 1:
            raise ParameterError("min_aps must be >= 2 and max_per_ap >= 1")

    @classmethod
    def from_dict(cls, data: dict | None) -> "LocalizerConfig":
        data = dict(data or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ParameterError(f"unknown localizer parameters {unknown}; known: {sorted(known)}")
        return cls(**data)

    @classmethod
    def from_yaml(cls, path: str | Path | None = None) -> "LocalizerConfig":
        """Load ``path`` (default: the packaged wiros/config/localizer.yaml, section ``localizer``)."""
        import yaml

        if path is None:
            from wiros.resources import packaged_config

            path = packaged_config("localizer.yaml")
        data = yaml.safe_load(Path(path).read_text()) or {}
        return cls.from_dict(data.get("localizer", data))
