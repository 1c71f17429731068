"""A synthetic P2SLAM run: office loop, drifting wheel odometry and two-way bearings from ground-truth geometry.

Used by the tests and the benchmark while the simulator's ``slam`` scenario and the CSI->bearing pipeline are not
wired end to end. **Bearings are not estimated from CSI here**: they are the true geometric AoA (robot-side and
AP-side, :mod:`wiros.convention`) plus a heavy-tailed error like the real WiROS data (anchors.md §3.1: median |err|
about 7°): a mixture of a Gaussian core (σ = 9.2°, 90 %) and uniform outliers over the circle (10 %). Linear AP
arrays report the front twin (``fold_to_front``), as real ones do. Odometry drift comes from
:func:`wiros.sim.motion.odometry` (noise on increments + a heading bias per metre).

``make_run(errors="wiros_real")`` (or a :class:`~wiros.sim.bearing_errors.BearingErrorModel`) draws the bearings
from the error model fitted to the real WiROS recording instead (issue #15): per-link bias and scale, a slow
heavy-tailed part correlated over metres of the robot's travel, a fast part, and for the linear AP arrays the
front/back fold and end-fire mirror flips. The robot-side and AP-side bearings of each AP are separate links, each
seeded from (seed, rx_id, tx MAC) as in ``wiros sim --bearing-errors``; their reported sigma is the model's robust
1-sigma. The model covers AoA only: no AoD, as in the heavy-tailed runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from wiros.bearing.types import Bearing
from wiros.convention import fold_to_front, local_bearing, wrap_angle, wrap_angle_array
from wiros.planar import rigid_fit_2d, rotation_2d
from wiros.sim.bearing_errors import BearingErrorModel
from wiros.sim.model_bearings import link_rng, path_distance_m
from wiros.sim.motion import OdometryNoise, Trajectory, odometry, waypoint_trajectory

from .config import ApSpec

#: an office loop of 200 m (60 m x 40 m rectangle with rounded corners by the unicycle controller)
LOOP_WAYPOINTS = np.array([[0.0, 0.0], [60.0, 0.0], [60.0, 40.0], [0.0, 40.0], [0.0, 0.0]])
#: six APs near the corridors: (x, y, yaw_deg, array preset, channel)
AP_LAYOUT = [
    (15.0, 4.0, -90.0, "square_0019", 36),
    (45.0, -5.0, 90.0, "rtac86u_ula", 44),
    (64.0, 20.0, 180.0, "square_0019", 149),
    (30.0, 36.0, -90.0, "rtac86u_ula", 157),
    (-4.0, 28.0, 0.0, "square_0019", 161),
    (30.0, 18.0, 30.0, "square_0019", 40),
]
ROBOT_ID = "robot"
ROBOT_MAC = "02:00:00:00:00:99"


@dataclass
class SyntheticRun:
    """Ground truth, odometry and bearings of one synthetic run."""

    truth: Trajectory
    odom: Trajectory
    bearings: list[Bearing]
    aps: list[ApSpec]                 # with the TRUE positions/yaws (for scoring; the back end ignores them by default)
    robot_id: str = ROBOT_ID
    robot_mac: str = ROBOT_MAC


def bearing_error_rad(rng: np.random.Generator, n: int, core_sigma_rad: float = np.deg2rad(9.2),
                      outlier_frac: float = 0.10, rho: float = 0.0) -> np.ndarray:
    """Heavy-tailed bearing errors: Gaussian core plus uniform outliers on (−π, π]. ``rho`` > 0 makes the core an
    AR(1) sequence with lag-one correlation ``rho`` (real AoA errors persist: multipath moves slowly)."""
    err = core_sigma_rad * rng.standard_normal(n)
    if rho > 0.0:
        for i in range(1, n):
            err[i] = rho * err[i - 1] + np.sqrt(1.0 - rho * rho) * err[i]
    out = rng.uniform(size=n) < outlier_frac
    err[out] = rng.uniform(-np.pi, np.pi, size=int(out.sum()))
    return err


@lru_cache(maxsize=8)
def _robust_sigma_rad(model: BearingErrorModel) -> float:
    return float(np.deg2rad(model.sigma_deg("robust")))


def make_run(seed: int = 0, *, loops: float = 1.0, speed_mps: float = 0.5, odom_dt_s: float = 0.05,
             ping_hz: float = 2.0, max_range_m: float = 30.0, core_sigma_deg: float = 9.2,
             outlier_frac: float = 0.10, reported_sigma_deg: float = 9.0, error_corr_time_s: float = 0.0,
             odom_noise: OdometryNoise | None = None,
             errors: str | BearingErrorModel = "heavy_tailed") -> SyntheticRun:
    """Simulate ``loops`` laps of the office loop; each AP is pinged at ``ping_hz`` when within ``max_range_m``.

    ``errors``: ``"heavy_tailed"`` (the default: Gaussian core ``core_sigma_deg`` + ``outlier_frac`` uniform
    outliers, optionally AR(1) over ``error_corr_time_s``; reported sigma ``reported_sigma_deg``), or
    ``"wiros_real"`` / a :class:`~wiros.sim.bearing_errors.BearingErrorModel` (module docstring; the heavy-tailed
    parameters are then unused, the reported sigma is the model's robust 1-sigma). The truth, odometry, ping times
    and RSSI of a seed are the same for every error model.
    """
    model = None if isinstance(errors, str) and errors == "heavy_tailed" else BearingErrorModel.resolve(errors)
    rng = np.random.default_rng(seed)
    length = float(np.sum(np.linalg.norm(np.diff(LOOP_WAYPOINTS, axis=0), axis=1)))
    duration = loops * length / speed_mps * 1.08
    truth = waypoint_trajectory(LOOP_WAYPOINTS[1:] if loops > 1 else LOOP_WAYPOINTS, speed_mps, duration,
                                dt_s=odom_dt_s, loop=loops > 1, start_yaw_rad=0.0)
    odom = odometry(truth, odom_noise or OdometryNoise(), rng)
    aps = [ApSpec(id=f"ap{j}", rx_id=f"ap{j}", mac=f"02:00:00:00:00:{j + 1:02x}", xy_m=np.array([x, y]),
                  yaw_rad=float(np.deg2rad(yd)), array_linear=arr == "rtac86u_ula")
           for j, (x, y, yd, arr, _) in enumerate(AP_LAYOUT)]
    chans = [c for *_, c in AP_LAYOUT]
    bearings: list[Bearing] = []
    sig = float(np.deg2rad(reported_sigma_deg)) if model is None else _robust_sigma_rad(model)
    rho = float(np.exp(-1.0 / (ping_hz * error_corr_time_s))) if error_corr_time_s > 0 else 0.0
    for j, ap in enumerate(aps):
        assert ap.xy_m is not None and ap.yaw_rad is not None      # the synthetic APs are surveyed
        t_ping = np.arange(truth.t[0] + rng.uniform(0, 1 / ping_hz), truth.t[-1], 1.0 / ping_hz)
        p = truth.pose_at(t_ping)
        rng_m = np.hypot(p[:, 0] - ap.xy_m[0], p[:, 1] - ap.xy_m[1])
        keep = rng_m < max_range_m
        t_ping, p, rng_m = t_ping[keep], p[keep], rng_m[keep]
        n = len(t_ping)
        rssi = -40.0 - 25.0 * np.log10(np.maximum(rng_m, 1.0)) + 3.0 * rng.standard_normal(n)
        # robot-side: AoA at the robot toward the AP (robot array frame = body frame)
        aoa_r = np.array([local_bearing(pi[:2], pi[2], ap.xy_m) for pi in p])
        aoa_r = wrap_angle_array(aoa_r + bearing_error_rad(rng, n, np.deg2rad(core_sigma_deg), outlier_frac, rho))
        # AP-side: AoA at the AP toward the robot, in the AP array frame
        aoa_a = local_bearing(ap.xy_m, ap.yaw_rad, p[:, :2])
        aoa_a = wrap_angle_array(aoa_a + bearing_error_rad(rng, n, np.deg2rad(core_sigma_deg), outlier_frac, rho))
        if ap.array_linear:
            aoa_a = np.asarray(fold_to_front(aoa_a))
        if model is not None:       # (the heavy-tailed draws above keep the next APs' ping times unchanged)
            dist = path_distance_m(t_ping, truth.t, truth.poses[:, :2])
            aoa_r = model.measure(link_rng(seed, ROBOT_ID, ap.mac), dist,
                                  np.array([local_bearing(pi[:2], pi[2], ap.xy_m) for pi in p]), linear=False)
            aoa_a = model.measure(link_rng(seed, ap.rx_id, ROBOT_MAC), dist,
                                  np.asarray(local_bearing(ap.xy_m, ap.yaw_rad, p[:, :2])), linear=ap.array_linear)
        for i in range(n):
            bearings.append(Bearing(t=float(t_ping[i]), rx_id=ROBOT_ID, txmac=ap.mac, chan=chans[j], bw_mhz=80,
                                    rssi_dbm=float(rssi[i]), aoa_rad=float(aoa_r[i]), sigma_aoa_rad=sig))
            bearings.append(Bearing(t=float(t_ping[i]) + 0.002, rx_id=ap.rx_id, txmac=ROBOT_MAC, chan=chans[j],
                                    bw_mhz=80, rssi_dbm=float(rssi[i]), aoa_rad=float(aoa_a[i]), sigma_aoa_rad=sig))
    bearings.sort(key=lambda b: b.t)
    return SyntheticRun(truth, odom, bearings, aps)


def odometry_config(noise: OdometryNoise | None = None, *, speed_mps: float = 0.5, odom_dt_s: float = 0.05,
                    kf_dist_m: float = 0.5) -> dict[str, float]:
    """The ``SlamConfig`` odometry sigmas that match :func:`make_run`'s simulated odometry (``noise``, default
    :class:`~wiros.sim.motion.OdometryNoise`), derived from its noise model, not fitted: each ``odom_dt_s`` increment
    of ``s = speed·dt`` metres carries independent noise, so a keyframe of ``kf_dist_m`` (``n = kf_dist / s``
    increments) has ``sqrt(n)`` times one increment's (translation: ``trans_sigma_frac·s``, yaw:
    ``rot_sigma_floor·s`` plus ``rot_sigma_per_rad`` of the turn spread over the increments); minima are half a
    keyframe's. The packaged defaults are ~10x (translation) and ~4x (yaw) looser, as suits a real robot's wheels."""
    noise = noise or OdometryNoise()
    root = float(np.sqrt(speed_mps * odom_dt_s / kf_dist_m))
    xy_per_m = noise.trans_sigma_frac * root
    yaw_per_m = noise.rot_sigma_floor_rad_per_m * root
    return {"odom_sigma_xy_per_m": xy_per_m, "odom_sigma_min_xy_m": 0.5 * xy_per_m * kf_dist_m,
            "odom_sigma_yaw_per_m": yaw_per_m, "odom_sigma_min_yaw_rad": 0.5 * yaw_per_m * kf_dist_m,
            "odom_sigma_yaw_per_rad": noise.rot_sigma_rad_per_rad * root}


def true_bearing_errors(run: SyntheticRun) -> np.ndarray:
    """|measured − true| (rad) of every bearing of ``run`` (linear-array twins compared folded)."""
    by_rx = {a.rx_id: a for a in run.aps}
    by_mac = {a.mac: a for a in run.aps}
    errs = []
    for b in run.bearings:
        p = run.truth.pose_at(b.t)
        if b.rx_id == run.robot_id:
            ap = by_mac[b.txmac]
            assert ap.xy_m is not None
            true = local_bearing(p[:2], p[2], ap.xy_m)
        else:
            ap = by_rx[b.rx_id]
            assert ap.xy_m is not None and ap.yaw_rad is not None
            true = local_bearing(ap.xy_m, ap.yaw_rad, p[:2])
            if ap.array_linear:
                true = fold_to_front(true)
        errs.append(abs(wrap_angle(b.aoa_rad - true)))
    return np.asarray(errs)


def ate_rmse_m(t: np.ndarray, xy: np.ndarray, truth: Trajectory) -> float:
    """Absolute trajectory error (RMSE of position, m) against ``truth`` at times ``t``, with NO alignment: the
    map frame is fixed by the first pose (the odometry origin), which is the true first pose in the simulator."""
    gt = truth.pose_at(t)[:, :2]
    return float(np.sqrt(np.mean(np.sum((np.asarray(xy) - gt) ** 2, axis=1))))


def rigid_alignment_2d(xy: np.ndarray, target_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation R (2x2) and translation t minimising the RMS of ``R·xy + t − target_xy`` (Horn/Umeyama,
    no scale). Without an absolute reference the map's rotation about the first pose is held by the odometry
    alone (the bearings do not change when everything turns), so an unaligned ATE mixes that global rotation
    with the map's shape; SLAM benchmarks (TUM RGB-D, Sturm et al. 2012) report ATE after this alignment."""
    angle, shift, _ = rigid_fit_2d(np.asarray(xy, float), np.asarray(target_xy, float))
    return rotation_2d(angle), shift


