"""The typed results of a demo run's analysis (:func:`wiros.demo.analysis.analyse`): what the acceptance checks,
the plots, the console summary and ``report.html`` read. ``DemoAnalysis.summary`` is the flat mapping written to
``summary.json`` (its keys are read by tests and docs); everything else is for the report."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from wiros.demo.graph import GraphPlan
from wiros.demo.scenario import DemoConfig
from wiros.sim.engine import Simulator
from wiros.sim.scene import Scene


@dataclass(frozen=True)
class Track:
    """A robot track in simulated time: ``pose`` (N, 4) t_s, x_m, y_m, yaw_rad; ``error_m`` (N,) its position error
    against the ground truth at the same times (None for the truth itself)."""

    pose: np.ndarray
    error_m: np.ndarray | None = None

    @property
    def t_s(self) -> np.ndarray:
        return self.pose[:, 0]


@dataclass(frozen=True)
class ApEstimate:
    """An AP position from the SLAM markers; ``sigma_m``: 1-sigma (the marker's sphere scale is 2 sigma, >= 0.2)."""

    x_m: float
    y_m: float
    sigma_m: float
    error_m: float          # distance to the scene's AP


@dataclass(frozen=True)
class DeviceEstimate:
    """A transmitter placed by the IoT mapper: its marker text (a MAC), position, 2-sigma ellipse (N, 2) or None,
    and the scene device it is (None: not a scene device, e.g. an AP the robot hears)."""

    mac: str
    x_m: float
    y_m: float
    ellipse: np.ndarray | None
    device_id: str | None


@dataclass(frozen=True)
class ReceiverPackets:
    """One receiver's counters: its CSI node's last status, what the recorder got, its bearing node's status."""

    receiver: str           # scene radio id
    rx_id: str              # router address
    datagrams: int
    frames_published: int
    frames_recorded: int
    csi_drops: dict[str, int]
    bearing_in: int
    bearings_out: int
    bearing_drops: dict[str, int]
    bearings_recorded: int


class AcceptanceRow(NamedTuple):
    """One acceptance criterion on this run (:func:`wiros.demo.acceptance.acceptance_checks`)."""

    criterion: str
    accepted: str           # the threshold and where it was set
    this_run: str
    verdict: str            # pass | FAIL | n/a: why | other scene: met | other scene: not met


@dataclass
class DemoAnalysis:
    """Everything the report shows, from the run. ``missing``: section -> why it has no data."""

    cfg: DemoConfig
    plan: GraphPlan
    scene: Scene
    sim: Simulator                      # the ground truth: same scene, seed and kidnap as the routers
    epoch: float                        # wall time of simulated time 0 (NaN when unknown)
    duration_s: float                   # simulated
    wall_s: float
    failure: str | None
    recorder_error: str | None
    missing_nodes: dict[str, str]       # node -> why it is not in the graph
    summary: dict[str, Any]
    missing: dict[str, str] = field(default_factory=dict)
    tracks: dict[str, Track] = field(default_factory=dict)          # truth, odom, slam, slam_path, loc
    ap_est: dict[str, ApEstimate] = field(default_factory=dict)     # AP id -> SLAM estimate
    devices: list[DeviceEstimate] = field(default_factory=list)
    device_err_m: dict[str, float] = field(default_factory=dict)    # scene device id -> position error
    bearing_errs_rad: dict[str, np.ndarray] = field(default_factory=dict)   # algorithm label -> |AoA error|
    offline_failed: dict[str, str] = field(default_factory=dict)    # algorithm -> why it has no offline errors
    images: dict[str, list] = field(default_factory=dict)           # Image topic -> [(t, rgb)], latest last
    switches: list[tuple] = field(default_factory=list)             # (topic, t, from, to, downtime_s, reason)
    packets: list[ReceiverPackets] = field(default_factory=list)
    acceptance: list[AcceptanceRow] = field(default_factory=list)
    fail_reasons: dict[str, str] = field(default_factory=dict)      # failed criterion -> why
    real_errors: Any = None             # wiros.demo.real_errors.RealErrorReplay (None: not run)


def format_value(v: Any) -> str:
    """A summary value as the report shows it: floats to 3 significant digits (NaN: n/a), mappings inline."""
    if isinstance(v, float):
        return "n/a" if not math.isfinite(v) else f"{v:.3g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {format_value(x)}" for k, x in v.items()) or "none"
    return str(v)


__all__ = ["AcceptanceRow", "ApEstimate", "DemoAnalysis", "DeviceEstimate", "ReceiverPackets", "Track",
           "format_value"]
