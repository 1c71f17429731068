"""The bearing stage's parameters, shared by ``bearing_node`` and the in-process bearings of ``csi_node``: the table of
names, defaults and meanings, their validation, and the :class:`~wiros.bearing.pipeline.BearingPipeline` they build.

Every parameter is documented in ``wiros/config/bearing_node.yaml``; ``csi_node`` declares the ones in
:data:`STAGE_PARAMETERS` under the prefix ``bearing.`` (``wiros/config/csi_node.yaml``). ROS-free, but part of the
ROS layer because only the nodes use it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wiros.arrays import ArrayGeometry, load_array
from wiros.bearing.algorithms import ALGORITHMS
from wiros.bearing.algorithms.base import Grid
from wiros.bearing.calibration import CalibrationStore
from wiros.bearing.pipeline import DEFAULT_ALGORITHM, BearingPipeline
from wiros.bearing.stale import CalibrationMonitor
from wiros.errors import InputFileError, ParameterError, WirosError
from wiros.params import coerce_types

# name -> (default, description). The defaults fix each parameter's type.
PARAMETERS: dict[str, tuple[Any, str]] = {
    "array": ("rtac86u_ula", "receive array: preset name (rtac86u_ula, square_0019) or array YAML path"),
    "algorithm": (DEFAULT_ALGORITHM, f"estimator: one of {', '.join(ALGORITHMS)}"),
    "calibration": ("", "calibration file(s)/directory(ies), separated by ':' or ',' ('' = none, uncalibrated)"),
    "require_calibration": (False, "drop frames whose (rx_id, chan, bw) has no calibration"),
    "tx_array": ("", "transmitter array (preset or YAML) for AoD of MIMO transmitters ('' = no AoD)"),
    "rssi_threshold_dbm": (-65.0, "drop frames below this RSSI, dBm (frames without RSSI are kept)"),
    "window": (10, "frames per transmitter window (1 for a fast-turning robot)"),
    "window_s": (2.0, "maximum age of a frame in the window, s"),
    "max_transmitters": (256, "transmitter windows kept (least recently heard evicted)"),
    "ttl_s": (30.0, "forget a transmitter after this long without frames, s"),
    "n_theta": (181, "angle grid points"),
    "range_min_m": (-20.0, "first relative path length of the range grid, m"),
    "range_max_m": (60.0, "last relative path length of the range grid, m"),
    "n_range": (100, "range grid points"),
    "frame_id": ("", "frame_id of published messages ('' = the Wifi header's frame_id)"),
    "publish_profile": (True, "publish profile/image + profile/info"),
    "publish_channel": (True, "publish channel/image + channel/info (magnitude/phase)"),
    "profile_period_s": (0.5, "minimum time between images of one transmitter, s"),
    "profile_dynamic_range_db": (30.0, "dB below the peak shown in profile images"),
    "publish_marker": (True, "publish bearing_marker arrows"),
    "marker_length_m": (1.0, "arrow length, m"),
    "status_period_s": (1.0, "period of the status topic, s"),
    "queue_depth": (10, "depth of the csi subscription queue"),
    "sigma_floor_deg": (-1.0, "multipath sigma floor added in quadrature, deg (< 0: per bandwidth, 13 at 20 MHz "
                              "from real rooms; the simulator's scenes need about 6)"),
}

# what a bearing stage inside another node needs: the pipeline's parameters and the frame_id of its messages (not
# the bearing node's images, markers, status period or subscription queue)
STAGE_PARAMETERS: tuple[str, ...] = (
    "array", "algorithm", "calibration", "require_calibration", "tx_array", "rssi_threshold_dbm", "window",
    "window_s", "max_transmitters", "ttl_s", "n_theta", "range_min_m", "range_max_m", "n_range", "frame_id",
    "sigma_floor_deg")


@dataclass(frozen=True)
class BearingNodeConfig:
    """Validated node parameters (see :data:`PARAMETERS`)."""

    values: dict
    array: ArrayGeometry
    tx_array: ArrayGeometry | None
    calibrations: CalibrationStore | None

    def __getattr__(self, name: str) -> Any:
        try:
            return self.values[name]
        except KeyError:
            raise AttributeError(name) from None


def _split_paths(spec: str) -> list[str]:
    return [p.strip() for chunk in spec.split(",") for p in chunk.split(":") if p.strip()]


def validate_config(values: dict) -> BearingNodeConfig:
    """Check every parameter (missing ones take their defaults); raises :class:`ParameterError` listing all problems
    at once."""
    v, problems = coerce_types(PARAMETERS, values)
    if problems:
        raise ParameterError("; ".join(problems))

    def check(cond: bool, msg: str) -> None:
        if not cond:
            problems.append(msg)

    check(v["algorithm"] in ALGORITHMS, f"algorithm {v['algorithm']!r} unknown; known: {list(ALGORITHMS)}")
    for name in ("window", "max_transmitters", "queue_depth"):
        check(1 <= v[name] <= 100_000, f"{name} must be in 1..100000")
    check(3 <= v["n_theta"] <= 4096, "n_theta must be in 3..4096")
    check(3 <= v["n_range"] <= 4096, "n_range must be in 3..4096")
    for name in ("window_s", "ttl_s", "status_period_s", "marker_length_m", "profile_dynamic_range_db"):
        check(math.isfinite(v[name]) and v[name] > 0, f"{name} must be > 0")
    check(math.isfinite(v["profile_period_s"]) and v["profile_period_s"] >= 0, "profile_period_s must be >= 0")
    check(math.isfinite(v["rssi_threshold_dbm"]), "rssi_threshold_dbm must be finite")
    check(math.isfinite(v["sigma_floor_deg"]) and v["sigma_floor_deg"] <= 90, "sigma_floor_deg must be <= 90")
    check(math.isfinite(v["range_min_m"]) and math.isfinite(v["range_max_m"]) and v["range_min_m"] < v["range_max_m"],
          "range_min_m must be < range_max_m")
    array = tx_array = store = None
    try:
        array = load_array(v["array"])
    except (WirosError, OSError) as exc:
        problems.append(f"array: {exc}")
    if v["tx_array"]:
        try:
            tx_array = load_array(v["tx_array"])
        except (WirosError, OSError) as exc:
            problems.append(f"tx_array: {exc}")
    paths = _split_paths(v["calibration"])
    for p in paths:
        if not Path(p).expanduser().exists():
            problems.append(f"calibration {p!r} does not exist")
    if paths and not problems:
        try:
            store = CalibrationStore.from_paths([Path(p).expanduser() for p in paths])
        except (InputFileError, WirosError) as exc:
            problems.append(f"calibration: {exc}")
    if v["require_calibration"] and not paths:
        problems.append("require_calibration needs a calibration")
    if problems:
        raise ParameterError("; ".join(problems))
    assert array is not None, "loaded, or a problem was raised above"
    return BearingNodeConfig(v, array, tx_array, store if store is not None else CalibrationStore())


def make_pipeline(cfg: BearingNodeConfig) -> BearingPipeline:
    """The :class:`BearingPipeline` a validated configuration describes (grid, windows, calibrations, the
    stale-calibration monitor and the sigma floor), the same for every node that runs one."""
    grid = Grid.for_array(cfg.array, n_theta=cfg.n_theta, range_min_m=cfg.range_min_m, range_max_m=cfg.range_max_m,
                          n_range=cfg.n_range)
    return BearingPipeline(cfg.array, cfg.algorithm, cfg.calibrations, rssi_threshold_dbm=cfg.rssi_threshold_dbm,
                           window=cfg.window, window_s=cfg.window_s, max_transmitters=cfg.max_transmitters,
                           ttl_s=cfg.ttl_s, tx_array=cfg.tx_array, grid=grid,
                           require_calibration=cfg.require_calibration,
                           monitor=CalibrationMonitor(cfg.array),   # stale-after-reboot check
                           sigma_floor_deg=cfg.sigma_floor_deg if cfg.sigma_floor_deg >= 0 else None)


__all__ = ["PARAMETERS", "STAGE_PARAMETERS", "BearingNodeConfig", "make_pipeline", "validate_config"]
