"""The launch YAML: one file describing a graph of processes (ROS nodes and plain processes).

Schema (every key but ``processes`` and a process's ``name`` + command is optional)::

    name: demo                       # shown in logs
    vars: {scene: office.yaml}       # ${scene} anywhere below; also ${config_dir}, ${run_dir}, ${python}, ${env:NAME}
    env: {PYTHONUNBUFFERED: "1"}     # added to every process
    ros: {domain_id: 42, discovery_range: LOCALHOST, home: /tmp/x}   # the ROS isolation (defaults: see below)
    log_dir: logs                    # one <name>.log per process (relative to the run dir)
    stop: {sigint_timeout_s: 5, sigterm_timeout_s: 3}                # escalation SIGINT -> SIGTERM -> SIGKILL
    processes:                       # started in this order, stopped in reverse
      - name: router_ap1
        cmd: [virtual_router, --id, ap1]        # argv (a string is split like a shell would); or
        # module: wiros.sim.router             #   python -m MODULE
        args: [--seed, "1"]                     # appended
        env: {X: "1"}
        cwd: /tmp
        ready: {log_line: '"control"', timeout_s: 20}   # and/or udp_port/tcp_port (+ host), file, delay_s
        respawn: {max_restarts: 3, delay_s: 1}          # or true/false (default false)
        required: true               # it exiting stops the whole graph (default true; false: just logged)
        stop_signal: SIGINT
      - name: csi_ap1
        node:
          executable: csi_node       # console script (venv bin first, then PATH); or module: wiros.ros.csi_node
          namespace: /ap1
          name: csi                  # node name override
          parameters: {channel: 36}  # a mapping, a params-file path, or a list of both
          params_file: params.yaml   # (same as a path in parameters)
          remappings: {csi: /ap1/csi_raw}
          ros_args: [--log-level, warn]

ROS isolation: every child gets ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (default LOCALHOST), a non-zero
``ROS_DOMAIN_ID`` (the config's, else the inherited non-zero one, else a random 1..100 chosen once per launch) and
``ROS_HOME`` (the config's, else the inherited one, else ``<run dir>/ros_home``); ``ROS_LOCALHOST_ONLY`` is removed.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from wiros.errors import InputFileError
from wiros.io import YamlError, read_yaml
from wiros.launch.errors import LaunchConfigError
from wiros.mapping import check_keys

_NAME_RE = re.compile(r"^[A-Za-z0-9_.\-]{1,64}$")
_VAR_RE = re.compile(r"\$\{([^}]*)\}")
_TOP_KEYS = {"name", "vars", "env", "ros", "log_dir", "stop", "processes"}
_PROC_KEYS = {"name", "cmd", "module", "node", "args", "env", "cwd", "ready", "respawn", "required", "stop_signal"}
_NODE_KEYS = {"executable", "module", "namespace", "name", "parameters", "params_file", "remappings", "ros_args"}
_READY_KEYS = {"log_line", "udp_port", "tcp_port", "host", "file", "delay_s", "timeout_s"}
_ROS_KEYS = {"domain_id", "discovery_range", "home", "log_dir"}
_STOP_KEYS = {"sigint_timeout_s", "sigterm_timeout_s"}
DISCOVERY_RANGES = ("LOCALHOST", "SUBNET", "OFF", "SYSTEM_DEFAULT")
MAX_TIMEOUT_S = 3600.0


@dataclass(frozen=True)
class Readiness:
    """When a started process counts as ready; every condition given must hold (all None: at once)."""

    log_line: str | None = None          # regex searched in each stdout/stderr line
    udp_port: int | None = None          # a UDP socket bound on this port (host or 0.0.0.0)
    tcp_port: int | None = None          # a TCP connect to (host, port) succeeds
    host: str = "127.0.0.1"
    file: str | None = None              # this path exists
    delay_s: float = 0.0                 # and at least this long after the start
    timeout_s: float = 30.0

    @property
    def trivial(self) -> bool:
        return (self.log_line, self.udp_port, self.tcp_port, self.file) == (None,) * 4 and self.delay_s == 0


@dataclass(frozen=True)
class Respawn:
    """Restart policy of a process that exits while the graph runs."""

    max_restarts: int = 0
    delay_s: float = 1.0


@dataclass(frozen=True)
class NodeSpec:
    """A ROS 2 node: what to run and its ROS arguments."""

    executable: str | None = None
    module: str | None = None
    namespace: str | None = None
    name: str | None = None
    parameters: tuple[Any, ...] = ()      # dicts (inline) and str (params-file paths), in order
    remappings: tuple[tuple[str, str], ...] = ()
    ros_args: tuple[str, ...] = ()


@dataclass(frozen=True)
class ProcessSpec:
    """One process of the graph."""

    name: str
    cmd: tuple[str, ...] = ()
    module: str | None = None
    node: NodeSpec | None = None
    args: tuple[str, ...] = ()
    env: dict[str, str] = field(default_factory=dict)
    cwd: str | None = None
    ready: Readiness = field(default_factory=Readiness)
    respawn: Respawn = field(default_factory=Respawn)
    required: bool = True
    stop_signal: int = int(signal.SIGINT)


@dataclass(frozen=True)
class LaunchConfig:
    """A validated launch file."""

    name: str
    processes: tuple[ProcessSpec, ...]
    env: dict[str, str] = field(default_factory=dict)
    ros: dict[str, Any] = field(default_factory=dict)
    log_dir: str | None = None
    sigint_timeout_s: float = 5.0
    sigterm_timeout_s: float = 3.0
    source: str = "<memory>"
    config_dir: str = "."


class _Ctx:
    """Validation context: the file name for messages and the variables for ${...}."""

    def __init__(self, source: str, variables: dict[str, str]) -> None:
        self.source = source
        self.vars = variables

    def fail(self, where: str, problem: str) -> LaunchConfigError:
        return LaunchConfigError(self.source, f"{where}: {problem}")

    def sub(self, value: Any, where: str) -> Any:
        if isinstance(value, str):
            def repl(m: re.Match) -> str:
                key = m.group(1)
                if key.startswith("env:"):
                    return os.environ.get(key[4:], "")
                if key not in self.vars:
                    raise self.fail(where, f"unknown variable ${{{key}}} (known: "
                                           f"{', '.join(sorted(self.vars)) or 'none'}, env:NAME)")
                return self.vars[key]
            return _VAR_RE.sub(repl, value)
        if isinstance(value, list):
            return [self.sub(v, where) for v in value]
        if isinstance(value, dict):
            return {k: self.sub(v, f"{where}.{k}") for k, v in value.items()}
        return value

    def mapping(self, value: Any, where: str, keys: set[str] | None = None) -> dict:
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise self.fail(where, f"must be a mapping, got {type(value).__name__}")
        if keys is not None:
            check_keys(value, keys, lambda unknown, allowed: self.fail(
                where, f"unknown key(s) {', '.join(sorted(set(map(str, unknown))))} (allowed: {', '.join(allowed)})"))
        return value

    def strings(self, value: Any, where: str) -> tuple[str, ...]:
        if value is None:
            return ()
        if isinstance(value, str):
            return tuple(shlex.split(value))
        if not isinstance(value, list) or not all(isinstance(v, (str, int, float)) and not isinstance(v, bool)
                                                  for v in value):
            raise self.fail(where, "must be a list of strings (or one string)")
        return tuple(str(v) for v in value)

    def env(self, value: Any, where: str) -> dict[str, str]:
        out = {}
        for k, v in self.mapping(value, where).items():
            if not isinstance(k, str) or not re.match(r"^[A-Za-z_][A-Za-z0-9_]*$", k):
                raise self.fail(where, f"bad environment variable name {k!r}")
            if isinstance(v, (dict, list)) or v is None:
                raise self.fail(f"{where}.{k}", "must be a scalar")
            out[k] = str(v).lower() if isinstance(v, bool) else str(v)
        return out

    def number(self, value: Any, where: str, lo: float, hi: float, integer: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
            raise self.fail(where, f"must be {'an integer' if integer else 'a number'}, got {value!r}")
        if not lo <= value <= hi:
            raise self.fail(where, f"{value} not in [{lo}, {hi}]")
        return value


def _readiness(ctx: _Ctx, value: Any, where: str) -> Readiness:
    d = ctx.mapping(value, where, _READY_KEYS)
    kw: dict[str, Any] = {}
    if "log_line" in d:
        if not isinstance(d["log_line"], str) or not d["log_line"]:
            raise ctx.fail(f"{where}.log_line", "must be a non-empty regular expression")
        try:
            re.compile(d["log_line"])
        except re.error as exc:
            raise ctx.fail(f"{where}.log_line", f"bad regular expression: {exc}") from None
        kw["log_line"] = d["log_line"]
    for key in ("udp_port", "tcp_port"):
        if key in d:
            kw[key] = int(ctx.number(d[key], f"{where}.{key}", 1, 65535, integer=True))
    if "host" in d:
        kw["host"] = str(d["host"])
    if "file" in d:
        if not isinstance(d["file"], str) or not d["file"]:
            raise ctx.fail(f"{where}.file", "must be a path")
        kw["file"] = d["file"]
    if "delay_s" in d:
        kw["delay_s"] = float(ctx.number(d["delay_s"], f"{where}.delay_s", 0, MAX_TIMEOUT_S))
    if "timeout_s" in d:
        kw["timeout_s"] = float(ctx.number(d["timeout_s"], f"{where}.timeout_s", 0.01, MAX_TIMEOUT_S))
    return Readiness(**kw)


def _respawn(ctx: _Ctx, value: Any, where: str) -> Respawn:
    if value is None or value is False:
        return Respawn()
    if value is True:
        return Respawn(max_restarts=3)
    d = ctx.mapping(value, where, {"max_restarts", "delay_s"})
    return Respawn(int(ctx.number(d.get("max_restarts", 3), f"{where}.max_restarts", 0, 1000, integer=True)),
                   float(ctx.number(d.get("delay_s", 1.0), f"{where}.delay_s", 0, 600)))


def _signal(ctx: _Ctx, value: Any, where: str) -> int:
    if value is None:
        return int(signal.SIGINT)
    name = str(value).upper()
    if not name.startswith("SIG"):
        name = "SIG" + name
    if name not in ("SIGINT", "SIGTERM", "SIGHUP", "SIGQUIT", "SIGUSR1", "SIGUSR2"):
        raise ctx.fail(where, f"unsupported stop signal {value!r} (SIGINT, SIGTERM, SIGHUP, SIGQUIT, SIGUSR1/2)")
    return int(getattr(signal, name))


def _node(ctx: _Ctx, value: Any, where: str) -> NodeSpec:
    d = ctx.mapping(value, where, _NODE_KEYS)
    exe, mod = d.get("executable"), d.get("module")
    if (exe is None) == (mod is None):
        raise ctx.fail(where, "needs exactly one of 'executable' (console script) or 'module' (python -m)")
    for key in ("executable", "module", "namespace", "name"):
        if d.get(key) is not None and (not isinstance(d[key], str) or not d[key].strip()):
            raise ctx.fail(f"{where}.{key}", "must be a non-empty string")
    ns = d.get("namespace")
    if ns is not None and not ns.startswith("/"):
        ns = "/" + ns
    params: list[Any] = []
    raw = d.get("parameters")
    for i, item in enumerate(raw if isinstance(raw, list) else ([] if raw is None else [raw])):
        if isinstance(item, dict):
            params.append({str(k): v for k, v in item.items()})
        elif isinstance(item, str) and item:
            params.append(item)
        else:
            raise ctx.fail(f"{where}.parameters[{i}]", "must be a mapping of parameters or a params-file path")
    pf = d.get("params_file")
    for i, item in enumerate(pf if isinstance(pf, list) else ([] if pf is None else [pf])):
        if not isinstance(item, str) or not item:
            raise ctx.fail(f"{where}.params_file[{i}]", "must be a path")
        params.append(item)
    remaps = []
    for k, v in ctx.mapping(d.get("remappings"), f"{where}.remappings").items():
        if not isinstance(v, str) or not str(k) or not v:
            raise ctx.fail(f"{where}.remappings.{k}", "must map a name to a non-empty name")
        remaps.append((str(k), v))
    return NodeSpec(exe, mod, ns, d.get("name"), tuple(params), tuple(remaps),
                    ctx.strings(d.get("ros_args"), f"{where}.ros_args"))


def _process(ctx: _Ctx, value: Any, index: int) -> ProcessSpec:
    where = f"processes[{index}]"
    d = ctx.mapping(value, where, _PROC_KEYS)
    name = d.get("name")
    if not isinstance(name, str) or not _NAME_RE.match(name):
        raise ctx.fail(f"{where}.name", f"must be 1-64 characters of A-Z a-z 0-9 _ . - (got {name!r})")
    where = f"processes[{index}] ({name})"
    kinds = [k for k in ("cmd", "module", "node") if d.get(k) is not None]
    if len(kinds) != 1:
        raise ctx.fail(where, "needs exactly one of 'cmd', 'module' or 'node'")
    cmd = ctx.strings(d.get("cmd"), f"{where}.cmd")
    if "cmd" in kinds and not cmd:
        raise ctx.fail(f"{where}.cmd", "is empty")
    module = d.get("module")
    if module is not None and (not isinstance(module, str) or not module.strip()):
        raise ctx.fail(f"{where}.module", "must be a module name")
    node = _node(ctx, d["node"], f"{where}.node") if d.get("node") is not None else None
    required = d.get("required", True)
    if not isinstance(required, bool):
        raise ctx.fail(f"{where}.required", "must be true or false")
    cwd = d.get("cwd")
    if cwd is not None and not isinstance(cwd, str):
        raise ctx.fail(f"{where}.cwd", "must be a path")
    return ProcessSpec(name, cmd, module, node, ctx.strings(d.get("args"), f"{where}.args"),
                       ctx.env(d.get("env"), f"{where}.env"), cwd, _readiness(ctx, d.get("ready"), f"{where}.ready"),
                       _respawn(ctx, d.get("respawn"), f"{where}.respawn"), required,
                       _signal(ctx, d.get("stop_signal"), f"{where}.stop_signal"))


def parse_config(data: Any, source: str = "<memory>", *, config_dir: str | Path = ".",
                 run_dir: str | Path | None = None, variables: dict[str, str] | None = None) -> LaunchConfig:
    """Validate a parsed launch YAML document; raises :class:`LaunchConfigError` naming ``source`` and the key."""
    base = _Ctx(source, {})
    top = base.mapping(data, "top level", _TOP_KEYS)
    names = dict(config_dir=str(Path(config_dir).resolve()), python=sys.executable,
                 run_dir=str(Path(run_dir).resolve()) if run_dir else str(Path(config_dir).resolve()))
    for k, v in base.mapping(top.get("vars"), "vars").items():
        if isinstance(v, (dict, list)) or v is None:
            raise base.fail(f"vars.{k}", "must be a scalar")
        names[str(k)] = str(v)
    names.update(variables or {})
    ctx = _Ctx(source, names)
    for k in list(names):                   # variables may use built-ins and earlier variables
        names[k] = ctx.sub(names[k], f"vars.{k}")
    top = {k: (v if k == "vars" else ctx.sub(v, k)) for k, v in top.items()}
    procs_raw = top.get("processes")
    if not isinstance(procs_raw, list) or not procs_raw:
        raise ctx.fail("processes", "must be a non-empty list")
    procs = tuple(_process(ctx, p, i) for i, p in enumerate(procs_raw))
    seen: set[str] = set()
    for p in procs:
        if p.name in seen:
            raise ctx.fail("processes", f"duplicate process name {p.name!r}")
        seen.add(p.name)
    ros = dict(ctx.mapping(top.get("ros"), "ros", _ROS_KEYS))
    if "domain_id" in ros:
        ros["domain_id"] = int(ctx.number(ros["domain_id"], "ros.domain_id", 1, 232, integer=True))
    if "discovery_range" in ros and str(ros["discovery_range"]).upper() not in DISCOVERY_RANGES:
        raise ctx.fail("ros.discovery_range", f"must be one of {', '.join(DISCOVERY_RANGES)}")
    stop = ctx.mapping(top.get("stop"), "stop", _STOP_KEYS)
    name = top.get("name", Path(source).stem)
    log_dir = top.get("log_dir")
    if log_dir is not None and not isinstance(log_dir, str):
        raise ctx.fail("log_dir", "must be a path")
    return LaunchConfig(str(name), procs, ctx.env(top.get("env"), "env"), ros, log_dir,
                        float(ctx.number(stop.get("sigint_timeout_s", 5.0), "stop.sigint_timeout_s", 0, 600)),
                        float(ctx.number(stop.get("sigterm_timeout_s", 3.0), "stop.sigterm_timeout_s", 0, 600)),
                        source, names["config_dir"])


def load_config(path: str | Path, *, run_dir: str | Path | None = None,
                variables: dict[str, str] | None = None) -> LaunchConfig:
    """Read and validate a launch YAML file (errors name the file)."""
    p = Path(path)
    try:
        data = read_yaml(p)
    except YamlError as exc:
        raise LaunchConfigError(str(p), f"invalid YAML{exc.where}: {exc.detail}") from None
    except InputFileError as exc:
        raise LaunchConfigError(str(p), f"cannot read the launch file: {exc.problem}") from None
    return parse_config(data, str(p), config_dir=p.resolve().parent, run_dir=run_dir, variables=variables)


__all__ = ["LaunchConfig", "NodeSpec", "ProcessSpec", "Readiness", "Respawn", "load_config", "parse_config"]
