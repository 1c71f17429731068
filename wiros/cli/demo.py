"""``wiros demo [SCENARIO] [--duration S] [--out DIR] [--quick] [--view]``: the whole stack live on loopback, then
a report.

Starts one virtual router per AP and one on the robot (real sshd when possible, else paramiko), a CSI node per
router, the bearing nodes, the SLAM back end, the kidnapped localizer and the IoT mapper as separate processes under
the :mod:`wiros.launch` supervisor, records their topics, kidnaps the robot (after the loop has closed), stops
everything cleanly and writes ``OUT/SCENARIO/report.html``. See docs/demo.md.
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("demo", help="run the live end-to-end demo on loopback and write a report",
                              description=__doc__.split("\n\n")[0])
    p.add_argument("scenario", nargs="?", default="slam",
                   help="demo scenario (default: slam, the 194 m loop of the SLAM acceptance scene, 120 s; "
                        "office: a 64 m loop in 60 s)")
    p.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's, 120 for slam)")
    p.add_argument("--out", default="out", help="output directory (default: out)")
    p.add_argument("--quick", action="store_true", help="a few seconds of simulated time and fewer APs")
    p.add_argument("--config", help="demo config YAML (default: wiros/config/demo_SCENARIO.yaml)")
    p.add_argument("--verbose", action="store_true", help="print every process's output")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--view", action="store_true",
                   help="also serve the live view (`wiros view`) while the demo runs and print its address")
    p.add_argument("--view-port", type=int, default=8766, help="port of the live view (default: 8766; 0: any)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wiros.errors import ParameterError
    from wiros.demo.run import run_demo

    if args.duration is not None and not 1.0 <= args.duration <= 3600:
        raise ParameterError(f"--duration must be in [1, 3600] s, got {args.duration}")
    if not 0 <= args.view_port <= 65535:
        raise ParameterError(f"--view-port must be in [0, 65535], got {args.view_port}")
    res = run_demo(args.scenario, duration_s=args.duration, out=args.out, quick=args.quick, config_path=args.config,
                   progress=not args.no_progress, verbose=args.verbose, view=args.view, view_port=args.view_port)
    if res.leftover_pids:
        return 1
    return 1 if res.failure else 0
