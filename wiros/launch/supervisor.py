"""The process supervisor behind ``wiros launch``: start a graph in order, multiplex its output, stop it cleanly.

- Start: processes in config order; each one waits for its readiness conditions (log line, UDP/TCP port, file,
  delay) before the next starts. A process that exits or times out while starting stops what was started.
- Run: the monitor notices exits; a process with a respawn budget is restarted, a required one ends the run.
- Stop: reverse start order; per process its stop signal (SIGINT) to its process group, then SIGTERM, then SIGKILL,
  each step bounded. Every child runs in its own session; descendants are tracked from /proc (also those that start
  their own session, like the virtual router's sshd) and any that survive their parent are killed, so nothing is
  left behind.
- Output: each line of each child's stdout/stderr goes to ``<log_dir>/<name>.log`` and, prefixed with the process
  name, to the sink (default: this process's stdout). The last lines are kept for error messages.
"""

from __future__ import annotations

import contextlib
import os
import random
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

import yaml

from wiros.launch.config import LaunchConfig, ProcessSpec, Readiness
from wiros.launch.errors import LaunchError, ProcessFailed, ReadinessTimeout
from wiros.procs import descendants, process_table

TAIL_LINES = 200
POLL_S = 0.05
KILL_WAIT_S = 2.0


# ------------------------------------------------------------------------------------------------------------------
# /proc helpers

def alive(pid: int, start_time: int | None = None) -> bool:
    """Whether ``pid`` runs (and is the same process: same start time) and is not a zombie."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            stat = fh.read()
    except OSError:
        return False
    rest = stat[stat.rindex(")") + 2:].split()
    if rest[0] == "Z":
        return False
    return start_time is None or int(rest[19]) == start_time


def udp_port_bound(port: int, host: str = "127.0.0.1") -> bool:
    """Whether some socket is bound on UDP ``port`` at ``host`` or the wildcard (from /proc/net/udp)."""
    wanted = {f"{int.from_bytes(socket.inet_aton(host), 'little'):08X}", "00000000"}
    try:
        lines = Path("/proc/net/udp").read_text().splitlines()[1:]
    except OSError:
        return False
    for line in lines:
        parts = line.split()
        if len(parts) > 1:
            addr, _, hexport = parts[1].partition(":")
            if int(hexport, 16) == port and addr in wanted:
                return True
    return False


def tcp_port_open(port: int, host: str = "127.0.0.1") -> bool:
    """Whether a TCP connect to (host, port) succeeds."""
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


# ------------------------------------------------------------------------------------------------------------------
# Environment and command lines

def ros_environment(config: LaunchConfig, run_dir: Path, base: dict[str, str] | None = None,
                    domain_id: int | None = None) -> dict[str, str]:
    """The ROS isolation variables every child gets (see :mod:`wiros.launch.config`)."""
    base = dict(os.environ if base is None else base)
    ros = config.ros
    if "domain_id" in ros:
        dom = int(ros["domain_id"])
    elif base.get("ROS_DOMAIN_ID", "").strip() not in ("", "0") and base["ROS_DOMAIN_ID"].strip().isdigit():
        dom = int(base["ROS_DOMAIN_ID"])
    else:
        dom = domain_id if domain_id is not None else random.randint(1, 100)
    home = str(ros.get("home") or base.get("ROS_HOME") or (run_dir / "ros_home"))
    env = {"ROS_AUTOMATIC_DISCOVERY_RANGE": str(ros.get("discovery_range", "LOCALHOST")).upper(),
           "ROS_DOMAIN_ID": str(dom), "ROS_HOME": home,
           "ROS_LOG_DIR": str(ros.get("log_dir") or base.get("ROS_LOG_DIR") or Path(home) / "log")}
    env["AMENT_PREFIX_PATH"] = base.get("AMENT_PREFIX_PATH") or sys.prefix   # ros2 run finds the wiros entries
    return env


def find_executable(name: str) -> str | None:
    """A console script or program: the running venv's bin directory first, then PATH."""
    if "/" in name:
        return name if os.access(name, os.X_OK) else None
    venv_bin = Path(sys.executable).parent / name
    if venv_bin.is_file() and os.access(venv_bin, os.X_OK):
        return str(venv_bin)
    return shutil.which(name)


