"""The demo run replayed offline under the real WiROS bearing-error model (issue #15 item 4).

The live demo's bearings come from the channel simulator, whose errors are small, unbiased and nearly independent
from frame to frame; real rooms give biased, heavy-tailed errors correlated over metres of travel
(:mod:`wiros.sim.bearing_errors`, fitted to the real WiROS recording). So that the report says what a real room is
likely to give, :func:`replay_real_errors` keeps everything of the run but the bearing values: every bearing the
live nodes published keeps its time, link, channel and RSSI, and its AoA is redrawn as the simulator's true LoS AoA
plus the model's error (one seeded draw per link along the robot's distance travelled, the recipe of
``wiros sim --bearing-errors``; reported sigma = the model's robust 1-sigma). The three app solvers then run
offline on those bearings and the recorded odometry, with their packaged configs (which were chosen for the
real-error model) plus the demo's scene overrides that are not about bearing errors:

- SLAM (:class:`wiros_slam.SlamBackend`) on the bearings and odometry before the kidnap (offline there are no
  localizer fixes to re-anchor on): ATE gain over odometry, AP median error and 2-sigma coverage;
- the kidnapped localizer (track mode, the APs known) on the AP-side bearings: median error before the kidnap and
  2-sigma coverage;
- the IoT mapper on the robot-side bearings of the devices, along SLAM's corrected odometry before the kidnap.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

CHI2_2DOF_2SIGMA = 6.18        # chi-square quantile (2 dof) of a 2-sigma ellipse, 95.45 %
MODEL = "wiros_real"
#: demo overrides that tune a solver to the simulator's bearing errors; everything else (odometry noise, kidnap
#: handling, the robot's speed) describes the scene and is kept
_ERROR_MODEL_KEYS = {"slam.bearing_sigma_scale", "slam.init_min_robot_side", "slam.bearing_corr_length_m",
                     "slam.link_bias_sigma_deg", "slam.init_max_region_m", "slam.init_max_sigma_m",
                     "slam.relinearize_partial_check", "slam.reanchor_check_bearings"}


@dataclass
class RealErrorReplay:
    """What :func:`replay_real_errors` measured (NaN where a solver gave nothing); ``missing``: why a part has no
    figure."""

    model: str
    bearings: int = 0
    bearing_median_err_deg: float = math.nan
    slam_gain_pre_kidnap_x: float = math.nan
    slam_ate_pre_kidnap_m: float = math.nan
    odometry_ate_pre_kidnap_m: float = math.nan
    aps_mapped: str = ""
    ap_error_median_m: float = math.nan
    ap_coverage_2sigma: float = math.nan
    localizer_error_pre_kidnap_m: float = math.nan
    localizer_coverage_2sigma: float = math.nan
    device_error_median_m: float = math.nan
    device_errors_m: dict[str, float] = field(default_factory=dict)
    wall_s: float = math.nan
    missing: dict[str, str] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Flat ``summary.json`` entries, keys prefixed ``real_model_``."""
        out: dict[str, Any] = {}
        for k, v in self.__dict__.items():
            if k == "missing":
                continue
            out[f"real_model_{k}"] = {d: round(e, 3) for d, e in v.items()} if isinstance(v, dict) else v
        for k, why in self.missing.items():
            out[f"real_model_{k}_missing"] = why
        return out


