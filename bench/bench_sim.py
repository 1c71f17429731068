"""Simulator throughput: 4x4, 80 MHz, LoS + 8 reflections, all impairments on. Appends to bench/RESULTS.md.

Run: .venv/bin/python bench/bench_sim.py
"""

from __future__ import annotations

import platform
import sys
import time
from pathlib import Path

import numpy as np

from wiros.sim import Scene, Simulator

ROOM = {"name": "bench", "walls": [{"polygon": [[0, 0], [8, 0], [8, 6], [0, 6]], "reflection": -0.5}],
        "aps": [{"id": "rx", "position": [1, 1], "array": "square_0019", "rate_hz": 0},
                {"id": "tx", "position": [6, 4], "array": "square_0019", "rate_hz": 1000}],
        "robots": [{"id": "robot", "array": "square_0019", "rate_hz": 1000,
                    "trajectory": {"type": "waypoints", "points": [[2, 2], [6, 2], [6, 4]], "speed_mps": 0.5}}]}


def rate(fn, n_min: int = 2000) -> float:
    n, t0 = 0, time.perf_counter()
    while n < n_min:
        n += fn()
    return n / (time.perf_counter() - t0)


def main() -> None:
    sim = Simulator(Scene.from_dict(ROOM), seed=0)
    n_paths = len(sim.paths("tx", "rx", 0.0))
    sim.set_transmit("robot", 0)
    win = [0.0]

    def frames_static() -> int:
        w = win[0]
        win[0] += 0.5
        return len(sim.frames("rx", w, w + 0.5))

    static = rate(frames_static)
    sim.set_transmit("tx", 0)
    sim.set_transmit("robot", 1000)
    win[0] = 0.0
    moving = rate(frames_static)
    win[0] = 0.0
    dg = rate(lambda: len(sim.datagrams("rx", win.__setitem__(0, win[0] + 0.1) or win[0] - 0.1, win[0])) // 16, 500)
    cmd = "  .venv/bin/python bench/bench_sim.py"
    text = (f"\n## Channel simulator (bench/bench_sim.py)\n\n"
            f"4x4, 80 MHz, LoS + {n_paths - 1} reflections, all impairments on, one process "
            f"({platform.processor() or platform.machine()}, Python {sys.version.split()[0]}, numpy {np.__version__}):\n\n"
            f"| case | frames/s |\n|---|---|\n"
            f"| static link (geometry cached), CSI + impairments | {static:,.0f} |\n"
            f"| moving robot (ray tracing every frame) | {moving:,.0f} |\n"
            f"| moving robot incl. encoding 16 nexmon datagrams | {dg:,.0f} |\n\nReproduce:\n\n{cmd}\n")
    print(text)
    with (Path(__file__).resolve().parent / "RESULTS.md").open("a") as f:
        f.write(text)


if __name__ == "__main__":
    main()