def build_command(spec: ProcessSpec, config: LaunchConfig, run_dir: Path) -> list[str]:
    """The argv of a process; inline node parameters are written to ``run_dir/params/<name>-<i>.yaml``."""
    if spec.node is not None:
        exe, module = spec.node.executable, spec.node.module
    else:
        exe, module = (spec.cmd[0] if spec.cmd else None), spec.module
    if module is not None:
        argv = [sys.executable, "-m", module]
    else:
        path = find_executable(str(exe))
        if path is None:
            raise LaunchError(f"{config.source}: process {spec.name!r}: executable {exe!r} not found "
                              f"(not in {Path(sys.executable).parent} nor on PATH)")
        argv = [path]
    if spec.node is None:
        return argv + list(spec.cmd[1:]) + list(spec.args)
    n = spec.node
    argv += list(spec.args) + ["--ros-args"]
    if n.namespace:
        argv += ["-r", f"__ns:={n.namespace}"]
    if n.name:
        argv += ["-r", f"__node:={n.name}"]
    for i, p in enumerate(n.parameters):
        if isinstance(p, dict):
            params_path = run_dir / "params" / f"{spec.name}-{i}.yaml"
            params_path.parent.mkdir(parents=True, exist_ok=True)
            params_path.write_text(yaml.safe_dump({"/**": {"ros__parameters": p}}, sort_keys=False))
        else:
            params_path = Path(p) if Path(p).is_absolute() else Path(config.config_dir) / p
            if not params_path.is_file():
                raise LaunchError(f"{config.source}: process {spec.name!r}: params file {params_path} not found")
        argv += ["--params-file", str(params_path)]
    for a, b in n.remappings:
        argv += ["-r", f"{a}:={b}"]
    return argv + list(n.ros_args)


# ------------------------------------------------------------------------------------------------------------------
# Children

@dataclass
class ChildState:
    """A process of the graph and what the supervisor knows about it."""

    spec: ProcessSpec
    argv: list[str]
    proc: subprocess.Popen | None = None
    started_at: float = 0.0
    restarts: int = 0
    tail: deque = field(default_factory=lambda: deque(maxlen=TAIL_LINES))
    matched: threading.Event = field(default_factory=threading.Event)
    known: set = field(default_factory=set)          # (pid, start time) of descendants ever seen
    signals_sent: list = field(default_factory=list)  # signal names sent while stopping
    exit_code: int | None = None
    readers: list = field(default_factory=list)
    log: TextIO | None = None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def tail_text(self, n: int = 30) -> str:
        return "".join(list(self.tail)[-n:])


