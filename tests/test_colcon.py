"""colcon workspace install (issue #18): ``colcon build`` in a workspace holding this repository builds rf_msgs,
installs the ament_python packages under ``ros_packages/`` with their executables in ``install/<pkg>/lib/<pkg>/``
and registers them in the ament index, so ``ros2 run kidnapped localizer`` finds the localizer.

The fast tests check the manifests against pyproject's console scripts and tools/register_ament.py's ENTRIES. The
slow ones build a temporary workspace with colcon from PyPI against the venv's ROS packages, resolve every executable
the way ``ros2 run`` does (ament index -> ``<prefix>/lib/<pkg>/<exe>``) from the install space alone, and start each
one (``--help``; the localizer for real, on loopback).
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import threading
import time
import tomllib
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ament = pytest.importorskip("ament_index_python.packages", reason="ament_index_python not installed")

REPO_ROOT = Path(__file__).resolve().parents[1]
ROS_PACKAGES = REPO_ROOT / "ros_packages"
PROJECT = tomllib.loads((REPO_ROOT / "pyproject.toml").read_text(encoding="utf-8"))
VERSION = PROJECT["project"]["version"]
SCRIPTS = PROJECT["project"]["scripts"]
CORE = "wiros"                      # the ament_python package that installs the Python code and the `wiros` CLI
NO_ROS = {"wiros_sim"}              # executable packages whose executables do not use rclpy / rf_msgs
COLCON = Path(sys.executable).with_name("colcon")


def _load_tool():
    spec = importlib.util.spec_from_file_location("register_ament", REPO_ROOT / "tools" / "register_ament.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


ENTRIES = _load_tool().ENTRIES                           # (ROS package, executable, console script)
EXECUTABLES = (*ENTRIES, (CORE, "wiros", "wiros"))
EXE_PACKAGES = sorted({pkg for pkg, _, _ in ENTRIES})
WORKSPACE = {"rf_msgs": "ros.ament_cmake", CORE: "ros.ament_python",
             **{pkg: "ros.ament_python" for pkg in EXE_PACKAGES}}


def _require_colcon() -> None:
    if not COLCON.is_file():
        pytest.fail(f"{COLCON} missing: requirements.txt pins colcon-common-extensions; run 'make setup'")


def _ros_env(tmp: Path) -> dict[str, str]:
    """The caller's environment with the venv as the ROS underlay, and the isolation tools/run_tests.sh sets up."""
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["AMENT_PREFIX_PATH"] = env.get("AMENT_PREFIX_PATH") or sys.prefix
    env["COLCON_HOME"] = str(tmp / "colcon_home")        # no user defaults / mixins
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    if env.get("ROS_DOMAIN_ID", "0") == "0":
        env["ROS_DOMAIN_ID"] = "73"
    env.setdefault("ROS_HOME", str(tmp / "ros_home"))
    env.setdefault("ROS_LOG_DIR", str(tmp / "ros_log"))
    return env


def _setup_args(pkg_dir: Path, monkeypatch) -> dict:
    """The arguments ``pkg_dir/setup.py`` passes to setup(), read as colcon reads them (run in its directory)."""
    import setuptools  # noqa: F401 - first, so that distutils is setuptools' own
    from distutils.core import run_setup

    monkeypatch.chdir(pkg_dir)
    dist = run_setup(str(pkg_dir / "setup.py"), stop_after="init")
    return {"packages": list(dist.packages or []), "package_dir": dict(dist.package_dir or {}),
            "entry_points": dict(dist.entry_points or {}), "data_files": list(dist.data_files or []),
            "version": dist.get_version()}


# ---------------------------------------------------------------------------------------------- manifests (fast)

def test_every_console_script_has_a_ros_package() -> None:
    dirs = {p.name for p in ROS_PACKAGES.iterdir() if (p / "package.xml").is_file()}
    assert dirs == {CORE, *EXE_PACKAGES}, "ros_packages/ must hold exactly the core and each `ros2 run` package"
    assert set(SCRIPTS) == {script for _, _, script in EXECUTABLES}, \
        "every console script in pyproject is installed by one ROS package (tools/register_ament.py ENTRIES)"


