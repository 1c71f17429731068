"""The layers of docs/architecture.md, checked on the source: the core (csi, bearing, factors, sim and the apps'
solvers) imports neither rclpy nor the ROS layer (wiros.ros), at module level or inside functions; and no module of
wiros/ or apps/ takes part in an import circle. Also the rules of CONTRIBUTING.md "Layers": each layer imports only the
layers it may (:data:`MAY_IMPORT`), and only the ROS layer and four named tool modules import ROS at all."""

from __future__ import annotations

import ast
import re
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


# ---------------------------------------------------------------------------------------------------------------
# No import circles among the modules of wiros/ and apps/

TREES = ("wiros", "apps")


def _app_aliases(root: Path) -> dict[str, str]:
    """Source dir -> installed package name (``apps/slam`` -> ``wiros_slam``), from pyproject's package-dir."""
    import tomllib
    pyproject = root / "pyproject.toml"
    if not pyproject.exists():
        return {}
    dirs = tomllib.loads(pyproject.read_text()).get("tool", {}).get("setuptools", {}).get("package-dir", {})
    return {src.strip("/"): name for name, src in dirs.items()}


def _module_index(root: Path) -> dict[str, Path]:
    """Every importable name of every module under :data:`TREES` -> its file (an app module has two names:
    ``apps.slam.backend`` and ``wiros_slam.backend``)."""
    aliases = _app_aliases(root)
    index: dict[str, Path] = {}
    for tree in TREES:
        for path in sorted((root / tree).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            names = [".".join(parts)]
            for src, alias in aliases.items():
                prefix = src.split("/")
                if parts[:len(prefix)] == prefix:
                    names.append(".".join([alias, *parts[len(prefix):]]))
            for name in names:
                index[name] = path
    return index


def _runtime_nodes(tree: ast.AST):
    """All nodes except the bodies of ``if TYPE_CHECKING:`` (imports a type checker reads and Python never runs)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def _import_graph(root: Path) -> dict[Path, dict[Path, int]]:
    """module file -> {imported module file: line of the first such import}, over imports at module level and
    inside functions (relative ones resolved), for the modules of :func:`_module_index` only."""
    index = _module_index(root)
    names_of: dict[Path, str] = {}
    for name, path in index.items():
        names_of.setdefault(path, name)
    graph: dict[Path, dict[Path, int]] = {}
    for path, own in names_of.items():
        package = own if path.name == "__init__.py" else own.rpartition(".")[0]
        edges: dict[Path, int] = {}
        for node in _runtime_nodes(ast.parse(path.read_text(), str(path))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    base = ".".join(up + ([base] if base else []))
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in index else base for a in node.names]
            for target in targets:
                while target and target not in index:        # import a.b.c of a non-module attribute: a.b
                    target = target.rpartition(".")[0]
                dep = index.get(target)
                if dep is not None and dep != path:
                    edges.setdefault(dep, node.lineno)
        graph[path] = edges
    return graph


def _cyclic_groups(graph: dict[Path, dict[Path, int]]) -> list[set[Path]]:
    """The strongly connected groups of more than one module (Tarjan): each holds at least one import circle."""
    order: dict[Path, int] = {}
    low: dict[Path, int] = {}
    stack: list[Path] = []
    on_stack: set[Path] = set()
    groups: list[set[Path]] = []

    def visit(v: Path) -> None:
        order[v] = low[v] = len(order)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, {}):
            if w not in order:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], order[w])
        if low[v] == order[v]:
            group = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.add(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(group)

    for v in sorted(graph):
        if v not in order:
            visit(v)
    return groups


def _shortest_cycle(graph: dict[Path, dict[Path, int]], group: set[Path]) -> list[tuple[Path, int]]:
    """A shortest circle through the group's first module (breadth first), as ``[(module, line of its import of
    the next), ...]``; the first module is implicitly repeated at the end."""
    start = min(group)
    parent: dict[Path, Path] = {}
    queue = [start]
    while queue:
        v = queue.pop(0)
        nxt = [w for w in sorted(graph[v]) if w in group]
        if start in nxt:
            path = [v]
            while path[-1] != start:
                path.append(parent[path[-1]])
            path.reverse()
            return [(m, graph[m][path[(i + 1) % len(path)]]) for i, m in enumerate(path)]
        for w in nxt:
            if w not in parent and w != start:
                parent[w] = v
                queue.append(w)
    raise AssertionError(f"no circle through {start} in its strongly connected group")


def _import_cycles(root: Path) -> list[list[tuple[Path, int]]]:
    """One import circle per strongly connected group of the modules under ``root`` (see :func:`_shortest_cycle`)."""
    graph = _import_graph(root)
    return [_shortest_cycle(graph, group) for group in _cyclic_groups(graph)]


def _describe(cycle: list[tuple[Path, int]], root: Path) -> str:
    return " -> ".join(f"{m.relative_to(root)}:{line}" for m, line in cycle) + f" -> {cycle[0][0].relative_to(root)}"


def test_no_import_cycles():
    graph = _import_graph(ROOT)
    found = [f"{_describe(_shortest_cycle(graph, g), ROOT)}\n    (tied up: "
             f"{', '.join(str(m.relative_to(ROOT)) for m in sorted(g))})" for g in _cyclic_groups(graph)]
    assert not found, "import circles (module:line of its import of the next):\n" + "\n".join(found)


def test_the_cycle_finder_reports_a_cycle(tmp_path):
    """The check can fail: a circle closed by a function-level, relative import through an app alias is found,
    and a ``TYPE_CHECKING`` import is not one."""
    (tmp_path / "pyproject.toml").write_text('[tool.setuptools.package-dir]\nmyapp = "apps/my"\n')
    (tmp_path / "wiros" / "sub").mkdir(parents=True)
    (tmp_path / "apps" / "my").mkdir(parents=True)
    (tmp_path / "wiros" / "__init__.py").write_text("")
    (tmp_path / "wiros" / "sub" / "__init__.py").write_text("")
    (tmp_path / "wiros" / "sub" / "a.py").write_text("from wiros.sub import b\n")
    (tmp_path / "wiros" / "sub" / "b.py").write_text("import os\n\n\ndef f():\n    from myapp.c import x\n")
    (tmp_path / "wiros" / "sub" / "t.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                                                     "    from wiros.sub import a\n")
    (tmp_path / "apps" / "my" / "__init__.py").write_text("")
    (tmp_path / "apps" / "my" / "c.py").write_text("from .d import y\nx = 1\n")
    (tmp_path / "apps" / "my" / "d.py").write_text("import wiros.sub.a\nimport wiros.sub.t\ny = 2\n")
    cycles = _import_cycles(tmp_path)
    assert [_describe(c, tmp_path) for c in cycles] == [
        "apps/my/c.py:1 -> apps/my/d.py:1 -> wiros/sub/a.py:1 -> wiros/sub/b.py:5 -> apps/my/c.py"]
    (tmp_path / "wiros" / "sub" / "b.py").write_text("import os\n")
    assert _import_cycles(tmp_path) == []


# ---------------------------------------------------------------------------------------------------------------
# Which layer may import which (CONTRIBUTING.md "Layers"), on the import graph above: relative imports resolved,
# imports inside functions included, ``if TYPE_CHECKING:`` imports left out

CORE_PACKAGES = ("csi", "bearing", "sim", "factors")       # wiros/<package>/ is the layer <package>
TOOL_PACKAGES = ("cli", "demo", "launch", "verify", "view")
# the arrows of the diagram in docs/architecture.md: a layer may import itself and every layer it reaches along them
ARROWS: dict[str, tuple[str, ...]] = {
    "leaf": (),                                 # wiros/*.py: no wiros package
    "csi": ("leaf",),
    "bearing": ("csi",),
    "sim": ("bearing",),                        # not the other way: bearing never imports sim
    "factors": ("bearing",),
    "app": ("sim", "factors"),                  # an app's solver modules; of the apps, its own only
    "ros": ("sim", "factors"),                  # wiros/ros: never an app or a tool
    "app node": ("app", "ros"),                 # apps/<app>/node.py; of the apps, its own only
    "tool": ("app node",),                      # cli, demo, launch, verify, view, python -m wiros
}


def _reach(layer: str) -> set[str]:
    out = {layer}
    for below in ARROWS[layer]:
        out |= _reach(below)
    return out


MAY_IMPORT: dict[str, set[str]] = {layer: _reach(layer) for layer in ARROWS}


def _layer(rel: Path) -> tuple[str | None, str | None]:
    """(layer, app) of a module path relative to the repository root; layer None: the module is in no layer."""
    parts = rel.parts
    if parts[0] == "apps":
        return ("app node" if parts[2:] == ("node.py",) else "app"), parts[1]
    if len(parts) == 2:
        return ("tool" if rel.name == "__main__.py" else "leaf"), None
    if parts[1] in CORE_PACKAGES:
        return parts[1], None
    if parts[1] == "ros":
        return "ros", None
    return ("tool" if parts[1] in TOOL_PACKAGES else None), None


def _layer_violations(root: Path) -> list[str]:
    """Every import of a layer that its importer may not import (``module:line -> imported module``), and every
    module that belongs to no layer."""
    found = []
    for path, deps in sorted(_import_graph(root).items()):
        rel = path.relative_to(root)
        layer, app = _layer(rel)
        if layer is None:
            found.append(f"{rel}: in no layer (a new package: add it to the layers of this test and "
                         f"docs/architecture.md)")
            continue
        for dep, line in sorted(deps.items(), key=lambda d: (d[1], d[0])):
            dep_layer, dep_app = _layer(dep.relative_to(root))
            other_app = dep_app is not None and dep_app != app and layer != "tool"
            if dep_layer not in MAY_IMPORT[layer] or other_app:
                found.append(f"{rel}:{line} ({layer}) -> {dep.relative_to(root)} ({dep_layer})")
    return found


def test_layers_import_only_what_they_may():
    found = _layer_violations(ROOT)
    assert not found, "imports across the layers of CONTRIBUTING.md:\n" + "\n".join(found)


def test_the_layer_check_reports_upward_imports(tmp_path):
    """The check can fail: an upward relative import, a leaf importing a package inside a function, an app solver
    importing the ROS layer or another app (through its installed name), and a module in no layer are reported."""
    (tmp_path / "pyproject.toml").write_text('[tool.setuptools.package-dir]\nother = "apps/other"\n')
    files = {
        "wiros/__init__.py": "", "wiros/errors.py": "", "wiros/csi/__init__.py": "", "wiros/bearing/__init__.py": "",
        "wiros/ros/__init__.py": "", "wiros/ros/convert.py": "", "wiros/cli/__init__.py": "",
        "wiros/csi/frames.py": "from ..bearing import types\n",
        "wiros/bearing/types.py": "from wiros.csi import frames\nfrom wiros import errors\n",
        "wiros/mapping.py": "import os\n\n\ndef f():\n    from wiros.csi.frames import Frame\n",
        "wiros/cli/run.py": "import wiros.ros.convert\nimport other.solver\nfrom apps.one import node\n",
        "wiros/extra/thing.py": "",
        "apps/one/__init__.py": "", "apps/other/__init__.py": "", "apps/other/solver.py": "",
        "apps/one/solver.py": "from wiros.bearing.types import x\nfrom wiros.ros import convert\nimport other.solver\n",
        "apps/one/node.py": "from wiros.ros.convert import y\nfrom . import solver\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert _layer_violations(tmp_path) == [
        "apps/one/solver.py:2 (app) -> wiros/ros/convert.py (ros)",
        "apps/one/solver.py:3 (app) -> apps/other/solver.py (app)",
        "wiros/csi/frames.py:1 (csi) -> wiros/bearing/types.py (bearing)",
        "wiros/extra/thing.py: in no layer (a new package: add it to the layers of this test and "
        "docs/architecture.md)",
        "wiros/mapping.py:5 (leaf) -> wiros/csi/frames.py (csi)",
    ]


# ---------------------------------------------------------------------------------------------------------------
# The modules that talk to ROS are the ROS layer and four named tool modules; nothing else imports rclpy, a ROS
# message/interface package or wiros.ros (at module level or inside functions): the leaf modules, the core, the
# apps' solvers, and the ROS-free tools (wiros.view's state, messages, truth, server, bag and app among them)

ROS_TOOL_MODULES = {"wiros/demo/clock.py", "wiros/demo/odom.py", "wiros/demo/recorder.py", "wiros/view/live.py"}
ROS_PACKAGES = ("rclpy", "rcl_interfaces", "rosidl_runtime_py", "rosidl_parser", "ament_index_python", "rosbag2_py",
                "tf2_ros", "message_filters")


def _is_ros_module(module: str) -> bool:
    """rclpy and the ROS 2 Python packages, any message/service/interface package (``*_msgs``, ``*_srvs``,
    ``*_interfaces``, e.g. rf_msgs, builtin_interfaces) and wiros.ros. Not rosbags (pure Python, no ROS)."""
    top = module.split(".")[0]
    return (top in ROS_PACKAGES or top.endswith(("_msgs", "_srvs", "_interfaces"))
            or module == "wiros.ros" or module.startswith("wiros.ros."))


def _in_ros_layer(rel: Path) -> bool:
    return rel.parts[:2] == ("wiros", "ros") or _layer(rel)[0] == "app node" or rel.as_posix() in ROS_TOOL_MODULES


def _ros_imports_outside_the_ros_layer(root: Path) -> list[str]:
    found = []
    for tree in TREES:
        for path in sorted((root / tree).rglob("*.py")):
            rel = path.relative_to(root)
            if not _in_ros_layer(rel):
                found += [f"{rel}:{line} imports {mod}" for line, mod in sorted(_imports(path))
                          if _is_ros_module(mod)]
    return found


def test_only_the_ros_layer_imports_ros():
    found = _ros_imports_outside_the_ros_layer(ROOT)
    assert not found, "ROS imports outside wiros/ros, apps/*/node.py and " + ", ".join(
        sorted(ROS_TOOL_MODULES)) + ":\n" + "\n".join(found)


def test_the_ros_check_reports_a_ros_import(tmp_path):
    """The check can fail: rclpy inside a function of the view's state and a message package in a leaf module are
    reported; the ROS layer, the named tool modules and rosbags are not."""
    files = {
        "wiros/view/state.py": "import json\n\n\ndef f():\n    import rclpy\n",
        "wiros/htmlpage.py": "from sensor_msgs.msg import Image\n",
        "wiros/view/live.py": "import rclpy\n",
        "wiros/ros/convert.py": "from builtin_interfaces.msg import Time\n",
        "apps/one/node.py": "from rclpy.node import Node\nimport wiros.ros.convert\n",
        "apps/one/solver.py": "import rosbags\nfrom wiros.rosette import x\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    assert _ros_imports_outside_the_ros_layer(tmp_path) == [
        "wiros/htmlpage.py:1 imports sensor_msgs.msg", "wiros/view/state.py:5 imports rclpy"]


def _diagram_arrows(markdown: str) -> set[tuple[str, str]]:
    """The ``a --> b`` arrows of the first mermaid block of a markdown text, as (layer, layer)."""
    block = markdown.split("```mermaid", 1)[1].split("```", 1)[0]
    layer = {"appnode": "app node"}
    return {(layer.get(a, a), layer.get(b, b)) for a, b in re.findall(r"^\s*(\w+)\s*-->\s*(\w+)\s*$", block, re.M)}


def test_the_diagram_of_docs_architecture_is_the_rule():
    drawn = _diagram_arrows((ROOT / "docs" / "architecture.md").read_text())
    rule = {(layer, below) for layer, belows in ARROWS.items() for below in belows}
    assert drawn == rule, f"docs/architecture.md draws {sorted(drawn - rule)} and lacks {sorted(rule - drawn)}"