def _inside_2sigma(err_xy: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Per output: is the truth inside the reported 2-sigma ellipse (Mahalanobis² <= 6.18)?"""
    err_xy, cov = np.asarray(err_xy, float).reshape(-1, 2), np.asarray(cov, float).reshape(-1, 2, 2)
    ok = np.isfinite(cov).all(axis=(1, 2)) & np.isfinite(err_xy).all(axis=1) & (np.linalg.det(cov) > 0)
    z = np.full(len(err_xy), np.inf)
    if ok.any():
        z[ok] = np.einsum("ni,nij,nj->n", err_xy[ok], np.linalg.inv(cov[ok]), err_xy[ok])
    return z <= CHI2_2DOF_2SIGMA


def model_bearings(sim: Any, records: list[tuple], epoch: float, robot: str, model: Any, seed: int) -> tuple[list, np.ndarray]:
    """The recorded bearing records ``(t, rx_id, txmac, aoa, sigma, rssi, chan)`` (t a ROS stamp, s) with their AoA
    redrawn from ``model``: ``(bearings, |error| rad)``. A record whose link the simulator does not know (a foreign
    transmitter) is left out."""
    from wiros.bearing.types import Bearing
    from wiros.convention import wrap_angle_array
    from wiros.sim.model_bearings import link_rng, path_distance_m

    traj = sim.trajectory(robot)
    sigma = math.radians(model.sigma_deg("robust"))
    by_link: dict[tuple[str, str], list[tuple]] = {}
    for r in records:
        by_link.setdefault((str(r[1]), str(r[2]).lower()), []).append(r)
    out, errs = [], []
    for (rx, tx), rows in sorted(by_link.items()):
        rows.sort(key=lambda r: r[0])
        t_sim = np.array([r[0] for r in rows], float) - epoch
        try:
            true = np.array([sim.ground_truth(rx, tx, float(t)).aoa_rad for t in t_sim])
            linear = bool(sim.radio(rx).array.is_linear)
        except Exception:  # noqa: BLE001 - a transmitter not in the scene: no truth to draw from
            continue
        dist = path_distance_m(t_sim, traj.t, traj.poses[:, :2])
        meas = model.measure(link_rng(seed, rx, tx), np.maximum.accumulate(dist), true, linear)
        err = np.abs(wrap_angle_array(meas - true))
        if linear:      # a linear array reports the front half-plane: score against the nearer twin
            err = np.minimum(err, np.abs(wrap_angle_array(math.pi - meas - true)))
        errs.append(err)
        for r, aoa in zip(rows, meas):
            rssi = float(r[5]) if len(r) > 5 and r[5] else float("nan")
            out.append(Bearing(t=float(r[0]), rx_id=rx, txmac=tx, chan=int(r[6]) if len(r) > 6 else 0, bw_mhz=20,
                               rssi_dbm=rssi, aoa_rad=float(aoa), sigma_aoa_rad=sigma, algorithm="error_model"))
    out.sort(key=lambda b: b.t)
    return out, (np.concatenate(errs) if errs else np.zeros(0))


def _dotted(overrides: Mapping[str, Any], section: str) -> dict[str, Any]:
    return {k.split(".", 1)[1]: v for k, v in overrides.items()
            if k.startswith(section + ".") and k not in _ERROR_MODEL_KEYS}


def _slam(res: RealErrorReplay, a: Any, rec: Any, bearings: list, robot_addr: str, robot_mac: str,
          run_dir: Path, t_end: float) -> np.ndarray | None:
    """SLAM on the bearings and odometry stamped before ``t_end`` (ROS time); returns its corrected odometry
    (t, x, y, yaw) for the IoT mapper, or None."""
    from wiros_slam import SlamBackend, read_aps_yaml
    from wiros_slam.config import load_config, slam_config_from_dict
    import dataclasses

    odom = np.array(rec.odom.get("/odom", []), float).reshape(-1, 4)
    odom = odom[odom[:, 0] < t_end]
    if len(odom) < 2:
        res.missing["slam"] = "no odometry was recorded before the kidnap"
        return None
    cfg, _ = load_config()
    over = _dotted(a.cfg.slam_params, "slam")
    if over:
        cfg = slam_config_from_dict({**{f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg)}, **over})
    aps = read_aps_yaml(run_dir / "aps_unknown.yaml")
    be = SlamBackend(aps, robot_addr, robot_mac, cfg)
    bi = 0
    use = [b for b in bearings if b.t < t_end]
    for row in odom:
        while bi < len(use) and use[bi].t <= row[0]:
            be.add_bearing(use[bi])
            bi += 1
        be.add_odometry(*map(float, row))
    be.flush()
    truth = a.sim.trajectory(a.plan.robot.radio)
    kt, kp = be.keyframes()
    e_slam = np.hypot(*(kp[:, :2] - truth.pose_at(kt - a.epoch)[:, :2]).T)
    e_odom = np.hypot(*(odom[:, 1:3] - truth.pose_at(odom[:, 0] - a.epoch)[:, :2]).T)
    res.slam_ate_pre_kidnap_m = float(np.sqrt(np.mean(e_slam ** 2)))
    res.odometry_ate_pre_kidnap_m = float(np.sqrt(np.mean(e_odom ** 2)))
    if res.slam_ate_pre_kidnap_m > 0:
        res.slam_gain_pre_kidnap_x = res.odometry_ate_pre_kidnap_m / res.slam_ate_pre_kidnap_m
    est = be.ap_estimates()
    res.aps_mapped = f"{len(est)}/{len(aps)}"
    if est:
        errs, inside = [], []
        for ap_id, (xy, _, _) in est.items():
            true_xy = np.array(a.scene.radio(ap_id).pose[:2], float)
            errs.append(float(np.hypot(*(xy - true_xy))))
            inside.append(bool(_inside_2sigma(xy - true_xy, be.ap_position_covariance(ap_id))[0]))
        res.ap_error_median_m = float(np.median(errs))
        res.ap_coverage_2sigma = float(np.mean(inside))
    else:
        res.missing["aps"] = "SLAM mapped no AP on the model's bearings"
    t, poses = be.corrected_odometry()
    return np.column_stack([t, poses]) if len(t) else None


def _localizer(res: RealErrorReplay, a: Any, bearings: list, robot_mac: str, run_dir: Path, t_end: float) -> None:
    """Track-mode localizer on the AP-side bearings before ``t_end``."""
    from kidnapped.aps import load_aps
    from kidnapped.config import LocalizerConfig
    from kidnapped.solver import localize

    aps = load_aps(run_dir / "aps_known.yaml")
    base = LocalizerConfig.from_yaml()
    cfg = LocalizerConfig.from_dict({**base.__dict__, **_dotted(a.cfg.localizer_params, "localizer")})
    fixes = [f for f in localize(aps, [b for b in bearings if b.t < t_end], "track", robot_mac, cfg)]
    if not fixes:
        res.missing["localizer"] = "the localizer gave no fix on the model's bearings"
        return
    t = np.array([f.t for f in fixes]) - a.epoch
    xy = np.array([[f.x, f.y] for f in fixes])
    err = xy - a.sim.trajectory(a.plan.robot.radio).pose_at(t)[:, :2]
    cov = np.array([[[f.cov_xx, f.cov_xy], [f.cov_xy, f.cov_yy]] for f in fixes])
    res.localizer_error_pre_kidnap_m = float(np.median(np.hypot(*err.T)))
    res.localizer_coverage_2sigma = float(np.mean(_inside_2sigma(err, cov)))


def _devices(res: RealErrorReplay, a: Any, bearings: list, poses: np.ndarray | None, robot_addr: str,
             t_end: float) -> None:
    """The IoT mapper on the robot-side bearings of the scene's devices, along SLAM's corrected odometry."""
    from iot_mapping.mapper import MapperConfig, map_devices
    from wiros.io import read_yaml
    from wiros.resources import config_path

    if not a.scene.devices:
        res.missing["devices"] = f"scene {a.scene.name} has no IoT devices"
        return
    if poses is None:
        res.missing["devices"] = "no SLAM path to map the devices along"
        return
    cfg = MapperConfig.from_dict({**((read_yaml(config_path("iot_mapper.yaml")) or {}).get("mapper") or {}),
                                  **_dotted(a.cfg.iot_params, "mapper")})
    macs = {d.mac.lower(): d for d in a.scene.devices}
    found = map_devices(poses, [b for b in bearings if b.t < t_end and b.txmac in macs], robot_addr, cfg)
    for d in found:
        if d.status == "ok" and d.mac.lower() in macs:
            dev = macs[d.mac.lower()]
            res.device_errors_m[dev.id] = float(math.hypot(d.x - dev.pose[0], d.y - dev.pose[1]))
    if res.device_errors_m:
        res.device_error_median_m = float(np.median(list(res.device_errors_m.values())))
    else:
        res.missing["devices"] = "the IoT mapper resolved no device on the model's bearings"


def replay_real_errors(a: Any, rec: Any, run_dir: Path, model_name: str = MODEL) -> RealErrorReplay:
    """Replay demo run ``a`` (a :class:`~wiros.demo.results.DemoAnalysis`) with recording ``rec`` under the
    bearing-error model ``model_name`` (see the module docstring); ``run_dir`` holds the run's APS files."""
    from wiros.sim.bearing_errors import BearingErrorModel

    t0 = time.monotonic()
    res = RealErrorReplay(model=model_name)
    if not math.isfinite(a.epoch):
        res.missing["all"] = "the run's clock epoch is unknown"
        return res
    records = [r for v in rec.bearings.values() for r in v]
    if not records:
        res.missing["all"] = "no bearing was recorded"
        return res
    model = BearingErrorModel.resolve(model_name)
    robot = a.plan.robot
    bearings, err = model_bearings(a.sim, records, a.epoch, robot.radio, model, a.cfg.seed)
    res.bearings = len(bearings)
    res.bearing_median_err_deg = float(np.degrees(np.median(err))) if len(err) else math.nan
    # before the kidnap: offline, nothing tells the solvers about the teleport
    t_end = a.epoch + (a.plan.kidnap.at_s if a.plan.kidnap else math.inf)
    poses = None
    for part, run in (("slam", lambda: _slam(res, a, rec, bearings, robot.address, robot.mac, run_dir, t_end)),
                      ("localizer", lambda: _localizer(res, a, bearings, robot.mac, run_dir, t_end))):
        if a.plan.nodes.get(part):
            try:
                out = run()
            except Exception as exc:  # noqa: BLE001 - one solver failing must not lose the report
                res.missing[part] = f"{type(exc).__name__}: {exc}"
                continue
            if part == "slam":
                poses = out
        else:
            res.missing[part] = "not in this demo's graph"
    if a.plan.nodes.get("iot"):
        try:
            _devices(res, a, bearings, poses, robot.address, t_end)
        except Exception as exc:  # noqa: BLE001
            res.missing["devices"] = f"{type(exc).__name__}: {exc}"
    res.wall_s = round(time.monotonic() - t0, 1)
    return res


__all__ = ["CHI2_2DOF_2SIGMA", "MODEL", "RealErrorReplay", "model_bearings", "replay_real_errors"]
