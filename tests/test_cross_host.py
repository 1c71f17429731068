"""Across hosts (issue #18 item 3): the sensing side and the SLAM side of the stack in two network namespaces.

Two namespaces made by the test (names carry the pid), joined only by a veth pair with private addresses that exist
inside them alone, stand in for two machines. Namespace A ("the robot") runs the demo graph's sensing side for a
short office scene: the virtual routers (behind sshd), their csi_nodes and bearing_nodes, the simulated odometry
and the scene clock (the test starts it, as the demo runner does, once the graph is up). Namespace B ("the base station") runs slam_node and a small observer (tests/cross_host_probe.py).
DDS discovers across the link with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` (multicast SPDP over the veth), a
non-zero domain id and a temporary ROS_HOME; the SHM transport is off (``FASTDDS_BUILTIN_TRANSPORTS=UDPv4``), so
every message between A and B is a UDP datagram on the veth. The test checks that bearings arrive in B, that SLAM
in B publishes poses and maps the APs close to the scene's truth, and that the traffic crossed the veth (its byte
counters). ``WIROS_XHOST_DISCOVERY=static_peers`` runs the same graph with ``LOCALHOST`` + ``ROS_STATIC_PEERS``.
A second, short test checks that mode (unicast discovery to the other host's address, no multicast) with a single
publisher, and that ``LOCALHOST`` alone does not cross: the namespaces are separate hosts to DDS.
docs/deploy.md is the same as a recipe for real machines.

Skips with a reason when not root, without ``ip``, or when the namespaces cannot be made. The namespaces are
deleted in a finalizer (after any process still inside them is killed), also when the test fails or times out.
"""

from __future__ import annotations

import copy
import json
import os
import random
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

TESTS_DIR = Path(__file__).resolve().parent
PROBE = TESTS_DIR / "cross_host_probe.py"
IP = shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip", "/usr/bin/ip") if os.access(p, os.X_OK)),
                                None)

# The scene: the demo's office floor (wiros/sim/scenes/demo_office.yaml) with its first three APs (ap1 in the rooms
# inside the loop, ap2 below the bottom corridor, ap3 right of the right one) and the robot driving the loop at
# 1 m/s; no kidnap, no IoT devices. SLAM maps all three within ~30 s of simulated time, 0.2-0.4 m off.
N_APS = 3
MIN_APS_MAPPED = 3           # of N_APS (all), each within AP_TOL_M of the scene's truth
AP_TOL_M = 1.0
MIN_BEARINGS_PER_TOPIC = 20  # BearingEstimates received in B on every router's topic
DISCOVERY_TIMEOUT_S = 30.0   # after the graph is up: B must see A's publishers by then
MAX_WAIT_S = 60.0            # after the scene clock starts: wall time allowed for SLAM to map the APs
MIN_VETH_BYTES = 200_000     # A -> B over the veth (bearings, odometry, discovery); a run moves several MB


@dataclass
class NetnsPair:
    """Two namespaces ``a`` and ``b`` joined by veth ``veth_a`` (in a, ``addr_a``) <-> ``veth_b`` (in b)."""

    a: str
    b: str
    veth_a: str
    veth_b: str
    addr_a: str
    addr_b: str

    def prefix(self, ns: str) -> list[str]:
        return [IP, "netns", "exec", ns]

    def counters(self) -> dict[str, tuple[int, int]]:
        """(rx_bytes, tx_bytes) of each end of the veth, read inside its namespace."""
        out = {}
        for side, ns, dev in (("a", self.a, self.veth_a), ("b", self.b, self.veth_b)):
            r = subprocess.run([IP, "-n", ns, "-j", "-s", "link", "show", "dev", dev], capture_output=True,
                               text=True, timeout=10, check=True)
            st = json.loads(r.stdout)[0]["stats64"]
            out[side] = (int(st["rx"]["bytes"]), int(st["tx"]["bytes"]))
        return out


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([IP, *args], capture_output=True, text=True, timeout=15)


def _kill_inside(ns: str) -> None:
    """SIGKILL what is still running inside our own namespace ``ns`` (only processes this test started)."""
    r = _ip("netns", "pids", ns)
    for pid in (int(x) for x in r.stdout.split() if x.isdigit()):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _teardown(pair: NetnsPair) -> list[str]:
    problems = []
    for ns in (pair.a, pair.b):
        _kill_inside(ns)
    for ns in (pair.a, pair.b):
        if ns in _ip("netns", "list").stdout.split():
            r = _ip("netns", "del", ns)
            if r.returncode != 0:
                problems.append(f"ip netns del {ns}: {r.stderr.strip()}")
    for dev in (pair.veth_a, pair.veth_b):       # only if moving it into its namespace failed half-way
        if _ip("link", "show", "dev", dev).returncode == 0:
            _ip("link", "del", "dev", dev)
    return problems


