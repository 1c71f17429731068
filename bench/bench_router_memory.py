"""Memory of ONE live virtual router (issue #8): RSS slope, threads and glibc heap over a bounded run.

The router runs in a child process (this file with ``--child``; the same :class:`wiros.sim.router.RouterProcess`
setup as ``bench/load/router_proc.py``: no SSH, channel simulator, configured over its control socket). It hears one
4x4 AP at ``--rate`` frames/s on 36/80 MHz (16 datagrams per frame) and sends them over loopback to a UDP sink socket
in this process that only drains. Every ``--sample-s`` this process reads the child's RSS (``/proc/PID/statm``),
thread count (``/proc/PID/status``) and CPU time; the child logs glibc's ``mallinfo2`` (bytes in use vs free in the
heap, over all arenas), its Python thread count and the tracemalloc total when tracing. Slopes (least squares) are
taken after ``--warmup-s``.

A busy machine (the load bench: 10 live routers, CSI nodes and a bearing node on 2 cores, load average ~18) is
emulated without burning CPU by ``--stall-ms P --stall-duty D``: this process SIGSTOPs the router for the fraction D
of random cycles of about P ms, so it gets 1 - D of the wall time. At 200 frames/s the router needs ~14 % of a
core; with D = 0.92 it falls behind the scene clock, which is what made its RSS grow (issue #8, bench/RESULTS.md).

Variants, each its own child process, run one after another (never in parallel):

* ``baseline``: as the load bench runs it;
* ``arena1`` / ``arena2``: env ``MALLOC_ARENA_MAX=1`` / ``2``;
* ``trim``: the child calls ``malloc_trim(0)`` (ctypes) every ``--trim-s``;
* ``tracemalloc``: the child traces Python allocations of all threads; the top 15 lines of the snapshot diff
  (end of warm-up -> end) are printed.

Run: .venv/bin/python bench/bench_router_memory.py --duration 120 --stall-ms 100 --stall-duty 0.92 \
         --variants baseline,arena1,arena2,trim,tracemalloc
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import ctypes.util
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
DATAGRAMS_PER_FRAME = 16
VARIANTS = ("baseline", "arena1", "arena2", "trim", "tracemalloc")
ROUTER_ADDRESS = "127.0.0.2"


def scene_yaml(rate_hz: float, robots: int = 1) -> str:
    """The load bench's scene (``bench/bench_load.py``): a static 4x4 AP at ``rate_hz`` on 36/80 MHz and ``robots``
    receivers r1..rN on 127.0.0.2...; the router under test is r1."""
    lines = [
        "name: router-memory-bench",
        "walls:",
        "  - {polygon: [[0, 0], [8, 0], [8, 6], [0, 6]], reflection: -0.3}",
        "aps:",
        '  - {id: ap, mac: "02:00:00:00:01:01", position: [4, 4], array: square_0019, channel: 36, bw_mhz: 80, '
        f"rate_hz: {rate_hz}, ssid: load}}",
        "robots:"]
    for i in range(robots):
        x, y = 2.0 + 0.5 * (i % 5), 1.0 + 1.0 * (i // 5)
        lines.append(f'  - {{id: r{i + 1}, mac: "02:00:00:00:00:{i + 1:02x}", array: rtac86u_ula, '
                     f"rx_id: 127.0.0.{i + 2}, trajectory: {{type: static, pose: [{x}, {y}, 90]}}}}")
    return "\n".join(lines + [""])


# ---------------------------------------------------------------------------------------------------------------
# Child: the router process, instrumented

class _MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name) if name else None


def mallinfo(libc: ctypes.CDLL | None) -> dict:
    """glibc heap totals over all arenas in MB: ``in_use`` (allocated), ``free`` (held, not in use), ``mmap``."""
    if libc is None or not hasattr(libc, "mallinfo2"):
        return {}
    libc.mallinfo2.restype = _MallInfo2
    mi = libc.mallinfo2()
    return {"in_use_mb": mi.uordblks / 1e6, "free_mb": mi.fordblks / 1e6, "mmap_mb": mi.hblkhd / 1e6,
            "arena_mb": mi.arena / 1e6}


def child_main(a: argparse.Namespace) -> int:
    """Run one router until SIGTERM; log stats to ``STATE/stats.jsonl``; SIGUSR1 marks the end of the warm-up."""
    import gc
    import tracemalloc

    if a.variant == "tracemalloc":
        tracemalloc.start(1)
    from wiros.sim.router import RouterProcess, RouterProcessConfig

    stop, mark = threading.Event(), threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGUSR1, lambda *_: mark.set())
    libc = _libc()
    state = Path(a.state_dir)
    cfg = RouterProcessConfig(router_id="r1", address=ROUTER_ADDRESS, udp_dest=a.udp_dest, scene=a.scene, ssh="none",
                              state_dir=str(state), registry=str(state / "registry"))
    proc = RouterProcess(cfg)
    if a.max_lag_s is not None:
        proc.emitter.max_lag_s = a.max_lag_s          # read by the emitter every tick
    (state / "info.json.tmp").write_text(json.dumps(proc.info()))
    (state / "info.json.tmp").replace(state / "info.json")
    snap0 = None
    log = (state / "stats.jsonl").open("w")
    t_start = time.monotonic()
    next_trim = t_start + a.trim_s
    try:
        for _ in range(int(3600 / min(a.sample_s, a.trim_s)) + 1):     # bounded: the parent kills us long before
            if stop.wait(min(a.sample_s, a.trim_s) if a.variant == "trim" else a.sample_s):
                break
            now = time.monotonic()
            if a.variant == "trim" and now >= next_trim and libc is not None:
                libc.malloc_trim(0)
                next_trim = now + a.trim_s
            if mark.is_set() and snap0 is None and a.variant == "tracemalloc":
                snap0 = tracemalloc.take_snapshot()
            row = {"t": now - t_start, "sim_t": proc.emitter.sim_time(), "sent": proc.emitter.sent,
                   "skipped_s": getattr(proc.emitter, "skipped_s", 0.0), "py_threads": threading.active_count(),
                   "gc_objects": len(gc.get_objects()), **mallinfo(libc)}
            if tracemalloc.is_tracing():
                row["traced_mb"] = tracemalloc.get_traced_memory()[0] / 1e6
            log.write(json.dumps(row) + "\n")
            log.flush()
    finally:
        proc.emitter.close()
        sent = proc.emitter.sent
        report: dict = {"sent": sent, "mallinfo": mallinfo(libc), "skipped_s": getattr(proc.emitter, "skipped_s", None),
                        "skips": getattr(proc.emitter, "skips", None)}
        if snap0 is not None:
            snap1 = tracemalloc.take_snapshot()
            filt = [tracemalloc.Filter(False, tracemalloc.__file__)]
            diff = snap1.filter_traces(filt).compare_to(snap0.filter_traces(filt), "lineno")
            report["tracemalloc_top"] = [str(d) for d in diff[:15]]
            report["tracemalloc_growth_kb"] = sum(d.size_diff for d in diff) / 1e3
        proc.close()
        log.close()
        (state / "report.json").write_text(json.dumps(report))
    return 0


# ---------------------------------------------------------------------------------------------------------------
# Parent: sink, sampling, slopes

def proc_sample(pid: int) -> dict | None:
    """RSS MB, thread count and CPU seconds of a process, or None when it is gone."""
    try:
        rss_pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
        status = Path(f"/proc/{pid}/status").read_text()
        stat = Path(f"/proc/{pid}/stat").read_text()
    except (OSError, ValueError, IndexError):
        return None
    threads = next((int(line.split()[1]) for line in status.splitlines() if line.startswith("Threads:")), -1)
    fields = stat[stat.rindex(")") + 2:].split()
    return {"rss_mb": rss_pages * PAGE / 1e6, "threads": threads,
            "cpu_s": (int(fields[11]) + int(fields[12])) / CLK_TCK}


def smaps_summary(pid: int) -> dict:
    """RSS of the [heap] mapping vs other anonymous mappings (per-thread malloc arenas live in the latter)."""
    heap = anon = 0
    n_anon = 0
    name = ""
    try:
        text = Path(f"/proc/{pid}/smaps").read_text()
    except OSError:
        return {}
    for line in text.splitlines():
        parts = line.split()
        if parts and "-" in parts[0] and len(parts) >= 5 and not parts[0].endswith(":"):
            name = parts[5] if len(parts) > 5 else ""
            if not name:
                n_anon += 1
        elif parts and parts[0] == "Rss:":
            kb = int(parts[1])
            if name == "[heap]":
                heap += kb
            elif not name:
                anon += kb
    return {"heap_rss_mb": heap / 1e3, "anon_rss_mb": anon / 1e3, "anon_mappings": n_anon}


def slope_per_min(t: list[float], y: list[float]) -> float:
    if len(t) < 3:
        return float("nan")
    return float(np.polyfit(np.asarray(t), np.asarray(y), 1)[0]) * 60


class Staller:
    """Emulates a busy machine without using CPU: cycles of random length 0.5..1.5 x ``period_ms`` in which the
    child is SIGSTOPped for the fraction ``duty`` and runs for the rest (the scheduler giving it a share of the CPU).
    Always leaves it running."""

    def __init__(self, pid: int, period_ms: float, duty: float, seed: int = 1) -> None:
        import random
        self.pid, self.period_s, self.duty = pid, period_ms / 1e3, duty
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self.stalls = 0
        self._thread = threading.Thread(target=self._run, daemon=True, name="staller")
        self._thread.start()

    def _run(self) -> None:
        while True:
            period = self.period_s * self._rng.uniform(0.5, 1.5)
            if self._stop.wait(period * (1 - self.duty)):
                return
            try:
                os.kill(self.pid, signal.SIGSTOP)
                self._stop.wait(period * self.duty)
            except ProcessLookupError:
                return
            finally:
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.pid, signal.SIGCONT)
            self.stalls += 1

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGCONT)


class Sink:
    """A UDP socket on 127.0.0.1 that counts and discards what arrives (a daemon thread, bounded waits)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.port = self.sock.getsockname()[1]
        self.received = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="sink")
        self._thread.start()

    def _run(self) -> None:
        buf = bytearray(2048)
        while not self._stop.is_set():
            try:
                self.sock.recv_into(buf)
                self.received += 1
            except socket.timeout:
                continue
            except OSError:
                return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