@pytest.mark.parametrize("pkg", [CORE, *EXE_PACKAGES])
def test_manifest_is_format_3_ament_python(pkg: str) -> None:
    root = ET.parse(ROS_PACKAGES / pkg / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == pkg
    assert root.findtext("version") == VERSION, "package.xml version must follow pyproject's"
    assert root.findtext("export/build_type") == "ament_python"
    for tag in ("description", "maintainer", "license"):
        assert (root.findtext(tag) or "").strip(), f"{pkg}/package.xml: <{tag}> is required"
    deps = {e.text for e in root.findall("exec_depend")}
    if pkg == CORE:
        assert {"rclpy", "rf_msgs"} <= deps
    else:
        assert CORE in deps, f"{pkg} runs code installed by {CORE}"
        if pkg not in NO_ROS:
            assert {"rclpy", "rf_msgs"} <= deps
    marker = ROS_PACKAGES / pkg / "resource" / pkg
    assert marker.is_file() and marker.stat().st_size == 0
    cfg = (ROS_PACKAGES / pkg / "setup.cfg").read_text(encoding="utf-8").split()
    assert f"script_dir=$base/lib/{pkg}" in cfg and f"install_scripts=$base/lib/{pkg}" in cfg


@pytest.mark.parametrize("pkg", [CORE, *EXE_PACKAGES])
def test_setup_py_installs_the_console_scripts(pkg: str, monkeypatch) -> None:
    args = _setup_args(ROS_PACKAGES / pkg, monkeypatch)
    assert args["version"] == VERSION
    expected = sorted(f"{exe} = {SCRIPTS[script]}" for p, exe, script in EXECUTABLES if p == pkg)
    assert sorted(args["entry_points"]["console_scripts"]) == expected
    data = {dest: list(files) for dest, files in args["data_files"]}
    assert data["share/ament_index/resource_index/packages"] == [f"resource/{pkg}"]
    assert data[f"share/{pkg}"] == ["package.xml"]
    tool = PROJECT["tool"]["setuptools"]
    if pkg == CORE:
        assert args["packages"] == tool["packages"] and args["package_dir"] == tool["package-dir"]
        for top in {p.split(".")[0] for p in args["packages"]}:
            src = ROS_PACKAGES / CORE / tool["package-dir"].get(top, top)
            assert (src / "__init__.py").is_file(), f"{src} (a symlink into the repository) does not resolve"
        assert data[f"share/{CORE}/launch"] == ["launch/wiros_demo.launch.py"]
    else:
        assert args["packages"] == [], f"{pkg} installs only executables; the code comes from {CORE}"


def test_colcon_discovers_exactly_the_workspace_packages(tmp_path: Path) -> None:
    """No venv, build output or test data is taken for a package; none of ours is missed."""
    _require_colcon()
    out = subprocess.run([str(COLCON), "--log-base", os.devnull, "list", "--base-paths", str(REPO_ROOT)],
                         cwd=tmp_path, env=_ros_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    found = {}
    for line in out.stdout.splitlines():
        name, path, kind = line.split("\t")
        found[name] = kind.strip("()")
    assert found == WORKSPACE, out.stdout


# ----------------------------------------------------------------------------------- a built workspace (slow)

@pytest.fixture(scope="module")
def workspace(tmp_path_factory) -> dict:
    """``colcon build`` of a workspace whose src/ holds this repository; returns paths and the sourced env."""
    _require_colcon()
    tmp = tmp_path_factory.mktemp("colcon")
    ws = tmp / "ws"
    (ws / "src").mkdir(parents=True)
    (ws / "src" / "wiros").symlink_to(REPO_ROOT, target_is_directory=True)
    env = _ros_env(tmp)
    env["CMAKE_PREFIX_PATH"] = os.pathsep.join(p for p in (sys.prefix, env.get("CMAKE_PREFIX_PATH")) if p)
    t0 = time.monotonic()
    build = subprocess.run(
        [str(COLCON), "build", "--event-handlers", "console_cohesion+", "summary+",
         "--cmake-args", f"-DPython3_EXECUTABLE={sys.executable}", "-DBUILD_TESTING=OFF"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=840)
    log = build.stdout + build.stderr
    if build.returncode:
        pytest.fail(f"colcon build failed ({build.returncode}):\n{log[-6000:]}")
    install = ws / "install"
    # what a user does: source the underlay (here the venv), then the workspace
    sourced = subprocess.run(["sh", "-c", '. "$1/setup.sh" && env -0', "sh", str(install)], env=env,
                             capture_output=True, timeout=60, check=True).stdout
    run_env = dict(item.split("=", 1) for item in sourced.decode().split("\0") if "=" in item)
    return {"ws": ws, "install": install, "env": run_env, "log": log, "seconds": time.monotonic() - t0}


def _install_only(ws: dict, without: str | None = None) -> str:
    """The sourced AMENT_PREFIX_PATH reduced to the install space (the venv's registrations cannot mask a gap)."""
    prefixes = [p for p in ws["env"]["AMENT_PREFIX_PATH"].split(os.pathsep)
                if Path(p).parent == ws["install"] and Path(p).name != without]
    assert prefixes
    return os.pathsep.join(prefixes)


def _ros2_run_path(pkg: str, exe: str) -> Path:
    """What ``ros2 run pkg exe`` executes: the executable ``exe`` in ``<prefix of pkg>/lib/<pkg>/``."""
    path = Path(ament.get_package_prefix(pkg)) / "lib" / pkg / exe
    assert path.is_file() and os.access(path, os.X_OK), f"{path} missing or not executable"
    return path


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_build_installs_and_registers_every_package(workspace: dict, monkeypatch) -> None:
    install = workspace["install"]
    assert "implicitly" not in workspace["log"], "a package relies on colcon-ros installing its marker/manifest"
    monkeypatch.setenv("AMENT_PREFIX_PATH", _install_only(workspace))
    assert set(ament.get_packages_with_prefixes()) == set(WORKSPACE)
    for pkg in WORKSPACE:
        assert ament.get_package_prefix(pkg) == str(install / pkg)
        assert (install / pkg / "share" / pkg / "package.xml").is_file()
        exes = sorted(p.name for p in (install / pkg / "lib" / pkg).glob("*") if os.access(p, os.X_OK)) \
            if pkg != "rf_msgs" else []
        assert exes == sorted(exe for p, exe, _ in EXECUTABLES if p == pkg), f"executables of {pkg}"
    assert (install / CORE / "share" / CORE / "launch" / "wiros_demo.launch.py").is_file()


@pytest.mark.slow
@pytest.mark.timeout(900)
@pytest.mark.parametrize("pkg,exe,script", EXECUTABLES, ids=[f"{p}-{e}" for p, e, _ in EXECUTABLES])
def test_ros2_run_resolves_and_starts_each_executable(workspace: dict, pkg: str, exe: str, script: str,
                                                      monkeypatch) -> None:
    monkeypatch.setenv("AMENT_PREFIX_PATH", _install_only(workspace))
    path = _ros2_run_path(pkg, exe)
    assert path.parent == workspace["install"] / pkg / "lib" / pkg
    out = subprocess.run([str(path), "--help"], env=workspace["env"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "usage:" in out.stdout and exe in out.stdout, out.stdout
    if "parameters, their defaults and meaning:" in out.stdout:   # the nodes: their config comes from the install
        assert str(workspace["install"] / CORE / "lib") in out.stdout, out.stdout


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_a_package_missing_from_the_install_space_is_not_found(workspace: dict, monkeypatch) -> None:
    monkeypatch.setenv("AMENT_PREFIX_PATH", _install_only(workspace, without="kidnapped"))
    with pytest.raises(ament.PackageNotFoundError):
        ament.get_package_prefix("kidnapped")
    monkeypatch.setenv("AMENT_PREFIX_PATH", _install_only(workspace))
    with pytest.raises(AssertionError, match="missing or not executable"):
        _ros2_run_path("kidnapped", "no_such_executable")


_PROBE = r"""
import json, importlib.resources
import iot_mapping, kidnapped, rf_msgs, wiros, wiros_slam
from rclpy.serialization import deserialize_message, serialize_message
from rf_msgs.msg import BearingEstimate
from rf_msgs.srv import ConfigureCSI
msg = BearingEstimate(rx_id="ap1", aoa_rad=0.5)
back = deserialize_message(serialize_message(msg), BearingEstimate)
ConfigureCSI.Request()
libs = sorted({line.split()[-1] for line in open("/proc/self/maps") if "librf_msgs__" in line})
print(json.dumps({"rf_msgs": rf_msgs.__file__,
                  "code": [m.__file__ for m in (iot_mapping, kidnapped, wiros, wiros_slam)],
                  "config": str(importlib.resources.files("wiros") / "config"), "libs": libs,
                  "round_trip": [back.rx_id, back.aoa_rad]}))
"""


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_code_and_messages_come_from_the_install_space(workspace: dict, tmp_path: Path) -> None:
    """The venv also holds wiros (editable) and rf_msgs (make setup): the sourced workspace must take precedence."""
    install = workspace["install"]
    env = dict(workspace["env"])
    # the venv's bootstrapper orders LD_LIBRARY_PATH at random; put the workspace's libraries first, as sourcing
    # a workspace over /opt/ros does, so the loaded rf_msgs libraries are the ones this build produced
    env["LD_LIBRARY_PATH"] = os.pathsep.join([str(install / "rf_msgs" / "lib"), os.environ.get("LD_LIBRARY_PATH", "")])
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"
    out = subprocess.run([sys.executable, "-c", _PROBE], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=120)    # cwd: not the repository, whose wiros/ would shadow the install
    assert out.returncode == 0, out.stderr
    probe = json.loads(out.stdout.strip().splitlines()[-1])
    site = install / CORE / "lib"
    assert Path(probe["rf_msgs"]).is_relative_to(install / "rf_msgs" / "lib"), probe["rf_msgs"]
    for module in probe["code"]:
        assert Path(module).is_relative_to(site), f"{module} imported from outside {site}"
    assert Path(probe["config"]).is_relative_to(site)
    assert probe["libs"] and all(Path(lib).is_relative_to(install / "rf_msgs" / "lib") for lib in probe["libs"])
    assert probe["round_trip"] == ["ap1", 0.5]


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_ros2_run_kidnapped_localizer_runs(workspace: dict, tmp_path: Path, monkeypatch) -> None:
    """A short run: the localizer, found through the ament index, starts on loopback and stops on Ctrl-C."""
    aps = tmp_path / "aps.yaml"
    aps.write_text("aps:\n" + "".join(
        f'  - {{id: ap{i}, rx_id: 127.0.1.{i}, mac: "02:00:00:00:01:0{i}", position: [{x}, {y}], yaw_deg: {yaw}, '
        f"array: square_0019}}\n" for i, (x, y, yaw) in enumerate([(0, 0, 0), (10, 0, 90), (0, 10, 180)], 1)))
    monkeypatch.setenv("AMENT_PREFIX_PATH", _install_only(workspace))
    path = _ros2_run_path("kidnapped", "localizer")
    proc = subprocess.Popen([str(path), "--ros-args", "-p", f"node.aps_file:={aps}"], env=workspace["env"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []

    def read() -> None:
        for line in proc.stdout:
            lines.append(line)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None and not any("3 APs" in s for s in lines):
            time.sleep(0.2)
        assert proc.poll() is None, f"localizer exited {proc.returncode}:\n{''.join(lines)}"
        assert any("localizer: track mode, 3 APs" in s for s in lines), "".join(lines)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0, "".join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
        reader.join(timeout=10)
