#!/usr/bin/env python3
"""Register wiros' console scripts in the venv's ament index, so ``ros2 run PKG EXE`` can find them.

For each (ROS package, executable, console script) this writes, under the prefix (default: the venv):

- ``share/ament_index/resource_index/packages/<pkg>``  empty marker: the package exists in this prefix
- ``share/<pkg>/package.xml``                          minimal manifest
- ``lib/<pkg>/<exe>``                                  executable wrapper exec'ing ``bin/<console script>``

``ros2 run`` resolves the prefix with ``ament_index_python.get_package_prefix(pkg)`` and runs
``<prefix>/lib/<pkg>/<exe>``. Idempotent: files are only rewritten when their content changes.

Usage: register_ament.py [--prefix VENV]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# (ROS package, executable, console script in pyproject's [project.scripts])
ENTRIES: tuple[tuple[str, str, str], ...] = (
    ("wiros_csi", "csi_node", "csi_node"),
    ("wiros_bearing", "bearing_node", "bearing_node"),
    ("wiros_sim", "virtual_router", "virtual_router"),
    ("kidnapped", "localizer", "localizer"),
    ("wiros_slam", "slam_node", "slam_node"),
    ("iot_mapping", "iot_mapper", "iot_mapper"),
)

VERSION = "0.1.0"

_PACKAGE_XML = """<?xml version="1.0"?>
<package format="3">
  <name>{pkg}</name>
  <version>{version}</version>
  <description>wiros executables ({exes}); registered from the wiros Python package.</description>
  <maintainer email="wiros@example.com">wiros developers</maintainer>
  <license>Apache-2.0</license>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rf_msgs</exec_depend>
  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
"""

# Relative to the wrapper's own location (<prefix>/lib/<pkg>/<exe>) so it follows the prefix it was written into.
_WRAPPER = """#!/bin/sh
# ros2 run entry point for {pkg}/{exe}: runs the wiros console script '{script}' of this prefix.
here=$(dirname -- "$(readlink -f -- "$0")")
exec "$here/../../bin/{script}" "$@"
"""


def _write(path: Path, text: str, mode: int | None = None) -> bool:
    """Write ``text`` to ``path`` if different; returns whether it changed anything."""
    changed = not path.is_file() or path.read_text(encoding="utf-8") != text
    if changed:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        tmp.replace(path)
    if mode is not None and (path.stat().st_mode & 0o777) != mode:
        path.chmod(mode)
        changed = True
    return changed


def register(prefix: Path, entries: tuple[tuple[str, str, str], ...] = ENTRIES) -> list[str]:
    """Register ``entries`` in ``prefix``; returns human-readable lines describing what changed."""
    changes: list[str] = []
    by_pkg: dict[str, list[tuple[str, str]]] = {}
    for pkg, exe, script in entries:
        by_pkg.setdefault(pkg, []).append((exe, script))
    for pkg, items in by_pkg.items():
        marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / pkg
        if _write(marker, ""):
            changes.append(f"marker {marker}")
        manifest = prefix / "share" / pkg / "package.xml"
        if _write(manifest, _PACKAGE_XML.format(pkg=pkg, version=VERSION, exes=", ".join(e for e, _ in items))):
            changes.append(f"manifest {manifest}")
        for exe, script in items:
            if not (prefix / "bin" / script).is_file():
                print(f"register_ament: warning: console script {prefix / 'bin' / script} missing "
                      f"(pip install -e . first); {pkg}/{exe} will not run", file=sys.stderr)
            wrapper = prefix / "lib" / pkg / exe
            if _write(wrapper, _WRAPPER.format(pkg=pkg, exe=exe, script=script), 0o755):
                changes.append(f"wrapper {wrapper}")
    return changes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--prefix", type=Path, default=Path(os.environ.get("VIRTUAL_ENV") or sys.prefix),
                        help="ament prefix to register into (default: the running venv)")
    args = parser.parse_args(argv)
    prefix = args.prefix.resolve()
    if not prefix.is_dir():
        print(f"register_ament: {prefix}: no such directory", file=sys.stderr)
        return 2
    changes = register(prefix)
    for line in changes:
        print(f"register_ament: wrote {line}")
    print(f"register_ament: {len(ENTRIES)} executables registered in {prefix}"
          + ("" if changes else " (already up to date)"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
