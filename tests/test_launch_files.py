"""The ROS 2 launch files in launch/ compile and name only executables registered by tools/register_ament.py
(launch_ros is not on PyPI, so they cannot run here); the shipped launch/demo YAML configs validate."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tools"))
from register_ament import ENTRIES  # noqa: E402

LAUNCH_FILES = sorted((ROOT / "launch").glob("*.launch.py"))


def test_there_is_a_launch_file():
    assert LAUNCH_FILES


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_compiles_and_uses_registered_executables(path):
    src = path.read_text()
    tree = ast.parse(src, str(path))
    compile(tree, str(path), "exec")
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description" for n in tree.body)
    pairs = set()
    for node in ast.walk(tree):     # module-level ("pkg", "exe") tuples and Node(package=..., executable=...)
        if isinstance(node, ast.Tuple) and len(node.elts) == 2 and all(isinstance(e, ast.Constant) and
                                                                        isinstance(e.value, str) for e in node.elts):
            pairs.add((node.elts[0].value, node.elts[1].value))
        if isinstance(node, ast.Call) and getattr(node.func, "id", "") == "Node":
            kw = {k.arg: k.value for k in node.keywords}
            if isinstance(kw.get("package"), ast.Constant):
                pairs.add((kw["package"].value, kw["executable"].value))
    registered = {(pkg, exe) for pkg, exe, _ in ENTRIES}
    used = {p for p in pairs if p[0] in {pkg for pkg, _, _ in ENTRIES} or p[1] in {e for _, e, _ in ENTRIES}}
    assert used, "the launch file names no wiros executable"
    assert used <= registered, used - registered


def test_demo_config_and_generated_launch_validate(tmp_path):
    from wiros.demo.graph import build_graph
    from wiros.demo.scenario import DemoConfig, derive_scene
    from wiros.launch import build_command, load_config

    cfg = DemoConfig.load("slam")
    plan = build_graph(cfg, derive_scene(cfg, 2), tmp_path, 10.0)
    launch = load_config(tmp_path / "launch.yaml", run_dir=tmp_path / "run")
    names = [p.name for p in launch.processes]
    assert names.index("clock") < names.index("router_ap1") < names.index("csi_ap1")
    assert sum(n.startswith("router_") for n in names) == len(plan.routers) == 3
    for spec in launch.processes:
        argv = build_command(spec, launch, tmp_path / "run")
        assert argv[0] == sys.executable


def test_demo_ports_avoid_the_ephemeral_range_and_the_dds_ports(monkeypatch):
    """The demo picks its routers' ports before starting 26 processes: a port from the kernel's ephemeral range
    could go to another socket meanwhile (a CSI node once failed to bind its UDP port in CI), and the DDS domain's
    own ports are taken by the nodes' participants."""
    import socket

    from wiros.demo.graph import PORT_MIN, dds_port_band, ephemeral_port_range, free_port

    monkeypatch.setenv("ROS_DOMAIN_ID", "42")
    low, high = ephemeral_port_range()
    assert 1024 <= low < high <= 65535
    band = dds_port_band(42)
    assert band.start == 7400 + 250 * 42 and len(band) == 250
    ports = [free_port("127.0.0.1", socket.SOCK_DGRAM) for _ in range(200)]
    assert len(set(ports)) == len(ports)                       # never the same port twice
    assert all(PORT_MIN <= p < low and p not in band for p in ports)
    tcp = free_port("127.0.0.1")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", tcp))                             # free when handed out
