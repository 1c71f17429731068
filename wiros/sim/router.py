"""The virtual router process: a :class:`VirtualRouter` with its control socket, UDP emitter and SSH server.

:class:`RouterProcess` builds one simulated nexmon RT-AC86U on a loopback address: the router state
(:mod:`wiros.sim.router_state`) fed by a CSI source (:mod:`wiros.sim.router_source`), the control socket
(:mod:`wiros.sim.control`), the :class:`Emitter` and an SSH server (:mod:`wiros.sim.sshd` or
:mod:`wiros.sim.ssh_server`, whose sessions run :mod:`wiros.sim.shell`). The emitter sends one datagram per
(core, stream) of every frame heard on the tuned chanspec, after the firmware's filters, from ``(address, 5500)``
to a loopback destination only; routers of a scene share a beacon registry (:mod:`wiros.sim.beacons`).
:func:`main` is the ``virtual_router`` command.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable, Sequence

from wiros.errors import InputFileError, ParameterError, WirosError
from wiros.io import read_yaml
from wiros.mapping import dataclass_from_mapping
from wiros.sim.beacons import Beacon, BeaconRegistry, default_registry_dir
from wiros.sim.control import ControlServer
from wiros.sim.netutil import parse_hostport, require_loopback
from wiros.sim.router_args import add_arguments
from wiros.sim.router_source import load_source
from wiros.sim.router_state import VirtualRouter
from wiros.sim.simclock import SimClock

if TYPE_CHECKING:
    from wiros.sim.ssh_server import ParamikoRouterServer
    from wiros.sim.sshd import SshdServer

NEXMON_PORT = 5500


# ---------------------------------------------------------------------------------------------------------------
# UDP emitter

EMIT_WINDOW_S = 0.25     # simulation seconds per simulator call: bounds the datagrams held in memory at once
LAG_REPORT_HIGH_S = 0.2  # scene seconds behind at which an emitter on a scene clock asks it to wait ...
LAG_REPORT_LOW_S = 0.05  # ... until it is this close again
MAX_LAG_S = 2.0          # wall seconds the emitter may fall behind the scene clock before it drops the backlog


class Emitter:
    """Sends the router's datagrams in (scaled) real time from ``(address, 5500)`` to a loopback destination.

    Every ``tick_s`` it emits what was heard since the last tick, asking the source for at most ``window_s``
    simulation seconds at a time, so the datagrams held at once stay bounded however far behind it is (issue #8:
    one call for a whole multi-second backlog kept every payload of it alive). A backlog longer than ``max_lag_s``
    wall seconds (a CPU-starved machine) is dropped, like firmware whose host cannot keep up: emission resumes at
    the scene clock and ``skipped_s`` counts the simulation seconds never sent (``skips`` the events).
    """

    def __init__(self, router: VirtualRouter, address: str, dest: tuple[str, int], *, epoch_unix_s: float,
                 time_scale: float = 1.0, tick_s: float = 0.02, registry: BeaconRegistry | None = None,
                 window_s: float = EMIT_WINDOW_S, max_lag_s: float = MAX_LAG_S,
                 sim_clock: SimClock | None = None) -> None:
        self.router = router
        self.address = require_loopback(address, "router address")
        self.dest = (require_loopback(dest[0], "UDP destination"), int(dest[1]))
        if not 0 < time_scale <= 100:
            raise ParameterError(f"time scale {time_scale} not in (0, 100]")
        if not 0 < window_s <= 10 or not 0 < max_lag_s <= 600:
            raise ParameterError(f"emit window {window_s} s not in (0, 10] or max lag {max_lag_s} s not in (0, 600]")
        self.time_scale = float(time_scale)
        self.epoch = float(epoch_unix_s)
        self.tick_s = float(tick_s)
        self.window_s = float(window_s)
        self.max_lag_s = float(max_lag_s)
        self.registry = registry
        self.sim_clock = sim_clock           # a scene clock (the demo's, which can pause) instead of the epoch
        self.sent = 0
        self.skipped_s = 0.0
        self.skips = 0
        self.lag_s = 0.0                     # simulation seconds behind the scene clock at the last tick
        self._behind = False
        self._stop = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((self.address, NEXMON_PORT))
        self._thread = threading.Thread(target=self._run, daemon=True, name="emitter")

    def sim_time(self) -> float:
        if self.sim_clock is not None:
            return self.sim_clock.now_s()
        return (time.time() - self.epoch) * self.time_scale

    def start(self) -> "Emitter":
        self._thread.start()
        return self

    def _run(self) -> None:
        t0 = self.sim_time()
        beacons: list[Beacon] = []
        next_poll = 0.0
        while not self._stop.wait(self.tick_s):
            now = self.sim_time()
            if self.registry is not None and time.monotonic() >= next_poll:
                beacons = self.registry.beacons(exclude=self.router.router_id)
                next_poll = time.monotonic() + 0.1
            self.lag_s = now - t0
            self._report_lag()
            if self.lag_s > self.max_lag_s * self.time_scale:
                self.skipped_s += self.lag_s
                self.skips += 1
                print(f"virtual_router {self.router.router_id}: {self.lag_s:.1f} s behind the scene clock, "
                      f"dropped that backlog ({self.skips} times, {self.skipped_s:.1f} s so far)", file=sys.stderr)
                t0 = now
            # bounded: (now - t0) / window_s <= max_lag_s * time_scale / window_s calls
            while t0 < now and not self._stop.is_set():
                t1 = min(now, t0 + self.window_s)
                self._emit(t0, t1, beacons)
                t0 = t1

    def _report_lag(self) -> None:
        """On a scene clock, tell it (``<registry>/lag.<router_id>``) while this emitter is behind: the clock pauses
        until it caught up, so frames leave at their scene time (CSI nodes stamp them when they arrive)."""
        if self.sim_clock is None or self.registry is None:
            return
        behind = self.lag_s > LAG_REPORT_HIGH_S or (self._behind and self.lag_s > LAG_REPORT_LOW_S)
        if behind != self._behind:
            self._behind = behind
            path = self.registry.dir / f"lag.{self.router.router_id}"
            if behind:
                tmp = path.with_name(f".{path.name}.tmp")
                tmp.write_text(f"{self.lag_s:.3f}")
                os.replace(tmp, path)
            else:
                path.unlink(missing_ok=True)

    def _emit(self, t0: float, t1: float, beacons: Sequence[Beacon]) -> None:
        try:
            payloads = self.router.emitted_datagrams(t0, t1, beacons)
        except Exception as exc:  # a simulator failure must not kill the router silently
            print(f"virtual_router {self.router.router_id}: simulator error: {exc!r}", file=sys.stderr)
            return
        for _, p in payloads:
            try:
                self.sock.sendto(p, self.dest)
                self.sent += 1
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        self.sock.close()


# ---------------------------------------------------------------------------------------------------------------
# The process

@dataclass
class RouterProcessConfig:
    """Everything the ``virtual_router`` process needs (CLI flags or a YAML file with these keys)."""

    router_id: str
    address: str = "127.0.0.2"
    udp_dest: str = "127.0.0.1:5500"
    scene: str | None = None
    seed: int = 0
    time_scale: float = 1.0
    ssh: str = "paramiko"              # "sshd", "paramiko" or "none"
    ssh_port: int = 2222
    ssh_user: str = "admin"
    ssh_password: str | None = None
    control: str | None = None
    state_dir: str | None = None
    registry: str | None = None
    reboot_s: float = 3.0
    source: str = "simulator"
    extra: dict = field(default_factory=dict)

    def validate(self) -> None:
        require_loopback(self.address, "router address")
        parse_hostport(self.udp_dest, "UDP destination")
        if self.ssh not in ("sshd", "paramiko", "none"):
            raise ParameterError(f"ssh mode {self.ssh!r} not one of sshd, paramiko, none")
        if not 0 < int(self.ssh_port) < 65536:
            raise ParameterError(f"SSH port {self.ssh_port} out of range")


class RouterProcess:
    """A running virtual router: state, control socket, UDP emitter and SSH server. ``close()`` stops all."""

    def __init__(self, cfg: RouterProcessConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        import tempfile
        self.state_dir = Path(cfg.state_dir or tempfile.mkdtemp(prefix=f"wiros-router-{cfg.router_id}-"))
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.registry = BeaconRegistry(cfg.registry or default_registry_dir(cfg.scene))
        source = load_source(cfg.source, cfg.scene, cfg.seed)
        self.router = VirtualRouter(cfg.router_id, source, registry=self.registry, reboot_s=cfg.reboot_s)
        self.control_path = cfg.control or str(self.state_dir / "control.sock")
        self._closers: list[Callable[[], None]] = []
        try:
            self.control = ControlServer(self.router, self.control_path).start()
            self._closers.append(self.control.close)
            self.emitter = Emitter(self.router, cfg.address, parse_hostport(cfg.udp_dest, "UDP destination"),
                                   epoch_unix_s=self.registry.epoch(), time_scale=cfg.time_scale,
                                   registry=self.registry, sim_clock=SimClock.find(self.registry.dir)).start()
            self._closers.append(self.emitter.close)
            self.router.sim_time = self.emitter.sim_time
            self.ssh = self._start_ssh()
        except BaseException:
            self.close()
            raise

    def _start_ssh(self):
        cfg = self.cfg
        if cfg.ssh == "none":
            return None
        server: SshdServer | ParamikoRouterServer
        if cfg.ssh == "sshd":
            from wiros.sim.sshd import SshdServer
            server = SshdServer(self.state_dir / "ssh", cfg.address, cfg.ssh_port, self.control_path)
        else:
            from wiros.sim.ssh_server import ParamikoRouterServer
            server = ParamikoRouterServer(self.router, cfg.address, cfg.ssh_port, self.state_dir / "ssh",
                                          user=cfg.ssh_user, password=cfg.ssh_password)
        server.start()
        self._closers.append(server.stop)
        self.router.on_offline.append(server.stop)
        self.router.on_online.append(server.start)
        return server

    def info(self) -> dict:
        """Connection details (what a test or the CSI node needs), also written to ``state_dir/info.json``."""
        d = {"router_id": self.cfg.router_id, "address": self.cfg.address, "udp_dest": self.cfg.udp_dest,
             "control": self.control_path, "pid": os.getpid(), "ssh": self.cfg.ssh}
        if self.ssh is not None:
            d.update(self.ssh.info())
        return d

    def close(self) -> None:
        self.router.on_online.clear()
        while self._closers:
            try:
                self._closers.pop()()
            except Exception as exc:  # keep closing the rest
                print(f"virtual_router: error while closing: {exc!r}", file=sys.stderr)
        self.registry.withdraw(self.cfg.router_id)


def _load_yaml_config(path: str) -> dict:
    try:
        data = read_yaml(path)
    except InputFileError as exc:
        raise InputFileError(path, f"cannot read router config: {exc.problem}") from None
    if not isinstance(data, dict):
        raise InputFileError(path, "router config must be a mapping")
    return data


def config_from_args(args: argparse.Namespace) -> RouterProcessConfig:
    data: dict = _load_yaml_config(args.config) if getattr(args, "config", None) else {}
    for key in ("router_id", "scene", "address", "udp_dest", "time_scale", "seed", "ssh", "ssh_port", "ssh_user",
                "ssh_password", "control", "state_dir", "registry", "reboot_s", "source"):
        value = getattr(args, key, None)
        if value is not None:
            data[key] = value
    if not data.get("router_id"):
        raise ParameterError("a router id is needed (--id or router_id in the config)")
    return dataclass_from_mapping(RouterProcessConfig, data, lambda unknown, _: ParameterError(
        f"unknown router option(s): {', '.join(sorted(unknown))}"), exclude=("extra",))


def serve(cfg: RouterProcessConfig, ready: Callable[[dict], None] | None = None) -> int:
    """Run a router until SIGTERM/SIGINT; prints one JSON line of :meth:`RouterProcess.info` when ready."""
    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    proc = RouterProcess(cfg)
    try:
        info = proc.info()
        (proc.state_dir / "info.json").write_text(json.dumps(info))
        if ready is not None:
            ready(info)
        else:
            print(json.dumps(info), flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        proc.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="virtual_router", description="A simulated nexmon RT-AC86U on loopback.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return serve(config_from_args(args))
    except WirosError as exc:
        print(f"virtual_router: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
