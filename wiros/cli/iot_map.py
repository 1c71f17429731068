"""``wiros iot-map``: triangulate the transmitters a robot hears into a device map (CSV + optional HTML report)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("iot-map", help="map IoT devices from robot poses and robot-side bearings")
    p.add_argument("--poses", required=True, help="poses CSV t,x,y,yaw")
    p.add_argument("--bearings", required=True, help="bearings CSV")
    p.add_argument("--robot-id", required=True, help="rx_id of the robot's receiver")
    p.add_argument("--out", required=True, help="DEVICES CSV mac,x,y,sigma_x,sigma_y,n_bearings,status")
    p.add_argument("--report", default=None, help="HTML report path")
    p.add_argument("--truth", default=None, help="optional truth CSV mac,x,y (drawn in the report)")
    p.add_argument("--scene", default=None, help="simulator scene name or YAML: its walls are drawn in the report")
    p.add_argument("--config", default=None, help="iot mapper YAML (default: wiros/config/iot_mapper.yaml)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import csv
    from pathlib import Path

    from wiros.bearing.io import read_bearings_csv
    from iot_mapping.mapper import MapperConfig, map_devices, read_poses_csv, write_devices_csv

    from wiros.io import read_yaml
    from wiros.resources import packaged_config

    cfg_path = Path(args.config) if args.config else packaged_config("iot_mapper.yaml")
    data = read_yaml(cfg_path)
    cfg = MapperConfig.from_dict((data or {}).get("mapper"))
    poses = read_poses_csv(args.poses)
    devices = map_devices(poses, read_bearings_csv(args.bearings), args.robot_id, cfg)
    write_devices_csv(args.out, devices)
    if args.report:
        from iot_mapping.report import write_report

        truth = None
        if args.truth:
            with open(args.truth, newline="") as fh:
                truth = {r["mac"].lower(): (float(r["x"]), float(r["y"])) for r in csv.DictReader(fh)}
        walls = None
        if args.scene:
            from wiros.sim.scene import Scene

            walls = [(w.p0, w.p1) for w in Scene.load(args.scene).walls]
        write_report(args.report, poses, devices, truth, walls)
    n_ok = sum(d.status == "ok" for d in devices)
    print(f"wiros iot-map: {n_ok} resolved, {len(devices) - n_ok} unresolved -> {args.out}")
    return 0
