"""Whole-process start-up time of ``wiros --help`` and ``wiros COMMAND --help`` (best of N), optionally beside an
older source tree of wiros in the same run (e.g. a ``git worktree`` of an earlier commit).

Usage: ``.venv/bin/python bench/bench_cli_startup.py [--base-tree DIR] [--runs 7]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
COMMANDS = (["--help"], ["decode", "--help"], ["bearings", "--help"], ["localize", "--help"], ["sim", "--help"],
            ["slam", "--help"])


def best_s(tree: Path, argv: list[str], runs: int) -> float:
    """Fastest of ``runs`` whole-process runs of the CLI in ``tree`` (its source first on sys.path)."""
    code = f"import sys; sys.path.insert(0, {str(tree)!r}); sys.argv = ['wiros'] + {argv!r}; " \
           "from wiros.cli import main; main()"
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", code], capture_output=True, check=True)
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base-tree", type=Path, default=None, help="an older wiros source tree to compare with")
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()
    trees = ([("base", args.base_tree)] if args.base_tree else []) + [("now", REPO)]
    res = {name: [best_s(tree, argv, args.runs) for argv in COMMANDS] for name, tree in trees}
    print("| command | " + " | ".join(f"{n} (s)" for n, _ in trees) + (" | ratio |" if len(trees) > 1 else " |"))
    print("|---" * (len(trees) + 1 + (len(trees) > 1)) + "|")
    for i, argv in enumerate(COMMANDS):
        cells = [f"{res[n][i]:.3f}" for n, _ in trees]
        ratio = f" | {res['base'][i] / res['now'][i]:.1f}x" if len(trees) > 1 else ""
        print(f"| `wiros {' '.join(argv)}` | " + " | ".join(cells) + ratio + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
