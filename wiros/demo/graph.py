"""The demo's process graph, as a launch config for :mod:`wiros.launch` (written to ``<out>/launch.yaml``).

Start order (stopped in reverse): sim odometry, bearing nodes, SLAM back end, kidnapped localizer, IoT mapper, the
scene clock (:mod:`wiros.demo.clock`, paused at simulated time 0 until the runner starts it), the virtual routers
(one per AP and one on the robot, each behind a real sshd when root and /usr/sbin/sshd are available, else the
in-process paramiko server) and last the CSI nodes (one per router; each listens on its own UDP port and is ready
once it has configured its router over SSH).

Every ROS node runs on simulated time, so every timed decision (scans and channel switches, windows, re-anchoring,
thinning) is on scene time: the CSI nodes read the scene clock file itself (``scene_clock_file``: exact frame stamps
from the kernel receive times), the others run with ``use_sim_time`` on the clock's ``/clock``. The bearing nodes'
and the recorder's lag reports, the CSI nodes' router commands and late router emitters pace that clock (it pauses
for them), and the queues on the CSI path are deep enough to hold what arrives before a pause takes effect.
"""

from __future__ import annotations

import importlib.util
import os
import random
import socket
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from wiros.demo.scenario import DemoConfig, KidnapSpec
from wiros.demo.source import KIDNAP_ENV
from wiros.errors import ParameterError
from wiros.sim.simclock import CLOCK_FILE

# node key -> (python module, what it is)
NODE_MODULES = {"csi": "wiros.ros.csi_node", "bearing": "wiros.ros.bearing_node", "slam": "wiros_slam.node",
                "localizer": "kidnapped.node", "iot": "iot_mapping.node"}


# Simulated time runs this far past the scene's duration (the frame timeout of the last frames), then stops exactly.
END_MARGIN_S = 0.5
# The recorder's lag report (rf_msgs/CsiStatus), one of the clock's pacing inputs.
RECORDER_STATUS_TOPIC = "/demo/recorder_status"
# Queue depths on the CSI path: about a second of the robot receiver's frames (6 APs + devices at 10 fps), more
# than arrives between a consumer falling behind and the scene clock pausing (status period + clock tick).
CSI_QUEUE_DEPTH = 200


