"""The process supervisor (wiros.launch): start/stop order, readiness waits, signal escalation, no orphans, bad YAML.

Children are small Python scripts; every test bounds its waits. Nothing here needs ROS.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from wiros.launch import (LaunchConfigError, ProcessFailed, ReadinessTimeout, Supervisor, alive, build_command,
                          load_config, parse_config)

pytestmark = pytest.mark.timeout(120)
PY = sys.executable
WIROS = str(Path(sys.executable).parent / "wiros")


def script(tmp: Path, name: str, body: str) -> str:
    path = tmp / f"{name}.py"
    path.write_text(textwrap.dedent(body))
    return str(path)


# A child that records "start NAME" / "stop NAME" (on SIGINT) in a shared journal file.
JOURNAL = """
import os, signal, sys, time
name, journal = sys.argv[1], sys.argv[2]
def log(what):
    with open(journal, "a") as f:
        f.write(f"{what} {name}\\n")
def on_int(signum, frame):
    log("stop")
    sys.exit(0)
signal.signal(signal.SIGINT, on_int)
log("start")
print("up", name, flush=True)
for _ in range(6000):
    time.sleep(0.01)
"""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
            return True
        except OSError:
            return False


def config(procs: list[dict], **top) -> dict:
    return {"name": "t", "stop": {"sigint_timeout_s": 2, "sigterm_timeout_s": 1}, **top, "processes": procs}


def test_start_in_order_stop_in_reverse(tmp_path):
    child = script(tmp_path, "journal", JOURNAL)
    journal = tmp_path / "journal.txt"
    cfg = parse_config(config([{"name": n, "cmd": [PY, child, n, str(journal)], "ready": {"log_line": f"^up {n}"}}
                               for n in ("a", "b", "c")]), "mem.yaml", config_dir=tmp_path)
    with Supervisor(cfg, tmp_path / "run", sink=None) as sup:
        assert [c.spec.name for c in sup.children] == ["a", "b", "c"]
        pids = [c.pid for c in sup.children]
        assert all(alive(p) for p in pids)
    lines = journal.read_text().split("\n")[:-1]
    assert lines == ["start a", "start b", "start c", "stop c", "stop b", "stop a"]
    assert not any(alive(p) for p in pids)
    assert all(c.signals_sent == ["SIGINT"] and c.exit_code == 0 for c in sup.children)


def test_escalation_sigint_sigterm_sigkill(tmp_path):
    stubborn = script(tmp_path, "stubborn", """
        import signal, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        print("ignoring", flush=True)
        for _ in range(6000):
            time.sleep(0.01)
    """)
    polite = script(tmp_path, "polite", """
        import signal, sys, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)     # but SIGTERM ends it (default action)
        print("ok", flush=True)
        for _ in range(6000):
            time.sleep(0.01)
    """)
    cfg = parse_config(config([{"name": "stubborn", "cmd": [PY, stubborn], "ready": {"log_line": "ignoring"}},
                               {"name": "polite", "cmd": [PY, polite], "ready": {"log_line": "ok"}}],
                              stop={"sigint_timeout_s": 0.3, "sigterm_timeout_s": 0.3}), "mem.yaml")
    sup = Supervisor(cfg, tmp_path / "run", sink=None).start()
    pids = [c.pid for c in sup.children]
    sup.stop()
    by_name = {c.spec.name: c for c in sup.children}
    assert by_name["stubborn"].signals_sent == ["SIGINT", "SIGTERM", "SIGKILL"]
    assert by_name["stubborn"].exit_code == -signal.SIGKILL
    assert by_name["polite"].signals_sent == ["SIGINT", "SIGTERM"]
    assert by_name["polite"].exit_code == -signal.SIGTERM
    assert not any(alive(p) for p in pids) and sup.leftover_pids() == []


def test_no_orphans_even_for_grandchildren_in_their_own_session(tmp_path):
    """A child starts a grandchild with setsid (like the router's sshd) holding a UDP port, and ignores SIGINT."""
    port = free_udp_port()
    grandchild = script(tmp_path, "grandchild", f"""
        import socket, time
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", {port}))
        for _ in range(6000):
            time.sleep(0.01)
    """)
    parent = script(tmp_path, "parent", f"""
        import signal, subprocess, sys, time
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        p = subprocess.Popen([sys.executable, {grandchild!r}], start_new_session=True)
        print("spawned", p.pid, flush=True)
        for _ in range(6000):
            time.sleep(0.01)
    """)
    cfg = parse_config(config([{"name": "parent", "cmd": [PY, parent],
                                "ready": {"log_line": "spawned", "udp_port": port, "timeout_s": 20}}],
                              stop={"sigint_timeout_s": 0.2, "sigterm_timeout_s": 0.5}), "mem.yaml")
    sup = Supervisor(cfg, tmp_path / "run", sink=None).start()
    child = sup.children[0]
    gpid = int(child.tail_text().split("spawned")[1].split()[0])
    assert alive(gpid) and not udp_free(port)
    for _ in range(40):  # the /proc walk may run before the new process is listed: poll like run() does
        if gpid in {p for p, _ in child.known}:
            break
        sup.poll()
        time.sleep(0.05)
    assert gpid in {p for p, _ in child.known}
    sup.stop()
    assert not alive(child.pid) and not alive(gpid), "grandchild survived"
    assert sup.leftover_pids() == []
    assert udp_free(port), "UDP port still bound after stop"


def test_leftovers_of_a_crashed_child_are_killed(tmp_path):
    """The child dies (SIGKILL from outside); its own-session grandchild must not outlive it."""
    grandchild = script(tmp_path, "gc", "import time\nfor _ in range(6000): time.sleep(0.01)\n")
    parent = script(tmp_path, "p", f"""
        import subprocess, sys, time
        p = subprocess.Popen([sys.executable, {grandchild!r}], start_new_session=True)
        print("spawned", p.pid, flush=True)
        for _ in range(6000):
            time.sleep(0.01)
    """)
    cfg = parse_config(config([{"name": "p", "cmd": [PY, parent], "ready": {"log_line": "spawned"},
                                "required": False}]), "mem.yaml")
    sup = Supervisor(cfg, tmp_path / "run", sink=None).start()
    child = sup.children[0]
    gpid = int(child.tail_text().split("spawned")[1].split()[0])
    deadline = time.monotonic() + 10
    while gpid not in {p for p, _ in child.known} and time.monotonic() < deadline:
        sup.poll()
        time.sleep(0.05)
    os.kill(child.pid, signal.SIGKILL)
    child.proc.wait(timeout=10)
    assert sup.poll() is None                       # not required: no failure
    assert not alive(gpid)
    sup.stop()
    assert sup.leftover_pids() == []


def test_readiness_log_line_file_and_udp_port_gate_the_next_process(tmp_path):
    journal = tmp_path / "journal.txt"
    port = free_udp_port()
    slow = script(tmp_path, "slow", f"""
        import socket, sys, time
        time.sleep(0.5)
        open({str(journal)!r}, "a").write("slow-ready\\n")
        print("READY", flush=True)
        time.sleep(0.3)
        open({str(tmp_path / 'flag')!r}, "w").write("x")
        time.sleep(0.3)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", {port}))
        for _ in range(6000):
            time.sleep(0.01)
    """)
    nxt = script(tmp_path, "next", f"""
        import os, time
        bound = open("/proc/net/udp").read().upper().count(":{port:04X} ") > 0
        open({str(journal)!r}, "a").write(f"next-start flag={{os.path.exists({str(tmp_path / 'flag')!r})}} "
                                          f"bound={{bound}}\\n")
        for _ in range(6000):
            time.sleep(0.01)
    """)
    cfg = parse_config(config([
        {"name": "slow", "cmd": [PY, slow],
         "ready": {"log_line": "^READY$", "file": str(tmp_path / "flag"), "udp_port": port, "timeout_s": 20}},
        {"name": "next", "cmd": [PY, nxt]}]), "mem.yaml")
    with Supervisor(cfg, tmp_path / "run", sink=None) as sup:
        deadline = time.monotonic() + 10
        while journal.read_text().count("\n") < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert sup.children[1].proc.poll() is None
    assert journal.read_text().split("\n")[:2] == ["slow-ready", "next-start flag=True bound=True"]


def test_readiness_timeout_names_the_condition_and_stops_what_started(tmp_path):
    child = script(tmp_path, "journal", JOURNAL)
    cfg = parse_config(config([
        {"name": "first", "cmd": [PY, child, "first", str(tmp_path / "j")], "ready": {"log_line": "^up"}},
        {"name": "never", "cmd": [PY, child, "never", str(tmp_path / "j")],
         "ready": {"log_line": "this is never printed", "timeout_s": 1.0}}]), "mem.yaml")
    sup = Supervisor(cfg, tmp_path / "run", sink=None)
    with pytest.raises(ReadinessTimeout, match=r"never not ready within 1.0 s \(waiting for log line"):
        sup.start()
    assert len(sup.children) == 2 and sup.leftover_pids() == []
    assert (tmp_path / "j").read_text().split("\n")[:-1] == ["start first", "start never", "stop never",
                                                              "stop first"]


def test_process_exiting_while_starting_is_reported_with_its_output(tmp_path):
    cfg = parse_config(config([{"name": "boom", "cmd": [PY, "-c", "import sys; print('bad things'); sys.exit(3)"],
                                "ready": {"log_line": "never"}}]), "mem.yaml")
    with pytest.raises(ProcessFailed, match=r"(?s)boom exited with status 3.*bad things"):
        Supervisor(cfg, tmp_path / "run", sink=None).start()


def test_required_exit_ends_the_run_and_respawn_budget(tmp_path):
    counter = tmp_path / "count"
    flaky = script(tmp_path, "flaky", f"""
        with open({str(counter)!r}, "a") as f:
            f.write("x")
        raise SystemExit(4)
    """)
    child = script(tmp_path, "journal", JOURNAL)
    cfg = parse_config(config([
        {"name": "steady", "cmd": [PY, child, "steady", str(tmp_path / "j")], "ready": {"log_line": "^up"}},
        {"name": "flaky", "cmd": [PY, flaky], "respawn": {"max_restarts": 2, "delay_s": 0.1}}]), "mem.yaml")
    sup = Supervisor(cfg, tmp_path / "run", sink=None).start()
    rc = sup.run(duration_s=30)
    assert rc == 1 and "flaky exited with status 4" in sup.failure
    assert counter.read_text() == "xxx"              # first run + 2 respawns
    assert sup.children[1].restarts == 2
    assert (tmp_path / "j").read_text().endswith("stop steady\n")
    assert sup.leftover_pids() == []


def test_optional_exit_is_only_logged(tmp_path):
    cfg = parse_config(config([{"name": "once", "cmd": [PY, "-c", "print('bye')"], "required": False}]), "m.yaml")
    sup = Supervisor(cfg, tmp_path / "run", sink=None).start()
    assert sup.run(duration_s=1.0) == 0 and sup.failure is None
    assert sup.children[0].exit_code == 0


def env_line(sup) -> list[str]:
    return next(line for line in sup.children[0].tail if line.startswith("ENV ")).split()[1:]


def test_children_get_ros_isolation_and_config_overrides(tmp_path, monkeypatch):
    monkeypatch.delenv("ROS_DOMAIN_ID", raising=False)
    monkeypatch.delenv("ROS_HOME", raising=False)
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    monkeypatch.setenv("ROS_LOCALHOST_ONLY", "1")
    show = [PY, "-c", "import os; print('ENV', *(os.environ.get(k, '-') for k in ('ROS_AUTOMATIC_DISCOVERY_RANGE', "
                      "'ROS_DOMAIN_ID', 'ROS_HOME', 'ROS_LOCALHOST_ONLY', 'EXTRA')), flush=True); "
                      "import time; time.sleep(30)"]
    cfg = parse_config(config([{"name": "show", "cmd": show, "ready": {"log_line": "^ENV"}, "env": {"EXTRA": 7}}]),
                       "m.yaml")
    with Supervisor(cfg, tmp_path / "run", sink=None) as sup:
        rng, dom, home, lo, extra = env_line(sup)
    assert rng == "LOCALHOST" and 1 <= int(dom) <= 232 and lo == "-" and extra == "7"
    assert home == str((tmp_path / "run" / "ros_home").resolve())
    cfg2 = parse_config(config([{"name": "show", "cmd": show, "ready": {"log_line": "^ENV"}}],
                               ros={"domain_id": 77, "home": str(tmp_path / "h")}), "m.yaml")
    with Supervisor(cfg2, tmp_path / "run2", sink=None) as sup:
        _, dom, home, _, _ = env_line(sup)
    assert dom == "77" and home == str(tmp_path / "h")


def test_output_is_prefixed_multiplexed_and_logged(tmp_path):
    import io
    sink = io.StringIO()
    cfg = parse_config(config([{"name": "alpha", "cmd": [PY, "-c", "import sys; print('to out'); "
                                                               "print('to err', file=sys.stderr)"], "required": False},
                               {"name": "b", "cmd": [PY, "-c", "print('hello from b')"], "required": False}],
                              log_dir="logs"), "m.yaml")
    sup = Supervisor(cfg, tmp_path / "run", sink=sink).start()
    sup.run(duration_s=1.5)
    out = sink.getvalue()
    assert "[alpha] to out" in out and "[alpha] to err" in out and "[b    ] hello from b" in out
    assert "to err" in (tmp_path / "run" / "logs" / "alpha.log").read_text()


def test_node_command_line(tmp_path):
    cfg = parse_config(config([{"name": "csi", "node": {
        "module": "wiros.ros.csi_node", "namespace": "ap1", "name": "csi_ap1",
        "parameters": [{"channel": 36, "mac_filter": "02:00:*:*:*:*"}, "extra.yaml"],
        "remappings": {"csi": "/ap1/csi_raw"}, "ros_args": ["--log-level", "warn"]}}]),
        "m.yaml", config_dir=tmp_path)
    (tmp_path / "extra.yaml").write_text("{}\n")
    argv = build_command(cfg.processes[0], cfg, tmp_path / "run")
    assert argv[:3] == [PY, "-m", "wiros.ros.csi_node"]
    i = argv.index("--ros-args")
    assert argv[i + 1:i + 5] == ["-r", "__ns:=/ap1", "-r", "__node:=csi_ap1"]
    files = [argv[j + 1] for j, a in enumerate(argv) if a == "--params-file"]
    assert yaml.safe_load(Path(files[0]).read_text()) == {"/**": {"ros__parameters": {
        "channel": 36, "mac_filter": "02:00:*:*:*:*"}}}
    assert files[1] == str(tmp_path / "extra.yaml")
    assert argv[-4:] == ["-r", "csi:=/ap1/csi_raw", "--log-level", "warn"]


BAD = [
    ("processes: [\n  {name: a, cmd: [x]\n", r"invalid YAML at line \d+"),
    ("processes: []\n", r"processes: must be a non-empty list"),
    ("processes:\n  - {name: a}\n", r"needs exactly one of 'cmd', 'module' or 'node'"),
    ("processes:\n  - {name: a, cmd: [x], colour: red}\n", r"unknown key\(s\) colour"),
    ("processes:\n  - {name: a, cmd: [x]}\n  - {name: a, cmd: [y]}\n", r"duplicate process name 'a'"),
    ("processes:\n  - {name: a, cmd: ['${nope}']}\n", r"unknown variable \$\{nope\}"),
    ("processes:\n  - {name: a, cmd: [x], ready: {udp_port: 70000}}\n", r"ready.udp_port: 70000 not in"),
    ("processes:\n  - {name: a, cmd: [x], ready: {log_line: '(('}}\n", r"bad regular expression"),
    ("processes:\n  - {name: 'a b', cmd: [x]}\n", r"name: must be"),
    ("processes:\n  - {name: a, node: {namespace: x}}\n", r"exactly one of 'executable'"),
    ("ros: {domain_id: 0}\nprocesses:\n  - {name: a, cmd: [x]}\n", r"ros.domain_id: 0 not in"),
    ("- just\n- a list\n", r"top level: must be a mapping"),
]


@pytest.mark.parametrize("text,pattern", BAD)
def test_bad_yaml_gives_a_clear_error_naming_the_file(tmp_path, text, pattern):
    path = tmp_path / "broken_launch.yaml"
    path.write_text(text)
    with pytest.raises(LaunchConfigError, match=pattern) as info:
        load_config(path)
    assert str(path) in str(info.value)


def test_missing_file_and_missing_executable(tmp_path):
    with pytest.raises(LaunchConfigError, match="nothere.yaml: cannot read"):
        load_config(tmp_path / "nothere.yaml")
    path = tmp_path / "l.yaml"
    path.write_text("processes:\n  - {name: a, cmd: [no-such-program-wiros]}\n")
    cfg = load_config(path)
    from wiros.launch import LaunchError
    with pytest.raises(LaunchError, match=r"l.yaml: process 'a': executable 'no-such-program-wiros' not found"):
        Supervisor(cfg, tmp_path / "run", sink=None).start()


def test_variables_and_builtins(tmp_path):
    path = tmp_path / "v.yaml"
    path.write_text("vars: {who: world, greeting: 'hello ${who}'}\n"
                    "processes:\n  - {name: a, cmd: ['${python}', '-c', 'print(1)', '${greeting}', '${config_dir}',"
                    " '${run_dir}']}\n")
    cfg = load_config(path, run_dir=tmp_path / "r", variables={"who": "there"})
    assert cfg.processes[0].cmd == (PY, "-c", "print(1)", "hello there", str(tmp_path.resolve()),
                                    str((tmp_path / "r").resolve()))


def test_cli_sigterm_stops_the_graph_and_bad_file_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("processes: 3\n")
    r = subprocess.run([WIROS, "launch", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and str(bad) in r.stderr and "processes: must be a non-empty list" in r.stderr

    child = script(tmp_path, "journal", JOURNAL)
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(config([{"name": n, "cmd": [PY, child, n, str(tmp_path / "j")],
                                            "ready": {"log_line": f"^up {n}"}} for n in ("x", "y")])))
    proc = subprocess.Popen([WIROS, "launch", str(good), "--run-dir", str(tmp_path / "run")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not (tmp_path / "j").exists()
                                               or (tmp_path / "j").read_text().count("start") < 2):
            time.sleep(0.1)
        out = Path(tmp_path / "j").read_text()
        assert out == "start x\nstart y\n"
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    assert (tmp_path / "j").read_text() == "start x\nstart y\nstop y\nstop x\n"
    pids = [int(line.split("started pid ")[1].split(":")[0]) for line in stdout.splitlines() if "started pid" in line]
    assert len(pids) == 2 and not any(alive(p) for p in pids)
