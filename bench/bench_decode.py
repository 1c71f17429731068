"""Decoder throughput: wiros batch decode vs csiread (PyPI) on the same file, in the same run.

    .venv/bin/pip install -r requirements-bench.txt   # csiread, the peer
    .venv/bin/python bench/bench_decode.py [--repeat 100] [--record]

The bcm4366c0 example capture (293 datagrams, 80 MHz) is repeated to ~30,000 datagrams and written to a temporary
pcap; each decoder reads that file from disk to arrays. Also measures single-datagram streaming decode latency.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from wiros.csi.nexmon import decode_batch, decode_datagram  # noqa: E402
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


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=100)
    parser.add_argument("--runs", type=int, default=5)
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
    text = "\n".join(lines)
    print(text)
    if args.record:
        results = REPO / "bench" / "RESULTS.md"
        with results.open("a") as f:
            f.write("\n" + text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
