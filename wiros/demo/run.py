"""Run one demo: plan the graph, start it under the supervisor, record, stop cleanly, write the report."""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from wiros.demo.clock import hold_clock, open_clock, read_epoch, read_pacing, start_clock
from wiros.demo.graph import END_MARGIN_S, RECORDER_STATUS_TOPIC, build_graph
from wiros.demo.recorder import Recorder
from wiros.demo.scenario import DemoConfig, derive_scene


@dataclass
class DemoResult:
    out_dir: Path
    report: Path | None
    summary: dict
    leftover_pids: list[int]
    failure: str | None


def run_demo(scenario: str = "slam", *, duration_s: float | None = None, out: str | Path = "out",
             quick: bool = False, config_path: str | Path | None = None, progress: bool = True,
             verbose: bool = False, view: bool = False, view_port: int = 8766) -> DemoResult:
    """Run the demo of ``scenario``; returns where the report is and the summary numbers.

    ``view``: also start ``wiros view`` on ``view_port`` beside the graph (its own process, log in
    ``run/logs/view.log``), print its address, and stop it once the report is written; its CPU use goes into the
    summary (``view``)."""
    from wiros.launch import Supervisor, parse_config

    cfg = DemoConfig.load(scenario, config_path)
    if duration_s is None:
        duration_s = cfg.quick_duration_s if quick else cfg.duration_s
    out_dir = Path(out).resolve() / scenario     # children run in their own cwd: every path absolute
    if (out_dir / "run").exists():
        shutil.rmtree(out_dir / "run")
    scene = derive_scene(cfg, cfg.quick_max_aps if quick else cfg.max_aps)
    plan = build_graph(cfg, scene, out_dir, duration_s)
    launch = parse_config(plan.launch, str(out_dir / "launch.yaml"), config_dir=out_dir, run_dir=out_dir / "run")
    print(f"wiros demo {scenario}: {len(plan.routers)} virtual routers ({plan.ssh} SSH), "
          f"{len(launch.processes)} processes, {duration_s:g} s simulated; logs in {out_dir / 'run' / 'logs'}",
          flush=True)
    for key, why in plan.missing.items():
        print(f"wiros demo: {key} node not in the graph: {why}", flush=True)
    sup = Supervisor(launch, out_dir / "run", sink=sys.stdout if verbose else None)
    os.environ.update(sup.ros_env)        # the recorder joins the graph with the same isolation as the children
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    viewer = ViewProcess.start(plan, cfg.seed, out_dir / "run" / "logs" / "view.log", view_port) if view else None
    try:
        return _run(cfg, plan, sup, out_dir, duration_s, progress, viewer)
    finally:
        if viewer is not None:
            viewer.stop()


def _run(cfg, plan, sup, out_dir: Path, duration_s: float, progress: bool, viewer: ViewProcess | None) -> DemoResult:
    """Record the graph's run under ``sup`` and write the report (the rest of :func:`run_demo`)."""
    from wiros.launch import forward_signals

    rec = Recorder(sim_time=True, status_topic=RECORDER_STATUS_TOPIC,
                   scene_clock=lambda: open_clock(plan.registry)).start()
    failure = None
    t_wall0 = time.monotonic()
    with forward_signals(sup):
        try:
            _start_with_progress(sup, progress)
            _wait_subscribed(rec, plan)
            time.sleep(cfg.start_lead_s)
            start_clock(plan.registry)
            failure = _run_with_progress(sup, rec, plan.registry, duration_s, progress)
            if failure is None:
                hold_clock(plan.registry)
                _drain(rec, plan)
        except Exception as exc:  # noqa: BLE001 - every failure ends in a clean stop and a report saying why
            failure = f"{type(exc).__name__}: {exc}"
        finally:
            sup.stop()
            rec.stop()
            rec.finish()
    wall_s = time.monotonic() - t_wall0
    if failure is None and sup.failure:
        failure = sup.failure
    epoch = read_epoch(plan.registry)
    left = sup.leftover_pids()
    _dump_recording(rec.rec, out_dir / "run")
    from wiros.demo.report import analyse, print_summary, write_report
    print("wiros demo: analysing the run" + (f" (and replaying it offline under the {cfg.real_error_model} "
                                              "bearing-error model)" if cfg.real_error_model else ""),
          flush=True)
    analysis = analyse(cfg, plan, rec, epoch, duration_s, out_dir, failure=failure, wall_s=wall_s,
                       children=sup.children, recorder_error=rec.error, pacing=read_pacing(plan.registry))
    report = write_report(analysis, out_dir)
    print_summary(analysis)
    print(f"wiros demo: report {report}" + (f"; leftover processes {left}" if left else "; no process left behind"))
    summary = dict(analysis.summary, acceptance=[dict(zip(("criterion", "accepted", "this_run", "verdict"), row))
                                                 for row in analysis.acceptance],
                   fail_reasons=analysis.fail_reasons)
    if viewer is not None:
        summary["view"] = viewer.stop()
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return DemoResult(out_dir, report, analysis.summary, left, failure)