def aligned_errors_m(t: np.ndarray, xy: np.ndarray, truth: Trajectory, ap_xy: dict[str, np.ndarray] | None = None,
                     true_ap_xy: dict[str, np.ndarray] | None = None) -> tuple[float, float, dict[str, float]]:
    """(ATE RMSE after :func:`rigid_alignment_2d` of the trajectory onto ``truth``, that alignment's rotation in
    degrees, each AP's error under the same transform)."""
    gt = truth.pose_at(t)[:, :2]
    rot, shift = rigid_alignment_2d(xy, gt)
    ate = float(np.sqrt(np.mean(np.sum((np.asarray(xy) @ rot.T + shift - gt) ** 2, axis=1))))
    aps = {k: float(np.linalg.norm(rot @ v + shift - true_ap_xy[k])) for k, v in (ap_xy or {}).items()
           if true_ap_xy is not None and k in true_ap_xy}
    return ate, float(np.degrees(np.arctan2(rot[1, 0], rot[0, 0]))), aps


def bearings_from_sim_truth(sim_dir: str, robot_rx_id: str, robot_mac: str, seed: int = 0,
                            core_sigma_deg: float = 9.2, outlier_frac: float = 0.10,
                            reported_sigma_deg: float = 9.0, use_aod: bool = True) -> list[Bearing]:
    """Bearings from a ``wiros sim`` output directory's ``truth_<rx_id>.csv`` files (true AoA/AoD of every
    simulated frame) plus the heavy-tailed error of :func:`bearing_error_rad`. NOT estimated from the CSI.

    Robot-side rows: ``truth_<robot_rx_id>.csv`` (AoA at the robot; AoD = AoA of the AP's array toward the robot).
    AP-side rows: the other receivers' files, rows from ``robot_mac`` (AoA at the AP; AoD = the robot's array).
    """
    from pathlib import Path

    rng = np.random.default_rng(seed)
    out: list[Bearing] = []
    sig = float(np.deg2rad(reported_sigma_deg))
    for path in sorted(Path(sim_dir).glob("truth_*.csv")):
        rx_id = path.stem[len("truth_"):]
        data = np.genfromtxt(path, delimiter=",", names=True, dtype=None, encoding="utf-8")
        data = np.atleast_1d(data)
        if rx_id != robot_rx_id:
            data = data[np.char.lower(data["tx_mac"].astype(str)) == robot_mac.lower()]
        n = len(data)
        if n == 0:
            continue
        aoa = wrap_angle(data["aoa_rad"] + bearing_error_rad(rng, n, np.deg2rad(core_sigma_deg), outlier_frac))
        aod = wrap_angle(data["aod_rad"] + bearing_error_rad(rng, n, np.deg2rad(core_sigma_deg), outlier_frac))
        for i in range(n):
            out.append(Bearing(t=float(data["t"][i]), rx_id=rx_id, txmac=str(data["tx_mac"][i]).lower(), chan=36,
                               bw_mhz=80, rssi_dbm=float("nan"), aoa_rad=float(aoa[i]),
                               aod_rad=float(aod[i]) if use_aod else None, sigma_aoa_rad=sig,
                               sigma_aod_rad=sig if use_aod else None, seq=int(data["seq"][i])))
    out.sort(key=lambda b: b.t)
    return out
