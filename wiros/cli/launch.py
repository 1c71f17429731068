"""``wiros launch CONFIG.yaml``: run a graph of processes (ROS nodes, virtual routers) from one YAML file.

Ctrl-C (SIGINT) or SIGTERM stops everything in reverse start order (SIGINT -> SIGTERM -> SIGKILL, bounded).
Exit status: 0 after a requested stop or --duration, 1 when a process failed, 2 for a bad launch file.
"""

from __future__ import annotations

import argparse
import sys
import tempfile


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("launch", help="run a graph of nodes and processes from a launch YAML file",
                              description="Start the processes of CONFIG in order (waiting for each to be ready), "
                                          "multiplex their output, and stop them all cleanly on Ctrl-C/SIGTERM.")
    p.add_argument("config", help="launch YAML file (schema: wiros/launch/config.py)")
    p.add_argument("--run-dir", help="working directory for params files, logs and ROS_HOME (default: a temp dir)")
    p.add_argument("--duration", type=float, help="stop after this many seconds (default: run until stopped)")
    p.add_argument("--set", action="append", default=[], metavar="VAR=VALUE",
                   help="override a ${VAR} of the file (repeatable)")
    p.add_argument("--quiet", action="store_true", help="do not print the processes' output (logs still written)")
    p.add_argument("--check", action="store_true", help="validate the file and print the commands, start nothing")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wiros.errors import ParameterError
    from wiros.launch import Supervisor, build_command, forward_signals, load_config
    from wiros.launch.errors import ProcessFailed, ReadinessTimeout

    variables = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ParameterError(f"--set {item!r} is not VAR=VALUE")
        variables[key] = value
    run_dir = args.run_dir or tempfile.mkdtemp(prefix="wiros-launch-")
    cfg = load_config(args.config, run_dir=run_dir, variables=variables)
    if args.check:
        from pathlib import Path
        for spec in cfg.processes:
            print(f"{spec.name}: {' '.join(build_command(spec, cfg, Path(run_dir)))}")
        return 0
    sup = Supervisor(cfg, run_dir, sink=None if args.quiet else sys.stdout)
    print(f"wiros launch: {cfg.name}: {len(cfg.processes)} processes, run dir {sup.run_dir}, "
          f"ROS_DOMAIN_ID={sup.ros_env['ROS_DOMAIN_ID']}", flush=True)
    with forward_signals(sup):
        try:
            sup.start()
        except (ProcessFailed, ReadinessTimeout) as exc:
            print(f"wiros launch: {exc}", file=sys.stderr)
            return 1
        rc = sup.run(duration_s=args.duration)
    if sup.failure:
        print(f"wiros launch: {sup.failure}", file=sys.stderr)
    left = sup.leftover_pids()
    if left:
        print(f"wiros launch: warning: processes still running: {left}", file=sys.stderr)
    return rc