@pytest.fixture
def netns_pair():
    """A fresh :class:`NetnsPair` (lo up in both, veth 10.213.N.1/24 <-> .2/24, multicast on); deleted afterwards."""
    if os.geteuid() != 0:
        pytest.skip("network namespaces need root (ip netns add)")
    if IP is None:
        pytest.skip("the ip command (iproute2) is not installed")
    pid = os.getpid()
    net = f"10.213.{pid % 250 + 1}"
    pair = NetnsPair(f"wiros-xh-{pid}-a", f"wiros-xh-{pid}-b", f"wxa{pid}"[:15], f"wxb{pid}"[:15],
                     f"{net}.1", f"{net}.2")
    steps = [("netns", "add", pair.a), ("netns", "add", pair.b),
             ("link", "add", "name", pair.veth_a, "netns", pair.a, "type", "veth",
              "peer", "name", pair.veth_b, "netns", pair.b)]
    for ns, dev, addr in ((pair.a, pair.veth_a, pair.addr_a), (pair.b, pair.veth_b, pair.addr_b)):
        steps += [("-n", ns, "link", "set", "lo", "up"),
                  ("-n", ns, "addr", "add", f"{addr}/24", "dev", dev),
                  ("-n", ns, "link", "set", dev, "up", "multicast", "on"),
                  # DDS discovery multicast (239.255.0.1) leaves by the veth (there is no default route)
                  ("-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)]
    try:
        for step in steps:
            r = _ip(*step)
            if r.returncode != 0:
                pytest.skip(f"cannot make the network namespaces: ip {' '.join(step)}: {r.stderr.strip()}")
        yield pair
    finally:
        problems = _teardown(pair)
        assert not problems, problems


def _in_netns(proc: dict, prefix: list[str]) -> dict:
    """A launch-config process of the demo graph, run under ``ip netns exec NS``."""
    from wiros.launch.supervisor import find_executable

    p = copy.deepcopy(proc)
    py = [sys.executable, "-m"]
    if "node" in p:
        node = p["node"]
        exe = node.pop("executable", None)
        target = [*py, node.pop("module")] if node.get("module") else [find_executable(exe) or exe]
        node["executable"] = prefix[0]
        p["args"] = [*prefix[1:], *target, *p.get("args", [])]
    elif "module" in p:
        p["cmd"] = [*prefix, *py, p.pop("module")]
    else:
        cmd = shlex.split(p["cmd"]) if isinstance(p["cmd"], str) else list(p["cmd"])
        p["cmd"] = [*prefix, find_executable(cmd[0]) or cmd[0], *cmd[1:]]
    return p


def _start_scene_clock(registry: Path) -> None:
    """Let the demo's scene clock run: the test plays the demo runner's part once the graph is up and discovered
    across the link."""
    from wiros.demo.clock import start_clock
    start_clock(registry)


def _hold_scene_clock(registry: Path) -> None:
    from wiros.demo.clock import hold_clock
    hold_clock(registry)


def _since(t: float | None, ref: float | None) -> str:
    return "-" if t is None or ref is None else f"{t - ref:.1f} s"


def _ap_errors(aps_est: dict, truth: dict) -> dict[str, float]:
    import math
    return {k: math.hypot(v[0] - truth[k][0], v[1] - truth[k][1]) for k, v in aps_est.items() if k in truth}


@pytest.mark.timeout(150)
def test_sensing_and_slam_on_two_hosts(netns_pair, tmp_path):
    from wiros.demo.graph import NODE_MODULES, build_graph
    from wiros.demo.scenario import DemoConfig, derive_scene
    from wiros.launch import Supervisor, parse_config

    t0 = time.monotonic()
    cfg = DemoConfig.load("office")
    cfg.kidnap_at_frac = None
    cfg.devices = []
    cfg.nodes = {"bearing": True, "slam": True, "localizer": False, "iot": False}
    scene = derive_scene(cfg, N_APS)
    truth = {a["id"]: a["position"] for a in scene["aps"]}
    out = tmp_path / "out"
    plan = build_graph(cfg, scene, out, cfg.duration_s)
    assert plan.nodes["slam"] and plan.nodes["bearing"], plan.missing

    # discovery: SUBNET (multicast SPDP on the veth); WIROS_XHOST_DISCOVERY=static_peers runs the same graph with
    # LOCALHOST + ROS_STATIC_PEERS (each side names the other's address) instead
    mode = os.environ.get("WIROS_XHOST_DISCOVERY", "subnet")
    assert mode in ("subnet", "static_peers"), f"WIROS_XHOST_DISCOVERY={mode!r}: subnet or static_peers"
    peers = {"a": {}, "b": {}}
    if mode == "static_peers":
        peers = {"a": {"ROS_STATIC_PEERS": netns_pair.addr_b}, "b": {"ROS_STATIC_PEERS": netns_pair.addr_a}}
    pa, pb = netns_pair.prefix(netns_pair.a), netns_pair.prefix(netns_pair.b)
    launch = copy.deepcopy(plan.launch)
    slam_topics: list[str] = []
    procs = []
    for proc in launch["processes"]:
        is_slam = proc.get("node", {}).get("module") == NODE_MODULES["slam"]
        p = _in_netns(proc, pb if is_slam else pa)
        p["env"] = {**p.get("env", {}), **peers["b" if is_slam else "a"]}
        procs.append(p)
        if is_slam:
            slam_topics = list(proc["node"]["parameters"]["node"]["bearing_topics"])
            probe = [*pb, sys.executable, str(PROBE), "--period-s", "1.0"]
            for t in slam_topics:
                probe += ["--bearing-topic", t]
            procs.append({"name": "probe_b", "cmd": probe, "env": peers["b"],
                          "ready": {"log_line": "^probe ready", "timeout_s": 60}})
    assert slam_topics, "the demo graph has no slam_node"
    launch["processes"] = procs
    launch["env"] = {**launch.get("env", {}), "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4"}
    launch["ros"] = {"domain_id": random.randint(1, 101),
                     "discovery_range": "SUBNET" if mode == "subnet" else "LOCALHOST",
                     "home": str(tmp_path / "ros_home"), "log_dir": str(tmp_path / "ros_log")}
    config = parse_config(launch, str(out / "launch_cross_host.yaml"), config_dir=out, run_dir=out / "run")

    base_env = {k: v for k, v in os.environ.items()
                if k not in ("ROS_STATIC_PEERS", "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE",
                             "ROS_DISCOVERY_SERVER", "RMW_IMPLEMENTATION", "ROS_LOCALHOST_ONLY")}
    lock = threading.Lock()
    status: dict = {}

    def on_line(name: str, line: str) -> None:
        if name == "probe_b" and line.startswith("probe {"):
            with lock:
                status.clear()
                status.update(json.loads(line[len("probe "):]))

    def snapshot() -> dict:
        with lock:
            return copy.deepcopy(status)

    def mapped(s: dict) -> dict[str, float]:
        return {k: e for k, e in _ap_errors(s.get("aps", {}), truth).items() if e <= AP_TOL_M}

    def done(s: dict) -> bool:
        counts = s.get("bearings", {})
        return (len(mapped(s)) >= MIN_APS_MAPPED and s.get("poses", 0) > 0
                and all(counts.get(t, 0) >= MIN_BEARINGS_PER_TOPIC for t in slam_topics))

    before = netns_pair.counters()
    sup = Supervisor(config, out / "run", sink=None, env=base_env, on_line=on_line)
    failure = None
    t_up = None
    discovered = False
    t_disc = t_done = None
    try:
        sup.start()
        t_up = time.monotonic()
        # discovery across the veth: B sees A's bearing and odometry publishers (slam_node and the probe start
        # before A's nodes, so this is usually true at once)
        watched = [*slam_topics, "/odom"]
        while time.monotonic() - t_up < DISCOVERY_TIMEOUT_S and failure is None:
            failure = sup.poll()
            pubs = snapshot().get("publishers", {})
            if all(pubs.get(t, 0) > 0 for t in watched):
                discovered = True
                break
            time.sleep(0.2)
        if discovered:
            t_disc = time.monotonic()
            _start_scene_clock(plan.registry)
            t_run = time.monotonic()
            while time.monotonic() - t_run < MAX_WAIT_S and failure is None:
                failure = sup.poll()
                if done(snapshot()):
                    t_done = time.monotonic()
                    break
                time.sleep(0.5)
            _hold_scene_clock(plan.registry)
    finally:
        sup.stop()
        after = netns_pair.counters()
    s = snapshot()
    logs = {c.spec.name: c.tail_text(15) for c in sup.children}
    wall = time.monotonic() - t0
    summary = (f"{mode}: wall {wall:.0f} s: graph up {_since(t_up, t0)}, discovered {_since(t_disc, t_up)}, mapped "
               f"{_since(t_done, t_disc)}; probe {json.dumps(s)}; veth {before} -> {after}")
    print("cross-host:", summary)
    assert failure is None, f"{failure}\n{summary}"
    assert discovered, f"B did not discover A's publishers within {DISCOVERY_TIMEOUT_S} s over the veth: {summary}"
    assert not sup.leftover_pids(), sup.leftover_pids()

    # bearings from every router reached B, and SLAM in B consumed odometry (its pose) and mapped the APs
    counts = s.get("bearings", {})
    for t in slam_topics:
        assert counts.get(t, 0) >= MIN_BEARINGS_PER_TOPIC, (t, summary, logs.get("slam"))
    assert s.get("poses", 0) > 0, (summary, logs.get("slam"))
    errs = _ap_errors(s.get("aps", {}), truth)
    assert len(mapped(s)) >= MIN_APS_MAPPED, (f"APs within {AP_TOL_M} m: {mapped(s)} of {errs}", summary)
    # the stamps are A's (scene) clock, where the CSI was received; their age in B, against the /clock that also
    # crossed the link, is the processing + transport latency
    ages = list(s.get("age_ms", {}).values())
    assert ages and all(abs(a) < 5000 for a in ages), s.get("age_ms")
    # every message between A and B was a UDP datagram on the veth (no SHM, no other path between the namespaces)
    sent_a = after["a"][1] - before["a"][1]
    got_b = after["b"][0] - before["b"][0]
    # (a BearingEstimate is > 100 bytes on the wire; B has two subscribers to each: slam_node and the probe)
    floor = max(MIN_VETH_BYTES, 100 * sum(counts.values()))
    assert sent_a >= floor and got_b >= floor, (floor, summary)


def _probe_status(proc: subprocess.Popen, timeout_s: float) -> dict:
    """The last ``probe {...}`` line the observer printed within ``timeout_s`` (it prints one per period)."""
    import selectors

    last: dict = {}
    deadline = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline and proc.poll() is None:
            if not sel.select(timeout=max(0.0, min(0.5, deadline - time.monotonic()))):
                continue
            line = proc.stdout.readline()
            if line.startswith("probe {"):
                last = json.loads(line[len("probe "):])
                if last["bearings"].get(TALK_TOPIC, 0) >= 20:
                    break
    return last


TALK_TOPIC = "/xh_talk/bearing_estimate"
TALK_PAYLOAD_B = 20_000


@pytest.mark.timeout(90)
def test_discovery_static_peers_and_isolation(netns_pair, tmp_path):
    """``LOCALHOST`` + ``ROS_STATIC_PEERS`` (the other host's address) discovers across the veth with unicast only;
    ``LOCALHOST`` without peers does not: the namespaces really are two hosts to DDS, so what arrives in the main
    test crossed the link.

    In LOCALHOST mode rmw_fastrtps sets up its own transports (SHM + UDPv4, ignoring FASTDDS_BUILTIN_TRANSPORTS), so
    the messages carry a 20 kB payload: every one received in B must have cost at least that on the veth."""
    from ros_helpers import spawn_ros_process, stop_process

    p = netns_pair
    results = {}
    for mode in ("static_peers", "localhost_only"):
        common = {"ROS_DOMAIN_ID": str(random.randint(1, 101)), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
                  "FASTDDS_BUILTIN_TRANSPORTS": "UDPv4", "ROS_HOME": str(tmp_path / mode),
                  "ROS_LOG_DIR": str(tmp_path / mode / "log")}
        env_a, env_b = {**common, "ROS_STATIC_PEERS": ""}, {**common, "ROS_STATIC_PEERS": ""}
        if mode == "static_peers":
            env_a["ROS_STATIC_PEERS"], env_b["ROS_STATIC_PEERS"] = p.addr_b, p.addr_a
        before = p.counters()
        talker = spawn_ros_process([*p.prefix(p.a), sys.executable, str(PROBE), "--publish", TALK_TOPIC,
                                    "--payload-bytes", str(TALK_PAYLOAD_B)], env_a)
        observer = spawn_ros_process([*p.prefix(p.b), sys.executable, str(PROBE), "--bearing-topic", TALK_TOPIC,
                                      "--period-s", "0.5"], env_b)
        try:
            st = _probe_status(observer, 12.0 if mode == "static_peers" else 8.0)
        finally:
            for proc in (talker, observer):
                stop_process(proc)
        after = p.counters()
        results[mode] = (st.get("bearings", {}).get(TALK_TOPIC, 0), st.get("publishers", {}).get(TALK_TOPIC, 0),
                         after["a"][1] - before["a"][1])
    print("cross-host discovery (received, publishers seen, veth bytes A->B):", results)
    n, pubs, sent = results["static_peers"]
    assert n >= 20 and pubs == 1 and sent >= n * TALK_PAYLOAD_B, results
    n, pubs, sent = results["localhost_only"]
    assert n == 0 and pubs == 0, results