def module_available(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


#: lowest port :func:`free_port` hands out
PORT_MIN = 10000
_given_ports: set[tuple[int, int]] = set()


def ephemeral_port_range() -> tuple[int, int]:
    """The kernel's ephemeral port range (``net.ipv4.ip_local_port_range``; Linux's default without it)."""
    try:
        low, high = (int(v) for v in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
        return low, high
    except (OSError, ValueError):
        return 32768, 60999


def dds_port_band(domain_id: int) -> range:
    """The ports the RTPS spec gives a DDS domain's participants: 7400 + 250 x domain, 250 of them."""
    return range(7400 + 250 * domain_id, 7400 + 250 * (domain_id + 1))


def free_port(address: str, kind: int = socket.SOCK_STREAM) -> int:
    """A port free on ``address`` now, below the kernel's ephemeral range and outside this ROS domain's DDS ports,
    not handed out before by this process. The demo gives these to processes that bind them seconds later: a port
    from the ephemeral range can meanwhile go to any other socket (every UDP sender gets one, a virtual router's CSI
    socket among them), which made a CSI node fail to bind now and then."""
    low, _ = ephemeral_port_range()
    try:
        dds = dds_port_band(int(os.environ.get("ROS_DOMAIN_ID", "0") or 0))
    except ValueError:
        dds = dds_port_band(0)
    rng = random.SystemRandom()
    for _ in range(500):
        port = rng.randrange(PORT_MIN, max(low, PORT_MIN + 1))
        if port in dds or (kind, port) in _given_ports:
            continue
        with socket.socket(socket.AF_INET, kind) as s:
            try:
                s.bind((address, port))
            except OSError:
                continue
        _given_ports.add((kind, port))
        return port
    with socket.socket(socket.AF_INET, kind) as s:      # a crowded range: any port the kernel gives
        s.bind((address, 0))
        return s.getsockname()[1]


def ssh_mode(requested: str) -> str:
    """``sshd`` (real OpenSSH on loopback) when possible and not refused, else ``paramiko``."""
    if requested in ("sshd", "paramiko"):
        return requested
    from wiros.sim.sshd import sshd_available
    return "sshd" if sshd_available() is None else "paramiko"


@dataclass
class RouterPlan:
    radio: str            # scene id (ap1, robot)
    address: str          # rx_id = router address
    mac: str
    array: str
    is_robot: bool
    ssh_port: int
    udp_port: int
    state_dir: Path
    channel: int


@dataclass
class GraphPlan:
    """Everything the demo and its report need to know about the graph."""

    scene_path: Path
    registry: Path
    ssh: str
    robot: RouterPlan
    aps: list[RouterPlan]
    devices: list[dict]
    kidnap: KidnapSpec | None
    nodes: dict[str, bool]           # which optional nodes are in the graph
    missing: dict[str, str] = field(default_factory=dict)   # node -> why it is not
    launch: dict = field(default_factory=dict)

    @property
    def routers(self) -> list[RouterPlan]:
        return [*self.aps, self.robot]


def _prepare_ssh(r: RouterPlan, ssh: str) -> dict:
    """Generate the router's keys and known_hosts up front, so the CSI node can start (strict host-key check)
    before its router does."""
    from wiros.sim.ssh_keys import ensure_keys, known_hosts_line
    keys = ensure_keys(r.state_dir / "ssh")
    keys.known_hosts.write_text(known_hosts_line(r.address, r.ssh_port, keys.host_key_pub))
    return {"router_host": r.address, "ssh_port": r.ssh_port, "ssh_user": "root" if ssh == "sshd" else "admin",
            "ssh_key_file": str(keys.client_key), "known_hosts_file": str(keys.known_hosts)}


def _merge_dotted(params: dict, overrides: dict) -> None:
    """Merge ``{"section.key": value}`` overrides into nested ROS parameters ``{"section": {"key": value}}``."""
    for k, v in overrides.items():
        if "." not in k:
            raise ParameterError(f"demo config: node parameter {k!r} must be dotted (section.key)")
        sec, key = k.split(".", 1)
        params.setdefault(sec, {})[key] = v


def build_graph(cfg: DemoConfig, scene: dict, out_dir: Path, duration_s: float) -> GraphPlan:
    """Plan the graph for ``scene`` (a derived scene mapping) and write scene, APS files and launch.yaml."""
    from wiros.sim.scene import Scene

    out_dir.mkdir(parents=True, exist_ok=True)
    run = out_dir / "run"
    run.mkdir(exist_ok=True)
    scene_path = run / "scene.yaml"
    scene_path.write_text(yaml.safe_dump(scene, sort_keys=False))
    sc = Scene.load(scene_path)
    registry = run / "registry"
    registry.mkdir(exist_ok=True)
    for stale in registry.glob("*.json"):
        stale.unlink()
    ssh = ssh_mode(cfg.ssh)
    robot_radio = sc.robots[0]
    plans = []
    for radio in [*sc.aps, robot_radio]:
        assert radio.rx_id is not None, f"{radio.id}: APs and robots have an rx_id (scene defaults)"
        plans.append(RouterPlan(radio.id, radio.rx_id, radio.mac, radio.array.name, radio is robot_radio,
                                free_port(radio.rx_id), free_port("127.0.0.1", socket.SOCK_DGRAM),
                                run / f"router-{radio.id}", radio.channel))
    robot, aps = plans[-1], plans[:-1]
    kidnap = None
    if cfg.kidnap_at_frac is not None:
        kidnap = KidnapSpec(robot_radio.id, duration_s * cfg.kidnap_at_frac, cfg.kidnap_shift_s)
    nodes, missing = {}, {}
    for key in ("bearing", "slam", "localizer", "iot"):
        want = bool(cfg.nodes.get(key, True))
        have = module_available(NODE_MODULES[key])
        nodes[key] = want and have
        if not want:
            missing[key] = "disabled in the demo config"
        elif not have:
            missing[key] = f"module {NODE_MODULES[key]} is not installed yet"
    if nodes.get("iot") and not sc.devices:
        nodes["iot"] = False
        missing["iot"] = f"scene {sc.name} has no IoT devices"
    plan = GraphPlan(scene_path, registry, ssh, robot, aps, [{"id": d.id, "mac": d.mac} for d in sc.devices],
                     kidnap, nodes, missing)

    aps_doc = {"aps": [{"id": a.radio, "rx_id": a.address, "mac": a.mac, "array": a.array,
                        "position": [float(r.pose[0]), float(r.pose[1])], "yaw_deg": float(r.pose[2])}
                       for a, r in zip(aps, sc.aps)]}
    (run / "aps_known.yaml").write_text(yaml.safe_dump(aps_doc, sort_keys=False))
    unknown = {"aps": [{k: v for k, v in e.items() if k not in ("position", "yaw_deg")} for e in aps_doc["aps"]]}
    (run / "aps_unknown.yaml").write_text(yaml.safe_dump(unknown, sort_keys=False))

    env = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    kid_env = {KIDNAP_ENV: kidnap.to_env()} if kidnap else {}
    procs: list[dict[str, Any]] = []
    procs.append({"name": "sim_odom", "module": "wiros.demo.odom",
                  "args": ["--scene", str(scene_path), "--seed", str(cfg.seed), "--robot", robot.radio,
                           "--registry", str(registry)],
                  "env": kid_env, "ready": {"log_line": "sim odometry of .* ready", "timeout_s": 60}})
    if nodes["bearing"]:
        for r in plan.routers:
            params = {"array": r.array, "algorithm": cfg.algorithm, "publish_marker": False, "use_sim_time": True,
                      "status_period_s": 0.25, "queue_depth": CSI_QUEUE_DEPTH, **cfg.bearing_params}
            procs.append({"name": f"bearing_{r.radio}", "node": {
                "module": NODE_MODULES["bearing"], "namespace": f"/{r.radio}", "parameters": params,
                "remappings": {"status": "bearing_status"}}, "ready": {"delay_s": 0.5, "timeout_s": 60}})
    robot_topic = f"/{robot.radio}/bearing_estimate"
    ap_topics = [f"/{a.radio}/bearing_estimate" for a in aps]
    if nodes["slam"]:
        params = {"node": {"aps_file": str(run / "aps_unknown.yaml"), "robot_id": robot.address,
                           "robot_mac": robot.mac, "odom_topic": "/odom",
                           "bearing_topics": [robot_topic, *ap_topics],
                           # the localizer's fixes re-anchor SLAM after the kidnap (a new segment)
                           "relocalization_topic": "/initialpose" if nodes["localizer"] else "",
                           "relocalization_status_topic": "/localizer/status" if nodes["localizer"] else ""},
                  "use_sim_time": True}
        _merge_dotted(params, cfg.slam_params)
        procs.append({"name": "slam", "node": {"module": NODE_MODULES["slam"], "parameters": params},
                      "ready": {"log_line": "slam_node:", "timeout_s": 90}})
    if nodes["localizer"]:
        # AP-side BearingEstimates of the robot's frames, known AP positions; fixes on /initialpose
        params = {"node": {"aps_file": str(run / "aps_known.yaml"), "robot_id": robot.mac,
                           "bearing_topics": ap_topics, "pose_topic": "/initialpose"}, "use_sim_time": True}
        _merge_dotted(params, cfg.localizer_params)
        procs.append({"name": "localizer", "node": {"module": NODE_MODULES["localizer"], "name": "localizer",
                                                     "parameters": params}, "ready": {"delay_s": 0.5}})
    if nodes["iot"]:
        # robot-side bearings of the devices' frames, triangulated along the SLAM pose (raw odometry without SLAM)
        pose = ({"pose_topic": "/slam_node/pose", "pose_type": "pose_cov"} if nodes["slam"] else
                {"pose_topic": "/odom", "pose_type": "odometry"})
        params = {"node": {"robot_id": robot.address, "bearing_topic": robot_topic, **pose}, "use_sim_time": True}
        _merge_dotted(params, cfg.iot_params)
        procs.append({"name": "iot_mapper", "node": {"module": NODE_MODULES["iot"], "name": "iot_mapper",
                                                      "parameters": params}, "ready": {"delay_s": 0.5}})
    lag_topics = [f"/{r.radio}/bearing_status" for r in plan.routers] if nodes["bearing"] else []
    lag_topics += [f"/{r.radio}/status" for r in plan.routers]        # CSI nodes: hold while a router command runs
    procs.append({"name": "clock", "module": "wiros.demo.clock",
                  "args": ["--registry", str(registry), "--end-s", str(duration_s + END_MARGIN_S),
                           *[a for t in [*lag_topics, RECORDER_STATUS_TOPIC] for a in ("--lag-topic", t)]],
                  "ready": {"log_line": "^epoch ", "timeout_s": 30}})
    for r in plan.routers:
        args = ["--id", r.radio, "--scene", str(scene_path), "--address", r.address,
                "--udp-dest", f"127.0.0.1:{r.udp_port}", "--seed", str(cfg.seed), f"--{ssh}",
                "--ssh-port", str(r.ssh_port), "--state-dir", str(r.state_dir), "--registry", str(registry),
                "--source", "wiros.demo.source:make_source"]
        procs.append({"name": f"router_{r.radio}", "module": "wiros.sim.router", "args": args, "env": kid_env,
                      "ready": {"log_line": '"control"', "timeout_s": 60}})
    for r in plan.routers:
        params = {**_prepare_ssh(r, ssh), "udp_bind_address": "127.0.0.1", "udp_port": r.udp_port,
                  "router_address": r.address, "channel": 36 if not r.is_robot else r.channel, "bw": cfg.bw_mhz,
                  "nss_mask": cfg.nss_mask, "retry_attempts": 20, "retry_base_delay_s": 0.5, "retry_max_delay_s": 2.0,
                  "ssh_connect_timeout_s": 5.0, "reconfigure_after_s": 15.0,
                  # the scene clock itself, not /clock: exact frame stamps from the kernel receive times
                  "scene_clock_file": str(registry / CLOCK_FILE),
                  "publish_depth": CSI_QUEUE_DEPTH, "status_period_s": 0.25}
        if r.is_robot:
            params.update(cfg.robot_csi_params)
        else:
            params["mac_filter"] = robot.mac
            params.update(cfg.csi_params)
        procs.append({"name": f"csi_{r.radio}", "node": {"module": NODE_MODULES["csi"], "namespace": f"/{r.radio}",
                                                          "parameters": params},
                      # ready once its router is configured: simulated time starts with every receiver capturing
                      "ready": {"log_line": r"router: configure \(startup\) done", "timeout_s": 90}})
    plan.launch = {"name": f"wiros demo {cfg.scenario}", "env": env, "log_dir": str(run / "logs"),
                   "stop": {"sigint_timeout_s": 6, "sigterm_timeout_s": 3}, "processes": procs}
    (out_dir / "launch.yaml").write_text(
        "# Generated by `wiros demo`; rerun the same graph with: wiros launch " + str(out_dir / "launch.yaml") + "\n"
        + yaml.safe_dump(plan.launch, sort_keys=False))
    return plan


__all__ = ["CSI_QUEUE_DEPTH", "END_MARGIN_S", "GraphPlan", "NODE_MODULES", "RECORDER_STATUS_TOPIC", "RouterPlan",
           "build_graph", "module_available", "ssh_mode"]
