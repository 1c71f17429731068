"""``wiros localize``: robot fixes from AP-side bearings (kidnapped-robot snapshot fixes or a tracked path)."""

from __future__ import annotations

import argparse
import time

from wiros.bearing.io import read_bearings_csv


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("localize", help="localize the robot from AP-side bearings",
                              description="Write FIXES.csv (t,x,y,yaw,sigma_xy) from an APS YAML and a bearings CSV.")
    p.add_argument("--aps", required=True, help="APS YAML (aps: [{id, rx_id, mac, position, yaw_deg, array}])")
    p.add_argument("--bearings", required=True, help="bearings CSV")
    p.add_argument("--out", required=True, help="output FIXES CSV")
    p.add_argument("--mode", choices=("snapshot", "track"), default="snapshot")
    p.add_argument("--robot-id", default=None, help="robot MAC (AP-side txmac) / rx_id (robot-side); default: any")
    p.add_argument("--config", default=None, help="localizer YAML (default: wiros/config/localizer.yaml)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from kidnapped.aps import load_aps
    from kidnapped.config import LocalizerConfig
    from kidnapped.solver import localize, write_fixes_csv

    t0 = time.perf_counter()
    aps = load_aps(args.aps)
    bearings = read_bearings_csv(args.bearings)
    cfg = LocalizerConfig.from_yaml(args.config)
    fixes = localize(aps, bearings, args.mode, args.robot_id, cfg)
    n = write_fixes_csv(args.out, fixes)
    print(f"wiros localize: {n} fixes ({args.mode}) from {len(bearings)} bearings, {len(aps)} APs "
          f"in {time.perf_counter() - t0:.1f} s -> {args.out}")
    return 0
