"""``wiros localize``: robot fixes from AP-side bearings (kidnapped-robot snapshot fixes or a tracked path).

Several routers' bearings CSVs can be given (``--bearings`` repeated); they are merged. Routers with unsynchronised
clocks are associated by frame (transmitter MAC + 802.11 sequence number) with ``--associate seq``, which ``auto``
picks when the routers share sequence numbers (see :mod:`kidnapped.associate`).
"""

from __future__ import annotations

import argparse
import time

from wiros.errors import WirosError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("localize", help="localize the robot from AP-side bearings",
                              description="Write FIXES.csv (t,x,y,yaw,sigma_xy,cov_xx,cov_xy,cov_yy,txmac,n_aps) "
                                          "from an APS YAML and one or more bearings CSVs.")
    p.add_argument("--aps", required=True, help="APS YAML (aps: [{id, rx_id, mac, position, yaw_deg, array}])")
    p.add_argument("--bearings", required=True, action="append",
                   help="bearings CSV; repeat to merge several routers' files")
    p.add_argument("--out", required=True, help="output FIXES CSV")
    p.add_argument("--mode", choices=("snapshot", "track"), default="snapshot")
    p.add_argument("--associate", choices=("auto", "seq", "time"), default="auto",
                   help="group the APs' bearings by sequence number (seq), by time window (time) or pick (auto: seq "
                        "when the routers share sequence numbers); seq is for snapshot mode")
    p.add_argument("--summary", default=None, metavar="PATH",
                   help="also write a per-transmitter summary CSV (median position, 2-sigma ellipse) for a "
                        "transmitter that stands still")
    p.add_argument("--odom", default=None, metavar="ODOM.csv",
                   help="track mode: the robot's wheel odometry (t,x,y,yaw; s, m, m, rad; its own frame), joining the "
                        "keyframes so AoA errors average over metres of travel (see kidnapped.track)")
    p.add_argument("--robot-id", default=None, help="robot MAC (AP-side txmac) / rx_id (robot-side); default: any")
    p.add_argument("--config", default=None, help="localizer YAML (default: wiros/config/localizer.yaml)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from kidnapped.aps import load_aps
    from kidnapped.config import LocalizerConfig
    from kidnapped.solver import localize_report, summarize, write_fixes_csv, write_summary_csv
    from wiros.bearing.io import read_bearings_csv

    t0 = time.perf_counter()
    aps = load_aps(args.aps)
    paths = args.bearings if isinstance(args.bearings, list) else [args.bearings]
    bearings = [b for path in paths for b in read_bearings_csv(path)]
    cfg = LocalizerConfig.from_yaml(args.config)
    odom = None
    if args.odom:
        from kidnapped.track import Odometry
        from wiros.poses import read_pose_csv

        rows = read_pose_csv(args.odom)
        odom = Odometry(rows[:, 0], rows[:, 1:4])
    rep = localize_report(aps, bearings, args.mode, args.robot_id, cfg, args.associate, odom)
    groups = "transmissions" if rep.association == "seq" else "epochs"
    print(f"wiros localize: association {rep.association} ({args.associate}): {rep.n_groups} {groups} from "
          f"{rep.n_ap_bearings} AP-side bearings")
    if bearings and not rep.fixes:
        raise WirosError(f"no fix: {rep.reason}")
    n = write_fixes_csv(args.out, rep.fixes)
    mode = f"{args.mode}, odometry" if odom is not None else args.mode
    msg = (f"wiros localize: {n} fixes ({mode}) from {len(bearings)} bearings in {len(paths)} file(s), "
           f"{len(aps)} APs in {time.perf_counter() - t0:.1f} s -> {args.out}")
    if args.summary:
        k = write_summary_csv(args.summary, summarize(rep.fixes))
        msg += f"; {k} transmitter(s) -> {args.summary}"
    print(msg)
    return 0
