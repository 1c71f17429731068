"""``wiros slam``: offline P2SLAM-style iSAM2 over an odometry CSV and a bearings CSV."""

from __future__ import annotations

import argparse
import sys


DESCRIPTION = """\
Optimise a robot trajectory and the AP map (positions AND array yaws) from wheel odometry and WiFi bearings.

Which bearings are used:
  robot-side  rx_id == --robot-id and txmac == an AP's mac in APS.yaml: AoA measured on the robot's array toward
              that AP (robot array frame; --robot-mount-yaw-deg rotates it into the base frame).
  AP-side     rx_id == an AP's rx_id in APS.yaml and txmac == --robot-mac (if --robot-mac is omitted: any txmac that
              is not an AP's mac): AoA measured at that AP toward the robot, in the AP's array frame.
  An aod_deg column, when present, adds the other side's factor of the same ping.
  Every other row is counted as unmatched and ignored.

Frames: the map frame is the odometry frame at the first odometry pose (a tight prior fixes it there), so TRAJ.csv
is directly comparable to ground truth without alignment. AP positions in APS.yaml are NOT used unless
--use-ap-priors; APs are initialised from the bearings (multi-ray intersection once there is enough parallax).
Outputs: TRAJ.csv (t,x,y,yaw) of the optimised keyframes (--all-poses: every odometry sample, corrected by the
interpolated map->odom transform); APS_EST.yaml in the APS YAML format with position, yaw_deg, sigma_xy_m and
sigma_yaw_deg (APs never initialised are written with estimated: false).
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("slam", help="offline iSAM2 SLAM from odometry + two-way WiFi bearings",
                              description=DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--odom", required=True, help="ODOM.csv with header t,x,y,yaw (s, m, m, rad)")
    p.add_argument("--bearings", required=True, help="bearings CSV t,rx_id,txmac,chan,bw,rssi,aoa_deg,aod_deg,sigma_deg")
    p.add_argument("--aps", required=True, help="APS.yaml: aps: [{id, rx_id, mac, position?, yaw_deg?, array?}]")
    p.add_argument("--robot-id", required=True, help="rx_id of the robot's own receiver")
    p.add_argument("--robot-mac", default=None, help="MAC the robot transmits from (selects AP-side bearings)")
    p.add_argument("--out", required=True, help="output TRAJ.csv")
    p.add_argument("--aps-out", default=None, help="output APS_EST.yaml")
    p.add_argument("--all-poses", action="store_true", help="write every odometry pose, corrected, not keyframes")
    p.add_argument("--use-ap-priors", action="store_true", help="use APS.yaml positions/yaws as priors")
    p.add_argument("--config", default=None,
                   help="parameter YAML (section slam), default wiros/config/slam_node.yaml; flags below override it")
    p.add_argument("--robust", choices=("cauchy", "huber", "none"), default=None)
    p.add_argument("--min-rssi", type=float, default=None, help="drop bearings weaker than this (dBm)")
    p.add_argument("--kf-dist", type=float, default=None, help="keyframe distance (m)")
    p.add_argument("--robot-mount-yaw-deg", type=float, default=None, help="robot array yaw on the base (deg)")
    p.add_argument("--robot-array", default=None, help="robot array preset/YAML (a linear one enables twin handling)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from tqdm import tqdm

    from wiros.arrays import load_array
    from wiros.bearing.io import read_bearings_csv
    from wiros.factors import ArrayMount
    from wiros.io import read_yaml
    from wiros_slam import SlamBackend, read_aps_yaml, read_odom_csv, write_aps_yaml, write_traj_csv
    from wiros_slam.config import load_config

    odom = read_odom_csv(args.odom)
    bearings = sorted(read_bearings_csv(args.bearings), key=lambda b: b.t)
    aps = read_aps_yaml(args.aps)
    cfg, _ = load_config(args.config)
    overrides = {"robust": args.robust, "min_rssi_dbm": args.min_rssi, "kf_dist_m": args.kf_dist}
    for name, value in overrides.items():
        if value is not None:
            setattr(cfg, name, value)
    if args.use_ap_priors:
        cfg.use_ap_priors = True
    if args.robot_mount_yaw_deg is not None:
        cfg.robot_mount = ArrayMount(float(np.deg2rad(args.robot_mount_yaw_deg)), cfg.robot_mount.lever_arm_m)
    if args.robot_array:
        cfg.robot_array_linear = load_array(args.robot_array).is_y_axis_linear
    cfg.__post_init__()                                    # re-validate after the overrides
    be = SlamBackend(aps, args.robot_id, args.robot_mac, cfg)
    bi = 0
    for row in tqdm(odom, desc="slam", unit="odom", disable=args.no_progress, file=sys.stderr):
        while bi < len(bearings) and bearings[bi].t <= row[0]:
            be.add_bearing(bearings[bi])
            bi += 1
        be.add_odometry(*map(float, row))
    be.flush()
    t, poses = be.corrected_odometry() if args.all_poses else be.keyframes()
    write_traj_csv(args.out, t, poses)
    est = be.ap_estimates()
    if args.aps_out:
        raw = (read_yaml(args.aps) or {}).get("aps", [])
        write_aps_yaml(args.aps_out, raw, aps, est)
    ut = np.asarray(be.update_times_s) * 1e3
    print(f"keyframes {len(be.kf_t)}, APs {len(est)}/{len(aps)} initialised, "
          f"median iSAM2 update {np.median(ut) if len(ut) else 0:.2f} ms; " +
          ", ".join(f"{k}={v}" for k, v in be.stats.items()), file=sys.stderr)
    return 0
