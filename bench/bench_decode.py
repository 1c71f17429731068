"""Decoder throughput: wiros batch decode vs csiread (PyPI) on the same file, in the same run.

    .venv/bin/pip install -r requirements-bench.txt   # csiread, the peer
    .venv/bin/python bench/bench_decode.py [--repeat 100] [--process-repeat 300] [--base-tree DIR] [--record]

The bcm4366c0 example capture (293 datagrams, 80 MHz) is repeated to ~30,000 datagrams and written to a temporary
pcap; each decoder reads that file from disk to arrays. Also measures single-datagram streaming decode latency.

Whole process (as a user runs it): the capture repeated ``--process-repeat`` times (300: 87,900 datagrams), each
command a fresh subprocess, interleaved, best of ``--process-runs``, wall and CPU (user + sys) time:
``wiros decode --per-datagram FILE --out X.npz`` (csi (M, 256) complex128 + 11 metadata columns), csiread reading
the file, and csiread reading it then ``np.savez`` of its arrays (csi (M, 256) complex128 + 7 metadata columns: the
same work as wiros's). ``--base-tree`` adds ``wiros decode`` from an older source tree (e.g. ``git archive``). The
subprocesses load modules from bytecode, as an installed package does: a private PYTHONPYCACHEPREFIX, filled by one
untimed round (this checkout sets PYTHONDONTWRITEBYTECODE, which would recompile wiros on every run).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wiros.csi.nexmon import decode_datagram  # noqa: E402
from wiros.csi.nexmon_batch import decode_batch  # noqa: E402
from wiros.csi.pcap import read_udp, write_pcap  # noqa: E402


def best_of_interleaved(fns: list, n: int) -> list[float]:
    """Best CPU time of each function over ``n`` rounds, alternating them so machine noise hits all alike.

    Both decoders are single-threaded, so process CPU time is robust to other load on this shared machine."""
    best = [float("inf")] * len(fns)
    for _ in range(n):
        for i, fn in enumerate(fns):
            t0 = time.process_time()
            fn()
            best[i] = min(best[i], time.process_time() - t0)
    return best


CSIREAD_READ = """
import sys, csiread
r = csiread.Nexmon(sys.argv[1], chip="4366c0", bw=80)
r.read()
assert r.csi.shape[0] == int(sys.argv[3])
"""
CSIREAD_SAVE = CSIREAD_READ + """
import numpy as np
np.savez(sys.argv[2], csi=r.csi, core=r.core, nss=r.spatial, seq=r.seq, mac=r.src_addr, chanspec=r.chan_spec,
         chip=r.chip_version, t=r.sec + r.usec * 1e-6)
