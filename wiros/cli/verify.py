"""``wiros verify RECORDING... --array ARRAY.yaml [--manifest RUNS.yaml] [--calibration CAL ...] [--poses POSES.csv
--tx X Y] [--rssi-threshold -65] [--out DIR]``: hardware bring-up checks -> DIR/report.html + DIR/summary.json.

See :mod:`wiros.verify` and docs/verify.md (manifest format, what each section needs)."""

from __future__ import annotations

import argparse


def register(sub) -> None:
    p = sub.add_parser("verify", help="bring-up checks: stability, calibration efficacy, accuracy, channel switching",
                       description="Read recordings (.pcap/.pcapng, rosbag2 .mcap/.db3/dir, ROS 1 .bag) and write "
                                   "DIR/report.html and DIR/summary.json. Without --manifest every recording is a "
                                   "stability and drive candidate, and a test run when --poses and --tx are given.")
    p.add_argument("recordings", nargs="*", metavar="RECORDING")
    p.add_argument("--manifest", default=None, help="YAML run list: role (stability, calibration, test, drive), "
                                                     "reset, poses, tx per recording (docs/verify.md)")
    p.add_argument("--array", default=None, help="receiver array YAML or preset (required unless in the manifest)")
    p.add_argument("--calibration", action="append", default=[], help="calibration file or directory (repeatable)")
    p.add_argument("--poses", default=None, help="CSV t,x,y,yaw of the receiver (map frame, yaw in rad)")
    p.add_argument("--tx", nargs=2, type=float, default=None, metavar=("X", "Y"), help="transmitter map position (m)")
    p.add_argument("--mac", default=None, help="transmitter to evaluate (default: the most frequent one)")
    p.add_argument("--mount-yaw-deg", type=float, default=0.0, help="array yaw relative to the robot")
    p.add_argument("--aps", default=None, help="aps.yaml with AP positions for the switching map")
    p.add_argument("--rssi-threshold", type=float, default=-65.0, help="bearing sections: drop frames below (dBm)")
    p.add_argument("--algorithms", default=None, help="comma-separated estimators for the accuracy section "
                                                      "(default: all registered)")
    p.add_argument("--bin-s", type=float, default=1.0, help="stability: initial time-bin width (s; doubles as needed)")
    p.add_argument("--max-frames", type=int, default=300,
                   help="bearing sections: frames kept per run and channel (evenly spread)")
    p.add_argument("--out", default="verify", help="output directory (default ./verify)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys
    from pathlib import Path

    from wiros.arrays import load_array
    from wiros.bearing.algorithms import ALGORITHMS
    from wiros.errors import ParameterError
    from wiros.verify import VerifyOptions, load_manifest, runs_from_args, verify

    if args.manifest:
        runset = load_manifest(args.manifest)
        if args.recordings:
            extra = runs_from_args(args.recordings, args.poses, args.tx, args.mac, args.calibration,
                                   args.mount_yaw_deg)
            runset.runs += extra.runs
        if args.calibration:
            for r in runset.runs:
                r.calibration = r.calibration or [Path(c) for c in args.calibration]
    elif args.recordings:
        runset = runs_from_args(args.recordings, args.poses, args.tx, args.mac, args.calibration, args.mount_yaw_deg)
    else:
        raise ParameterError("give recordings and/or --manifest")
    if args.aps:
        runset.aps = Path(args.aps)
    array_spec = args.array or runset.array
    if array_spec is None:
        raise ParameterError("--array is required (or 'array:' in the manifest)")
    algorithms = tuple(a.strip() for a in args.algorithms.split(",") if a.strip()) if args.algorithms else ALGORITHMS
    opts = VerifyOptions(rssi_threshold_dbm=args.rssi_threshold, algorithms=algorithms, bin_s=args.bin_s,
                         frames_per_group=args.max_frames, progress=not args.no_progress)
    summary = verify(runset, load_array(str(array_spec)), args.out, opts)
    for w in summary["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    done = [k for k, v in summary["sections"].items() if v]
    for name, ok in summary["sections"].items():
        if not ok:
            print(f"{name}: not rendered: " + ("; ".join(summary["notes"][name]) or "no input"), file=sys.stderr)
    print(f"sections: {', '.join(done) or 'none'} -> {Path(args.out) / 'report.html'}, "
          f"{Path(args.out) / 'summary.json'}")
    return 0 if done else 1
