"""ament index registration of the wiros executables (``ros2 run PKG EXE`` resolution, as ros2run does it)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ament = pytest.importorskip("ament_index_python.packages", reason="ament_index_python not installed")

REPO_ROOT = Path(__file__).resolve().parents[1]


def _load_tool():
    spec = importlib.util.spec_from_file_location("register_ament", REPO_ROOT / "tools" / "register_ament.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


tool = _load_tool()


def _ros2_run_path(pkg: str, exe: str) -> Path:
    """What ``ros2 run pkg exe`` would execute: <prefix of pkg>/lib/<pkg>/<exe>, which must be executable."""
    prefix = Path(ament.get_package_prefix(pkg))
    path = prefix / "lib" / pkg / exe
    assert path.is_file(), f"{path} missing"
    assert os.access(path, os.X_OK), f"{path} not executable"
    return path


@pytest.mark.parametrize("pkg,exe,script", tool.ENTRIES)
def test_registered_executable_resolves(pkg: str, exe: str, script: str, monkeypatch) -> None:
    monkeypatch.setenv("AMENT_PREFIX_PATH", os.environ.get("AMENT_PREFIX_PATH") or sys.prefix)
    try:
        prefix = Path(ament.get_package_prefix(pkg))
    except ament.PackageNotFoundError:
        pytest.skip(f"{pkg} not registered in {os.environ['AMENT_PREFIX_PATH']}; run 'make setup'")
    wrapper = _ros2_run_path(pkg, exe)
    assert (prefix / "share" / pkg / "package.xml").is_file()
    target = prefix / "bin" / script
    assert target.is_file(), f"wrapper {wrapper} points at missing console script {target}"
    assert f"bin/{script}" in wrapper.read_text()


def test_wrapper_execs_console_script_with_arguments(tmp_path: Path, monkeypatch) -> None:
    prefix = tmp_path / "prefix"
    (prefix / "bin").mkdir(parents=True)
    for _pkg, _exe, script in tool.ENTRIES:
        fake = prefix / "bin" / script
        fake.write_text(f'#!/bin/sh\necho "{script} ran with: $*"\n')
        fake.chmod(0o755)
    assert tool.register(prefix)  # first run writes everything
    assert tool.register(prefix) == []  # idempotent
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    assert set(ament.get_packages_with_prefixes()) >= {pkg for pkg, _, _ in tool.ENTRIES}
    for pkg, exe, script in tool.ENTRIES:
        wrapper = _ros2_run_path(pkg, exe)
        assert Path(ament.get_package_prefix(pkg)) == prefix
        out = subprocess.run([str(wrapper), "--ros-args", "-p", "x:=1"], capture_output=True, text=True,
                             timeout=30, check=True).stdout
        assert out.strip() == f"{script} ran with: --ros-args -p x:=1"


def test_unregistered_package_is_not_found(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    with pytest.raises(ament.PackageNotFoundError):
        ament.get_package_prefix("wiros_csi")