"""
WIROS_DECODE = "import sys; sys.path.insert(0, sys.argv.pop(1)); from wiros.cli import main; sys.exit(main())"


def run_process(argv: list[str], out: Path, env: dict[str, str]) -> tuple[float, float]:
    """(wall s, CPU s = user + sys) of one subprocess; ``out`` is removed first so every run writes a new file."""
    out.unlink(missing_ok=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def whole_process_rows(big: Path, n: int, runs: int, base_tree: Path | None) -> list[tuple[str, float, float]]:
    """Best-of-``runs`` (wall s, CPU s) per command, the commands interleaved round by round."""
    out = big.with_name("out.npz")
    commands: list[tuple[str, list[str]]] = []
    if base_tree is not None:
        commands.append((f"`wiros decode --per-datagram` ({base_tree.name} tree)",
                         [sys.executable, "-c", WIROS_DECODE, str(base_tree), "decode", "--per-datagram", str(big),
                          "--out", str(out)]))
    commands.append(("`wiros decode --per-datagram` (this tree)",
                     [sys.executable, "-c", WIROS_DECODE, str(REPO), "decode", "--per-datagram", str(big), "--out",
                      str(out)]))
    try:
        import csiread

        version = csiread.__version__
        commands.append((f"csiread {version}: `Nexmon.read()` only, nothing written",
                         [sys.executable, "-c", CSIREAD_READ, str(big), str(out), str(n)]))
        commands.append((f"csiread {version}: `Nexmon.read()` + `np.savez` of its arrays",
                         [sys.executable, "-c", CSIREAD_SAVE, str(big), str(out), str(n)]))
    except ImportError:
        print("csiread not installed (pip install -r requirements-bench.txt): wiros rows only")
    # as installed: modules load from bytecode (this checkout sets PYTHONDONTWRITEBYTECODE, which would make every
    # run recompile wiros from source); the bytecode goes to a private cache, written by one untimed round
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(big.with_name("pycache"))
    for _, argv in commands:
        run_process(argv, out, env)
    best = [(float("inf"), float("inf"))] * len(commands)
    for _ in range(runs):
        for i, (_, argv) in enumerate(commands):
            wall, cpu = run_process(argv, out, env)
            best[i] = (min(best[i][0], wall), min(best[i][1], cpu))
    out.unlink(missing_ok=True)
    return [(name, wall, cpu) for (name, _), (wall, cpu) in zip(commands, best)]


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=100)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--process-repeat", type=int, default=300, help="repeats for the whole-process rows (0: skip)")
    parser.add_argument("--process-runs", type=int, default=5)
    parser.add_argument("--base-tree", type=Path, default=None, help="an older wiros source tree for a 'before' row")
    parser.add_argument("--record", action="store_true", help="append the result to bench/RESULTS.md")
    args = parser.parse_args()
    data = Path(os.environ.get("WIROS_DATA", REPO.parent / "shared" / "data"))
    src = data / "nexmon" / "example_4366c0.pcap"
    if not src.is_file():
        print(f"skipped: {src} not found; set WIROS_DATA")
        return 0
    records = read_udp(src)
    payloads = records.payloads * args.repeat
    with tempfile.TemporaryDirectory() as tmp:
        big = Path(tmp) / "big.pcap"
        write_pcap(big, [(i * 1e-3, p) for i, p in enumerate(payloads)])
        n = len(payloads)

        def wiros_batch():
            r = read_udp(big)
            batches, _ = decode_batch(r)
            assert len(batches[256]) == n

        fns, names = [wiros_batch], ["wiros decode_batch (read + decode, complex128)"]
        try:
            import csiread

            def csiread_nexmon():
                reader = csiread.Nexmon(str(big), chip="4366c0", bw=80)
                with contextlib.redirect_stdout(io.StringIO()):
                    reader.read()
                assert reader.csi.shape[0] == n

            fns.append(csiread_nexmon)
            names.append(f"csiread {csiread.__version__} Nexmon.read (complex128)")
        except ImportError:
            names.append("csiread (not installed: pip install -r requirements-bench.txt)")
        times = best_of_interleaved(fns, args.runs)
        rows = [(name, n / t) for name, t in zip(names, times)]
        if len(names) > len(fns):
            rows.append((names[-1], float("nan")))
        process_rows: list[tuple[str, float, float]] = []
        if args.process_repeat > 0:
            big_process = Path(tmp) / "process.pcap"
            n_process = len(records.payloads) * args.process_repeat
            write_pcap(big_process, [(i * 1e-3, p) for i, p in
                                     enumerate(records.payloads * args.process_repeat)])
            process_mb = big_process.stat().st_size / 1e6
            load_before = os.getloadavg()
            process_rows = whole_process_rows(big_process, n_process, args.process_runs, args.base_tree)
            load_after = os.getloadavg()

    lat = []
    for i in range(20000):
        p = payloads[i % len(records.payloads)]
        t0 = time.perf_counter()
        decode_datagram(p)
        lat.append(time.perf_counter() - t0)
    median_us = statistics.median(lat) * 1e6
    p99_us = float(np.percentile(lat, 99) * 1e6)

    ratio = rows[0][1] / rows[1][1] if len(rows) > 1 and rows[1][1] == rows[1][1] else float("nan")
    lines = [f"## Decoder throughput, bench/bench_decode.py ({time.strftime('%Y-%m-%d')}, {platform.processor() or platform.machine()}, "
             f"Python {platform.python_version()}, numpy {np.__version__})", "",
             f"Command: `.venv/bin/python bench/bench_decode.py --repeat {args.repeat}` "
             f"({n} bcm4366c0 80 MHz datagrams, best of {args.runs})", "",
             "| decoder | datagrams per CPU-second |", "|---|---|"]
    lines += [f"| {name} | {rate:,.0f} |" for name, rate in rows]
    lines += ["", f"wiros / csiread throughput ratio: **{ratio:.2f}x**. "
              f"Streaming `decode_datagram` latency: median **{median_us:.1f} us**, p99 {p99_us:.1f} us "
              "(target: median < 30 us).", ""]
    if process_rows:
        lines += [f"Whole process, `.venv/bin/python bench/bench_decode.py --process-repeat {args.process_repeat}"
                  f"{' --base-tree ' + str(args.base_tree) if args.base_tree else ''}` ({n_process:,} datagrams, "
                  f"{process_mb:.0f} MB pcap in the page cache; each command a fresh "
                  f"subprocess, interleaved, best of {args.process_runs}; load average {load_before[0]:.1f} before, "
                  f"{load_after[0]:.1f} after, {os.cpu_count()} CPUs):", "",
                  "| command | wall s | CPU s (user + sys) |", "|---|---|---|"]
        lines += [f"| {name} | {wall:.2f} | {cpu:.2f} |" for name, wall, cpu in process_rows]
        wiros_now = next(r for r in process_rows if "(this tree)" in r[0])
        for name, wall, cpu in process_rows:
            if name.startswith("csiread"):
                lines.append(f"- wiros / {name.split(': ', 1)[1]}: wall {wiros_now[1] / wall:.2f}x, "
                             f"CPU {wiros_now[2] / cpu:.2f}x (below 1: wiros faster)")
        lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.record:
        results = REPO / "bench" / "RESULTS.md"
        with results.open("a") as f:
            f.write("\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