class Supervisor:
    """Run a :class:`LaunchConfig` (see the module docstring). Use as a context manager, or start()/stop()."""

    def __init__(self, config: LaunchConfig, run_dir: str | Path, *, sink: TextIO | None | bool = True,
                 env: dict[str, str] | None = None, on_line: Callable[[str, str], None] | None = None) -> None:
        self.config = config
        self.run_dir = Path(run_dir).resolve()
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.sink = sys.stdout if sink is True else (sink or None)
        self.on_line = on_line
        self.ros_env = ros_environment(config, self.run_dir, env)
        Path(self.ros_env["ROS_HOME"]).mkdir(parents=True, exist_ok=True)
        self.log_dir = None
        if config.log_dir:
            d = Path(config.log_dir)
            self.log_dir = d if d.is_absolute() else self.run_dir / d
            self.log_dir.mkdir(parents=True, exist_ok=True)
        self._base_env = dict(os.environ if env is None else env)
        self._base_env.pop("ROS_LOCALHOST_ONLY", None)
        self._width = max(len(p.name) for p in config.processes)
        self._sink_lock = threading.Lock()
        self._stop = threading.Event()
        self.children: list[ChildState] = []
        self.failure: str | None = None
        self._stopped = False

    # -- environment, output -------------------------------------------------------------------------------------
    def child_env(self, spec: ProcessSpec) -> dict[str, str]:
        env = dict(self._base_env)
        env.update(self.ros_env)
        env["PYTHONUNBUFFERED"] = "1"
        env.update(self.config.env)
        env.update(spec.env)
        return env

    def _emit(self, child: ChildState, line: str) -> None:
        child.tail.append(line)
        if child.spec.ready.log_line and not child.matched.is_set() and re.search(child.spec.ready.log_line, line):
            child.matched.set()
        if child.log is not None:
            with contextlib.suppress(ValueError, OSError):
                child.log.write(line)
                child.log.flush()
        if self.on_line is not None:
            self.on_line(child.spec.name, line)
        if self.sink is not None:
            with self._sink_lock, contextlib.suppress(ValueError, OSError):
                self.sink.write(f"[{child.spec.name:<{self._width}}] {line if line.endswith(chr(10)) else line + chr(10)}")
                self.sink.flush()

    def _reader(self, child: ChildState, stream) -> None:
        with contextlib.suppress(ValueError, OSError):
            for line in iter(stream.readline, ""):
                self._emit(child, line)
        with contextlib.suppress(OSError):
            stream.close()

    # -- start ---------------------------------------------------------------------------------------------------
    def _spawn(self, child: ChildState) -> None:
        spec = child.spec
        cwd = spec.cwd or str(self.run_dir)
        if self.log_dir is not None and child.log is None:
            child.log = open(self.log_dir / f"{spec.name}.log", "a", encoding="utf-8")
        child.matched.clear()
        child.exit_code = None
        try:
            child.proc = subprocess.Popen(child.argv, cwd=cwd, env=self.child_env(spec), stdin=subprocess.DEVNULL,
                                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1,
                                          errors="replace", start_new_session=True)
        except OSError as exc:
            raise LaunchError(f"{self.config.source}: process {spec.name!r}: cannot start {child.argv[0]}: "
                              f"{exc}") from None
        child.started_at = time.monotonic()
        child.readers = [threading.Thread(target=self._reader, args=(child, s), daemon=True,
                                          name=f"out-{spec.name}") for s in (child.proc.stdout, child.proc.stderr)]
        for t in child.readers:
            t.start()
        self._emit(child, f"started pid {child.proc.pid}: {' '.join(child.argv)}\n")

    def _ready(self, child: ChildState) -> str | None:
        """None when every readiness condition holds, else a description of the first one that does not."""
        r: Readiness = child.spec.ready
        if time.monotonic() - child.started_at < r.delay_s:
            return f"delay {r.delay_s} s"
        if r.log_line and not child.matched.is_set():
            return f"log line /{r.log_line}/"
        if r.file and not Path(r.file if Path(r.file).is_absolute() else self.run_dir / r.file).exists():
            return f"file {r.file}"
        if r.udp_port and not udp_port_bound(r.udp_port, r.host):
            return f"UDP port {r.host}:{r.udp_port}"
        if r.tcp_port and not tcp_port_open(r.tcp_port, r.host):
            return f"TCP port {r.host}:{r.tcp_port}"
        return None

    def _wait_ready(self, child: ChildState) -> None:
        r = child.spec.ready
        assert child.proc is not None, "called after _spawn"
        deadline = child.started_at + r.timeout_s
        while True:
            waiting = self._ready(child)
            if waiting is None:
                return
            if child.proc.poll() is not None:
                time.sleep(0.1)                    # let the readers drain the last lines
                raise ProcessFailed(f"{child.spec.name} exited with status {child.proc.returncode} while starting "
                                    f"(waiting for {waiting}); last output:\n{child.tail_text()}")
            if self._stop.is_set():
                raise ProcessFailed(f"stop requested while {child.spec.name} was starting")
            if time.monotonic() > deadline:
                raise ReadinessTimeout(f"{child.spec.name} not ready within {r.timeout_s} s (waiting for {waiting});"
                                       f" last output:\n{child.tail_text()}")
            self._track(child)
            time.sleep(POLL_S)

    def start(self) -> "Supervisor":
        """Start every process in order (each waits for its readiness); on failure stop the started ones."""
        pending = [ChildState(spec, build_command(spec, self.config, self.run_dir)) for spec in self.config.processes]
        try:
            for child in pending:
                if self._stop.is_set():
                    raise ProcessFailed("stop requested while starting")
                self._spawn(child)
                self.children.append(child)
                self._wait_ready(child)
                self._emit(child, "ready\n")
        except BaseException as exc:
            self.failure = str(exc)
            self.stop()
            raise
        return self

    # -- run -----------------------------------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask :meth:`run` (or a start in progress) to end; safe from a signal handler."""
        self._stop.set()

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    def _track(self, child: ChildState) -> None:
        if child.proc is not None and child.proc.poll() is None:
            child.known |= descendants(child.proc.pid)

    def poll(self) -> str | None:
        """Check the children once: respawn or fail; returns a failure message when a required one died."""
        table = process_table()
        for child in self.children:
            if child.proc is None:
                continue
            if child.proc.poll() is None:
                child.known |= descendants(child.proc.pid, table)
                continue
            if child.exit_code is None:
                child.exit_code = child.proc.returncode
                self._emit(child, f"exited with status {child.exit_code}\n")
                self._kill_leftovers(child)
            if child.restarts < child.spec.respawn.max_restarts:
                if time.monotonic() - child.started_at < child.spec.respawn.delay_s:
                    continue
                child.restarts += 1
                self._emit(child, f"respawning ({child.restarts}/{child.spec.respawn.max_restarts})\n")
                self._spawn(child)
            elif child.spec.required:
                return f"{child.spec.name} exited with status {child.exit_code}; last output:\n{child.tail_text()}"
        return None

    def run(self, duration_s: float | None = None, tick: Callable[[], None] | None = None) -> int:
        """Monitor until a stop request, ``duration_s`` or a required process failing; then stop everything.
        Returns 0, or 1 when a required process failed."""
        end = None if duration_s is None else time.monotonic() + duration_s
        rc = 0
        try:
            while not self._stop.is_set() and (end is None or time.monotonic() < end):
                msg = self.poll()
                if msg is not None:
                    self.failure = msg
                    rc = 1
                    break
                if tick is not None:
                    tick()
                time.sleep(0.1)
        finally:
            self.stop()
        return rc

    # -- stop ----------------------------------------------------------------------------------------------------
    def _signal_group(self, child: ChildState, sig: int) -> None:
        assert child.proc is not None, "only a started child is signalled"
        child.signals_sent.append(signal.Signals(sig).name)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(child.proc.pid, sig)

    def _kill_leftovers(self, child: ChildState) -> None:
        """SIGKILL the child's group and every descendant seen that still runs (e.g. in its own session)."""
        if child.proc is not None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(child.proc.pid, signal.SIGKILL)
        for pid, start in list(child.known):
            if alive(pid, start):
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + KILL_WAIT_S
        while any(alive(p, s) for p, s in child.known) and time.monotonic() < deadline:
            time.sleep(POLL_S)

    def stop_child(self, child: ChildState) -> None:
        """Stop one child: its stop signal, SIGTERM, SIGKILL (each bounded), then any leftovers."""
        if child.proc is None:
            return
        self._track(child)
        steps = ((child.spec.stop_signal, self.config.sigint_timeout_s),
                 (int(signal.SIGTERM), self.config.sigterm_timeout_s), (int(signal.SIGKILL), KILL_WAIT_S))
        for sig, timeout in steps:
            if child.proc.poll() is not None:
                break
            self._signal_group(child, sig)
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.proc.wait(timeout=timeout)
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.proc.wait(timeout=KILL_WAIT_S)
        self._kill_leftovers(child)
        for t in child.readers:
            t.join(timeout=2.0)
        if child.exit_code is None:
            child.exit_code = child.proc.returncode
            self._emit(child, f"stopped (status {child.exit_code}, signals {', '.join(child.signals_sent) or 'none'})\n")
        if child.log is not None:
            child.log.close()
            child.log = None

    def stop(self) -> None:
        """Stop every child in reverse start order (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self._stop.set()
        for child in reversed(self.children):
            self.stop_child(child)

    def leftover_pids(self) -> list[int]:
        """Children and descendants that still run (should be empty after :meth:`stop`)."""
        out = [c.proc.pid for c in self.children if c.proc is not None and alive(c.proc.pid)]
        out += [p for c in self.children for p, s in c.known if alive(p, s)]
        return sorted(set(out))

    def __enter__(self) -> "Supervisor":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


@contextlib.contextmanager
def forward_signals(supervisor: Supervisor):
    """While inside: SIGINT/SIGTERM/SIGHUP ask the supervisor to stop (it then stops the graph in reverse order)."""
    sigs = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)
    old = {}
    if threading.current_thread() is threading.main_thread():
        for s in sigs:
            old[s] = signal.signal(s, lambda signum, frame: supervisor.request_stop())
    try:
        yield supervisor
    finally:
        for s, h in old.items():
            signal.signal(s, h)


__all__ = ["ChildState", "Supervisor", "alive", "build_command", "descendants", "find_executable", "forward_signals",
           "ros_environment", "tcp_port_open", "udp_port_bound"]
