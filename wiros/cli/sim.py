"""``wiros sim SCENARIO --out DIR``: generate a simulated dataset (see :mod:`wiros.sim.scenarios`)."""

from __future__ import annotations

import argparse


def _shipped_scenes() -> list[str]:
    """Names of the scenes shipped in wiros/sim/scenes (read from the package files; the simulator is not loaded)."""
    from importlib import resources

    return sorted(f.name[:-5] for f in (resources.files("wiros") / "sim" / "scenes").iterdir()
                  if f.name.endswith(".yaml"))


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("sim", help="simulate a scenario into captures, poses, odometry and ground truth",
                              description=f"Simulate a shipped scene ({', '.join(_shipped_scenes())}) or a scene "
                                          f"YAML file into DIR.")
    p.add_argument("scenario", help="shipped scene name or path of a scene YAML file")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds (default 20)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--bearing-errors", metavar="wiros_real|PATH.yaml", default=None,
                   help="also write bearings_model_<rx_id>.csv: the true AoAs with a real-data bearing error model "
                        "(wiros_real: fitted to the WiROS recording; see wiros.sim.bearing_errors)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wiros.sim.scenarios import generate

    summary = generate(args.scenario, args.out, duration_s=args.duration, seed=args.seed,
                       progress=not args.no_progress, bearing_errors=args.bearing_errors)
    for rx_id, n in summary["frames"].items():
        print(f"{rx_id}: {n} frames")
    print(f"wrote {summary['out']}")
    return 0