def run_variant(variant: str, a: argparse.Namespace) -> dict:
    """One bounded run of one variant in its own child process; returns the measurements."""
    from wiros.csi.router_commands import configure_command
    from wiros.sim.control import ControlClient

    tmp = Path(tempfile.mkdtemp(prefix=f"wiros-rmem-{variant}-"))
    scene = tmp / "scene.yaml"
    scene.write_text(scene_yaml(a.rate, a.robots))
    state = tmp / "state"
    state.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT), OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               PYTHONUNBUFFERED="1")
    env.pop("MALLOC_ARENA_MAX", None)
    if variant in ("arena1", "arena2"):
        env["MALLOC_ARENA_MAX"] = variant[-1]
    sink = Sink()
    argv = [sys.executable, str(Path(__file__).resolve()), "--child", "--variant", variant, "--scene", str(scene),
            "--state-dir", str(state), "--udp-dest", f"127.0.0.1:{sink.port}", "--sample-s", str(a.sample_s),
            "--trim-s", str(a.trim_s)] + ([] if a.max_lag_s is None else ["--max-lag-s", str(a.max_lag_s)])
    log = (tmp / "child.log").open("w")
    child = subprocess.Popen(argv, env=env, cwd=str(ROOT), stdout=log, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
    log.close()
    hard_deadline = time.monotonic() + a.duration + 120
    rows: list[dict] = []
    result: dict = {"variant": variant, "rate_hz": a.rate, "duration_s": a.duration, "stall_ms": a.stall_ms,
                    "stall_duty": a.stall_duty,
                    "logs": str(tmp)}
    staller: Staller | None = None
    try:
        while not (state / "info.json").exists():
            if child.poll() is not None or time.monotonic() > hard_deadline:
                raise RuntimeError(f"router did not start: {(tmp / 'child.log').read_text()[-2000:]}")
            time.sleep(0.1)
        info = json.loads((state / "info.json").read_text())
        with ControlClient(info["control"], timeout_s=30) as ctl:
            res = ctl.exec(command=configure_command(36, 80))
        if res["rc"] != 0:
            raise RuntimeError(f"configure failed: {res}")
        if a.stall_ms > 0:
            staller = Staller(child.pid, a.stall_ms, a.stall_duty)
        t0 = time.monotonic()
        marked = False
        for _ in range(int(a.duration / a.sample_s) + 2):
            now = time.monotonic() - t0
            s = proc_sample(child.pid)
            if s is None or now > a.duration or time.monotonic() > hard_deadline:
                break
            rows.append({"t": now, **s})
            if not marked and now >= a.warmup_s:
                os.kill(child.pid, signal.SIGUSR1)
                marked = True
            time.sleep(max(0.0, t0 + len(rows) * a.sample_s - time.monotonic()))
        if staller is not None:
            staller.close()
            result["stalls"] = staller.stalls
        result["smaps_end"] = smaps_summary(child.pid)
        child.send_signal(signal.SIGTERM)
        child.wait(timeout=30)
    finally:
        if staller is not None:
            staller.close()
        if child.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.pid, signal.SIGKILL)
            child.wait(timeout=5)
        sink.close()
    report = json.loads((state / "report.json").read_text()) if (state / "report.json").exists() else {}
    stats = [json.loads(line) for line in (state / "stats.jsonl").read_text().splitlines() if line.strip()] \
        if (state / "stats.jsonl").exists() else []
    warm = [r for r in rows if r["t"] >= a.warmup_s]
    tw = [r["t"] for r in warm]
    result.update(
        samples=len(rows), rss_first_mb=round(warm[0]["rss_mb"], 1) if warm else None,
        rss_last_mb=round(warm[-1]["rss_mb"], 1) if warm else None,
        rss_slope_mb_per_min=round(slope_per_min(tw, [r["rss_mb"] for r in warm]), 2),
        threads=sorted({r["threads"] for r in rows}),
        threads_over_time=[(round(r["t"]), r["threads"]) for r in rows[::max(1, len(rows) // 8)]],
        rss_over_time=[(round(r["t"]), round(r["rss_mb"], 1)) for r in rows[::max(1, len(rows) // 12)]],
        cpu_pct=round(100 * (rows[-1]["cpu_s"] - rows[0]["cpu_s"]) / max(1e-6, rows[-1]["t"] - rows[0]["t"]), 1)
        if len(rows) > 1 else None,
        sent=report.get("sent"), frames_sent=None if report.get("sent") is None
        else round(report["sent"] / DATAGRAMS_PER_FRAME), sink_received=sink.received,
        skipped_s=None if report.get("skipped_s") is None else round(report["skipped_s"], 1), skips=report.get("skips"))
    sw = [r for r in stats if r["t"] >= a.warmup_s + 2]   # child clock starts before configure; ~2 s earlier
    if len(sw) >= 3:
        ts = [r["t"] for r in sw]
        for key in ("in_use_mb", "free_mb", "mmap_mb", "traced_mb", "gc_objects"):
            if key in sw[0]:
                result[f"{key}_slope_per_min"] = round(slope_per_min(ts, [r[key] for r in sw]), 3)
        result["py_threads"] = sorted({r["py_threads"] for r in stats})
        result["mallinfo_end"] = {k: round(v, 1) for k, v in report.get("mallinfo", {}).items()}
    moving = [r for r in stats if r["sent"] > 0]
    if len(moving) >= 2:   # how far the emitter fell behind the scene clock: sim time passed - sent - dropped
        first, last = moving[0], moving[-1]
        result["lag_end_s"] = round((last["sim_t"] - first["sim_t"]) - (last["skipped_s"] - first["skipped_s"])
                                    - (last["sent"] - first["sent"]) / (a.rate * DATAGRAMS_PER_FRAME), 2)
    if "tracemalloc_top" in report:
        result["tracemalloc_growth_kb"] = round(report["tracemalloc_growth_kb"], 1)
        result["tracemalloc_top"] = report["tracemalloc_top"]
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=120.0, help="seconds of streaming per variant (max 900)")
    ap.add_argument("--rate", type=float, default=200.0, help="AP frames/s")
    ap.add_argument("--sample-s", type=float, default=2.0)
    ap.add_argument("--warmup-s", type=float, default=10.0)
    ap.add_argument("--trim-s", type=float, default=1.0, help="malloc_trim period of the trim variant")
    ap.add_argument("--robots", type=int, default=1, help="receivers in the scene (the load bench has 10)")
    ap.add_argument("--stall-ms", type=float, default=0.0,
                    help="emulate a busy machine: SIGSTOP/SIGCONT cycles of about this period (0: off)")
    ap.add_argument("--stall-duty", type=float, default=0.5,
                    help="fraction of each stall cycle the router is stopped (0.9: it gets 10%% of the wall time)")
    ap.add_argument("--max-lag-s", type=float, help="override the emitter's max_lag_s (backlog dropped beyond it)")
    ap.add_argument("--variants", default="baseline", help=f"comma-separated, of {', '.join(VARIANTS)}")
    ap.add_argument("--json", help="also write the results here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--variant", default="baseline", help=argparse.SUPPRESS)
    ap.add_argument("--scene", help=argparse.SUPPRESS)
    ap.add_argument("--state-dir", help=argparse.SUPPRESS)
    ap.add_argument("--udp-dest", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        return child_main(a)
    variants = [v.strip() for v in a.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not 0 < a.duration <= 900 or not 0 < a.rate <= 1000 or a.warmup_s >= a.duration \
            or not 1 <= a.robots <= 50 or not 0 <= a.stall_duty < 1:
        ap.error(f"variants of {VARIANTS} (got {bad}); duration in (0, 900], rate in (0, 1000], warm-up < duration, "
                 "robots in 1..50, stall duty in [0, 1)")
    results = []
    for v in variants:
        r = run_variant(v, a)
        results.append(r)
        print(json.dumps({k: x for k, x in r.items() if k != "tracemalloc_top"}), flush=True)
        for line in r.get("tracemalloc_top", []):
            print("   ", line)
    print("\n| variant | stall | frames sent | lag at end (s) | backlog dropped (s) | RSS after warm-up -> end (MB) | "
          "RSS slope MB/min | heap in-use / free slope MB/min | threads | CPU % |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in results:
        stall = f"{r['stall_ms']:g} ms x {r['stall_duty']:g}" if r["stall_ms"] else "-"
        dropped = "-" if r.get("skipped_s") is None else r["skipped_s"]
        print(f"| {r['variant']} | {stall} | {r['frames_sent']} | {r.get('lag_end_s', '-')} | {dropped} | "
              f"{r['rss_first_mb']} -> {r['rss_last_mb']} | "
              f"{r['rss_slope_mb_per_min']} | {r.get('in_use_mb_slope_per_min', '-')} / "
              f"{r.get('free_mb_slope_per_min', '-')} | {','.join(map(str, r['threads']))} | {r['cpu_pct']} |")
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