class ViewProcess:
    """``wiros view`` beside the demo: the scene's floor plan and truth (same seed and kidnap as the routers), the
    epoch from the registry. It only subscribes: nothing in the graph waits for it or paces on it."""

    def __init__(self, proc: subprocess.Popen | None, log: Path, url: str | None) -> None:
        self.proc, self.log, self.url = proc, log, url
        self.t0 = time.monotonic()
        self.usage: dict | None = None

    @classmethod
    def start(cls, plan, seed: int, log: Path, port: int, timeout_s: float = 30.0) -> "ViewProcess":
        """Start it and wait for its address (printed); a view that fails to start is reported, not fatal."""
        from wiros.view.app import ADDRESS_PREFIX

        log.parent.mkdir(parents=True, exist_ok=True)
        args = [sys.executable, "-m", "wiros", "view", "--port", str(port), "--scene", str(plan.scene_path),
                "--seed", str(seed), "--registry", str(plan.registry)]
        if plan.kidnap is not None:
            args += ["--kidnap", plan.kidnap.to_env()]
        with open(log, "w") as out:
            proc = subprocess.Popen(args, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env={**os.environ, "PYTHONUNBUFFERED": "1"}, start_new_session=True)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            text = log.read_text(errors="replace")
            line = next((ln for ln in text.splitlines() if ln.startswith(ADDRESS_PREFIX)), None)
            if line is not None:
                url = line[len(ADDRESS_PREFIX):].split(" ", 1)[0]
                print(f"wiros demo: live view at {url} (log {log})", flush=True)
                return cls(proc, log, url)
            if proc.poll() is not None:
                why = (text.strip().splitlines() or [f"exit code {proc.returncode}"])[-1]
                print(f"wiros demo: the live view did not start: {why}", flush=True)
                return cls(None, log, None)
            time.sleep(0.1)
        print(f"wiros demo: the live view printed no address in {timeout_s:g} s (log {log}); going on without it",
              flush=True)
        cls(proc, log, None).stop()
        return cls(None, log, None)

    def stop(self) -> dict | None:
        """Stop it (SIGINT, then SIGKILL); returns its CPU use, measured just before the stop (once)."""
        if self.proc is None or self.usage is not None:
            return self.usage
        wall_s = time.monotonic() - self.t0
        cpu_s = _cpu_s(self.proc.pid)
        for sig in (signal.SIGINT, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            try:
                os.killpg(self.proc.pid, sig)
                self.proc.wait(5.0)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass
        self.usage = {"url": self.url, "cpu_s": round(cpu_s, 2), "wall_s": round(wall_s, 1),
                      "cpu_frac_of_core": round(cpu_s / wall_s, 3) if wall_s > 0 else None}
        print(f"wiros demo: the live view used {cpu_s:.1f} s CPU in {wall_s:.0f} s "
              f"({100 * cpu_s / max(wall_s, 1e-9):.1f}% of one core)", flush=True)
        return self.usage


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a running process (Linux /proc; NaN elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def _dump_recording(r, run_dir: Path) -> None:
    """The recorded bearings and odometry as CSV (run/bearings.csv, run/odom.csv) for offline replay."""
    with open(run_dir / "bearings.csv", "w") as f:
        f.write("topic,t,rx_id,txmac,aoa_rad,sigma_rad,rssi_dbm,chan\n")
        for topic, rows in sorted(r.bearings.items()):
            for row in rows:
                f.write(",".join([topic, *(repr(v) if isinstance(v, float) else str(v) for v in row[:7])]) + "\n")
    with open(run_dir / "odom.csv", "w") as f:
        f.write("t,x,y,yaw\n")
        for row in r.odom.get("/odom", []):
            f.write(",".join(repr(float(v)) for v in row) + "\n")


def _bar_interval_s() -> float:
    # on a terminal the bar redraws in place; in a log file (CI, `make demo > log`) every redraw is a new line
    return 0.1 if sys.stderr.isatty() else 10.0


def _start_with_progress(sup, progress: bool) -> None:
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(sup.config.processes), desc="starting", unit="proc", leave=False,
                   mininterval=_bar_interval_s())
    orig = sup._emit

    def emit(child, line):
        orig(child, line)
        if bar is not None and line == "ready\n":
            bar.set_postfix_str(child.spec.name, refresh=False)
            bar.update(1)
    sup._emit = emit
    try:
        sup.start()
    finally:
        sup._emit = orig
        if bar is not None:
            bar.close()


def _wait_subscribed(rec: Recorder, plan, timeout_s: float = 15.0) -> None:
    """Until the recorder has subscribed to every receiver's CSI and bearing topics (it discovers them once a
    second): simulated time must not start before the recorder hears the first frames."""
    want = {f"/{r.radio}/csi" for r in plan.routers}
    if plan.nodes.get("bearing"):
        want |= {f"/{r.radio}/bearing_estimate" for r in plan.routers}
    deadline = time.monotonic() + timeout_s
    while not want <= rec.subscribed() and time.monotonic() < deadline and rec.error is None:
        time.sleep(0.1)


def _drain(rec: Recorder, plan, timeout_s: float = 10.0) -> None:
    """After the scene clock is held: until the recorder has every CSI frame the CSI nodes report published (their
    status comes every status period), so the report is computed from all of them."""
    deadline = time.monotonic() + timeout_s
    time.sleep(1.0)                       # one status period of every node after the hold
    while time.monotonic() < deadline:
        with rec.lock:
            behind = [r.radio for r in plan.routers
                      if rec.rec.csi_counts.get(f"/{r.radio}/csi", 0)
                      < rec.rec.status.get(f"/{r.radio}/status", {}).get("frames_published", 0)]
        if not behind:
            return
        time.sleep(0.2)


def _run_with_progress(sup, rec: Recorder, registry: Path, duration_s: float, progress: bool) -> str | None:
    """Monitor until simulated time reaches ``duration_s`` (plus the frame timeout); returns a failure or None.

    No wall-clock deadline on the scene itself (on a loaded machine the clock runs slower on purpose); only a
    clock that never starts or stops advancing for a minute is a failure."""
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=round(duration_s, 1), desc="simulating", unit="sim s", bar_format="{l_bar}{bar}| "
                   "{n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}] {postfix}", mininterval=_bar_interval_s())
    clock = open_clock(registry, timeout_s=10.0)
    if clock is None:
        return f"the scene clock did not appear in {registry}"
    stalled_since, last_t = time.monotonic(), -1.0
    last_draw = -float("inf")
    try:
        while not sup.stop_requested:
            msg = sup.poll()
            if msg is not None:
                sup.failure = msg
                return msg
            t_sim = clock.now_s()
            if t_sim > last_t:
                stalled_since, last_t = time.monotonic(), t_sim
            if bar is not None and time.monotonic() - last_draw >= bar.mininterval:
                last_draw = time.monotonic()
                with rec.lock:
                    n_csi = sum(rec.rec.csi_counts.values())
                    n_b = sum(len(v) for v in rec.rec.bearings.values())
                bar.n = round(min(max(t_sim, 0.0), duration_s), 1)
                bar.set_postfix_str(f"csi {n_csi}, bearings {n_b}", refresh=False)
                bar.refresh()
            if t_sim >= min(clock.end_s, duration_s + END_MARGIN_S) - 1e-9:
                return None
            if time.monotonic() - stalled_since > 60.0:
                return f"the scene clock stopped at {t_sim:.1f} s of {duration_s} s for a minute (a consumer hung?)"
            time.sleep(0.2)
        return "stopped by a signal" if sup.stop_requested else None
    finally:
        if bar is not None:
            bar.close()


__all__ = ["DemoResult", "ViewProcess", "run_demo"]
