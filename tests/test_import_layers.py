"""The layers of docs/architecture.md, checked on the source: the core (csi, bearing, factors, sim and the apps'
solvers) imports neither rclpy nor the ROS layer (wiros.ros), at module level or inside functions."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE = ["wiros/csi", "wiros/bearing", "wiros/factors", "wiros/sim", "wiros/convention.py", "wiros/arrays.py",
        "wiros/aps.py", "wiros/poses.py", "wiros/io.py", "wiros/errors.py"]
APP_ADAPTERS = {"node.py"}                                # apps/<app>/node.py is the app's ROS adapter
ROS_MODULES = ("rclpy", "wiros.ros", "rosidl_runtime_py", "rf_msgs", "std_msgs", "geometry_msgs", "nav_msgs")


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.lineno, node.module))
    return out


def _core_files() -> list[Path]:
    files = []
    for entry in CORE:
        p = ROOT / entry
        files += sorted(p.rglob("*.py")) if p.is_dir() else [p]
    for app in sorted((ROOT / "apps").iterdir()):
        if app.is_dir():
            files += [f for f in sorted(app.glob("*.py")) if f.name not in APP_ADAPTERS]
    return files


@pytest.mark.parametrize("path", _core_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_core_module_imports_no_ros(path):
    bad = [(line, mod) for line, mod in _imports(path) if mod.split(".")[0] in ROS_MODULES[:1]
           or any(mod == r or mod.startswith(r + ".") for r in ROS_MODULES)]
    assert not bad, f"{path.relative_to(ROOT)} imports the ROS layer: {bad}"


def test_the_walker_finds_ros_imports(tmp_path):
    """The check can fail: a module importing rclpy inside a function is caught."""
    f = tmp_path / "m.py"
    f.write_text("def f():\n    from rclpy.node import Node\n    import wiros.ros.convert\n")
    assert [m for _, m in _imports(f)] == ["rclpy.node", "wiros.ros.convert"]
