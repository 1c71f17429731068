"""Simulator throughput in frames per CPU-second: 4x4, 80 MHz, all impairments on, one core.

The bench room (8 m x 6 m, reflecting walls, reflections up to second order) gives LoS + 12 reflections almost
everywhere: more paths than the issue's LoS + 8, so it is the harder case. The mean number of paths per frame is
printed with the table.

Cases (each a fresh window, so nothing is re-used between calls that the simulator would not re-use in service):

- static link: a static AP transmitting at 1000 Hz to a static AP (geometry cached), CSI + impairments;
- moving robot: the robot transmitting at 1000 Hz while driving (geometry traced for every frame);
- moving robot incl. encoding: as above, and every frame encoded to its 16 nexmon datagrams;
- router tick: as above at 200 Hz in 20 ms windows, the virtual router's emitter loop (4 frames per call).

Rates are CPU time (``time.process_time``, all threads of this process) because the machine is shared; BLAS is
pinned to one thread. Best of ``--repeat`` runs. ``--baseline COMMIT`` also runs the same cases, in a subprocess, on
the ``wiros`` package of that commit (``git archive`` into a temporary directory) and adds its column.
Writes its table into bench/RESULTS.md (replacing the previous simulator section) unless ``--no-write``.

Run: .venv/bin/python bench/bench_sim.py
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse       # noqa: E402
import datetime       # noqa: E402
import io             # noqa: E402
import json           # noqa: E402
import platform       # noqa: E402
import re             # noqa: E402
import subprocess     # noqa: E402
import sys            # noqa: E402
import tarfile        # noqa: E402
import tempfile       # noqa: E402
import time           # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Callable  # noqa: E402

import numpy as np    # noqa: E402

from wiros.sim import Scene, Simulator  # noqa: E402

try:
    from wiros.sim.engine import LOOKAHEAD_S  # noqa: E402
except ImportError:                            # an older wiros measured with --baseline
    LOOKAHEAD_S = 0.0

ROOM = {"name": "bench", "walls": [{"polygon": [[0, 0], [8, 0], [8, 6], [0, 6]], "reflection": -0.5}],
        "aps": [{"id": "rx", "position": [1, 1], "array": "square_0019", "rate_hz": 0},
                {"id": "tx", "position": [6, 4], "array": "square_0019", "rate_hz": 1000}],
        "robots": [{"id": "robot", "array": "square_0019", "rate_hz": 1000,
                    "trajectory": {"type": "waypoints", "points": [[2, 2], [6, 2], [6, 4]], "speed_mps": 0.5}}]}
SECTION = "## Channel simulator (bench/bench_sim.py)"
COMMAND = ".venv/bin/python bench/bench_sim.py"


def cpu_rate(step: Callable[[], int], n_min: int, repeat: int) -> float:
    """Best frames per CPU-second over ``repeat`` runs of at least ``n_min`` frames each."""
    best = 0.0
    for _ in range(repeat):
        n, c0 = 0, time.process_time()
        while n < n_min:
            n += step()
        best = max(best, n / (time.process_time() - c0))
    return best


def windows(fn: Callable[[float, float], int], width_s: float) -> Callable[[], int]:
    """``fn`` over successive, non-overlapping windows ``[t, t + width_s)``."""
    state = {"t": 0.0}

    def step() -> int:
        t = state["t"]
        state["t"] = t + width_s
        return fn(t, t + width_s)
    return step


def run(repeat: int, n_frames: int) -> tuple[list[tuple[str, float]], float]:
    sim = Simulator(Scene.from_dict(ROOM), seed=0)
    n_paths = np.mean([len(sim.paths("robot", "rx", t)) for t in np.arange(0.0, 60.0, 0.25)])
    rows = []
    sim.set_transmit("robot", 0)
    rows.append(("static link (geometry cached), CSI + impairments",
                 cpu_rate(windows(lambda a, b: len(sim.frames("rx", a, b)), 0.5), n_frames, repeat)))
    sim.set_transmit("tx", 0)
    sim.set_transmit("robot", 1000)
    rows.append(("moving robot (geometry traced for every frame)",
                 cpu_rate(windows(lambda a, b: len(sim.frames("rx", a, b)), 0.5), n_frames, repeat)))
    rows.append(("moving robot incl. encoding 16 nexmon datagrams per frame",
                 cpu_rate(windows(lambda a, b: len(sim.datagrams("rx", a, b)) // 16, 0.5), n_frames, repeat)))
    sim.set_transmit("robot", 200)
    rows.append(("router tick: moving robot at 200 Hz, 20 ms windows, incl. encoding",
                 cpu_rate(windows(lambda a, b: len(sim.datagrams("rx", a, b)) // 16, 0.02), n_frames // 2, repeat)))
    return rows, float(n_paths)


def write_results(text: str, path: Path) -> None:
    """Replace the simulator section of RESULTS.md (up to the next ``## `` heading), keeping the others."""
    old = path.read_text() if path.exists() else "# Benchmark results\n"
    pattern = re.compile(re.escape(SECTION) + r".*?(?=^## |\Z)", re.S | re.M)
    new = pattern.sub(lambda _: text, old, count=1) if pattern.search(old) else old.rstrip("\n") + "\n\n" + text
    path.write_text(new)


def baseline(commit: str, repeat: int, n_frames: int) -> list[float]:
    """The same cases on the ``wiros`` package of ``commit`` (extracted to a temporary directory that a subprocess
    puts first on its path)."""
    repo = Path(__file__).resolve().parent.parent
    archive = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", commit, "wiros"], check=True,
                             capture_output=True, timeout=120).stdout
    with tempfile.TemporaryDirectory() as tree:
        with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
            tar.extractall(tree, filter="data")
        env = {**os.environ, "PYTHONPATH": tree}
        out = subprocess.run([sys.executable, __file__, "--json", "--repeat", str(repeat), "--frames", str(n_frames)],
                             env=env, check=True, capture_output=True, text=True, timeout=3600).stdout
    return json.loads(out.strip().splitlines()[-1])["rates"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=3, help="runs per case, best kept")
    ap.add_argument("--frames", type=int, default=2000, help="frames per run")
    ap.add_argument("--baseline", metavar="COMMIT", help="also measure the wiros package of COMMIT (a 'before' column)")
    ap.add_argument("--json", action="store_true", help="print the rates as JSON only (used for --baseline)")
    ap.add_argument("--no-write", action="store_true", help="print only, do not update bench/RESULTS.md")
    args = ap.parse_args()
    rows, n_paths = run(args.repeat, args.frames)
    if args.json:
        print(json.dumps({"rates": [r for _, r in rows], "paths": n_paths}))
        return
    if args.baseline:
        before = baseline(args.baseline, args.repeat, args.frames)
        head = f"| case | before ({args.baseline}) | now | speed-up |\n|---|---|---|---|\n"
        table = "\n".join(f"| {name} | {b:,.0f} | {r:,.0f} | {r / b:.1f}x |" for (name, r), b in zip(rows, before))
    else:
        head = "| case | frames per CPU-second |\n|---|---|\n"
        table = "\n".join(f"| {name} | {r:,.0f} |" for name, r in rows)
    command = COMMAND + (f" --baseline {args.baseline}" if args.baseline else "")
    text = (f"{SECTION}\n\n"
            f"({datetime.date.today()}, {platform.machine()}, Python {sys.version.split()[0]}, numpy {np.__version__}, "
            f"one BLAS thread) 4x4, 80 MHz, LoS + reflections up to 2nd order in an 8 m x 6 m room "
            f"({n_paths:.1f} paths per frame on average, i.e. LoS + {n_paths - 1:.1f}), all impairments on. "
            f"Frames per CPU-second (`time.process_time`), best of {args.repeat} runs of >= {args.frames} frames:\n\n"
            f"{head}{table}\n\n"
            f"Target (issue): >= 2,000 frames per CPU-second on one core at LoS + 8 reflections, enough for 10 virtual "
            f"routers at 200 frames/s; this room has more paths, so it is the harder case. The router-tick row streams "
            f"short windows, which `Simulator.datagrams` serves from {LOOKAHEAD_S:g} s look-ahead batches.\n\n"
            f"Command: `{command}`\n\n")
    print(text)
    if not args.no_write:
        write_results(text, Path(__file__).resolve().parent / "RESULTS.md")


if __name__ == "__main__":
    main()
