"""wiros as a library, not only as an editable checkout: build the wheel, install it (non-editable, no deps: the
pinned dependencies come from the venv; the build backend is fetched like `make setup` does) into a fresh directory, and run from there: the CLI, a decode of a packaged
scene's capture, every console script's --help, and every node's packaged config file found inside the install."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = ("wiros", "csi_node", "bearing_node", "virtual_router", "localizer", "slam_node", "iot_mapper")

FIND_CONFIGS = """
import sys
from pathlib import Path
target = Path(sys.argv[1]).resolve()
import wiros, kidnapped, iot_mapping, wiros_slam
from kidnapped.config import LocalizerConfig
from kidnapped.node import DEFAULT_CONFIG as LOC
from iot_mapping.node import DEFAULT_CONFIG as IOT
from wiros_slam.config import DEFAULT_CONFIG as SLAM, load_config
from wiros.resources import packaged_config
paths = [LOC, IOT, SLAM, packaged_config("csi_node.yaml"), packaged_config("bearing_node.yaml")]
for mod in (wiros, kidnapped, iot_mapping, wiros_slam):
    assert Path(mod.__file__).resolve().is_relative_to(target), mod.__file__
for p in paths:
    assert p.is_file() and p.resolve().is_relative_to(target), p
LocalizerConfig.from_yaml()
load_config()
print("configs ok", len(paths))
"""


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-deps",
                        "-w", str(work / "dist"), "-q"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    (wheel,) = (work / "dist").glob("wiros-*.whl")
    target = work / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--no-compile", "--target", str(target),
                        str(wheel), "-q"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return target


def _env(target: Path) -> dict:
    return {**os.environ, "PYTHONPATH": str(target)}


def _run(target: Path, *args, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=300,
                          env=_env(target), cwd=cwd)


def test_wheel_runs_the_cli_from_the_install(installed, tmp_path):
    r = _run(installed, "-c", "import wiros, sys; print(wiros.__file__)", cwd=tmp_path)
    assert r.returncode == 0 and Path(r.stdout.strip()).resolve().is_relative_to(installed.resolve()), r.stdout
    r = _run(installed, "-m", "wiros", "--help", cwd=tmp_path)
    assert r.returncode == 0 and "bearings" in r.stdout
    r = _run(installed, "-m", "wiros", "sim", "kidnapped", "--duration", "1", "--out", tmp_path / "sim", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _run(installed, "-m", "wiros", "decode", tmp_path / "sim" / "capture.pcap", "--out", tmp_path / "f.npz",
             cwd=tmp_path)
    assert r.returncode == 0 and "frames" in r.stdout, r.stderr


@pytest.mark.parametrize("script", SCRIPTS)
def test_every_console_script_answers_help(installed, tmp_path, script):
    exe = installed / "bin" / script
    assert exe.is_file()
    r = _run(installed, exe, "--help", cwd=tmp_path)
    assert r.returncode == 0 and r.stdout.strip(), (r.stdout, r.stderr)


def test_every_node_finds_its_packaged_config(installed, tmp_path):
    r = _run(installed, "-c", FIND_CONFIGS, installed, cwd=tmp_path)
    assert r.returncode == 0 and "configs ok 5" in r.stdout, r.stderr


def test_a_missing_packaged_config_is_an_error(installed, tmp_path):
    (installed / "wiros" / "config" / "localizer.yaml").rename(tmp_path / "moved.yaml")
    try:
        r = _run(installed, "-c", "from kidnapped.config import LocalizerConfig; LocalizerConfig.from_yaml()",
                 cwd=tmp_path)
        assert r.returncode != 0 and "packaged config file missing" in r.stderr
    finally:
        (tmp_path / "moved.yaml").rename(installed / "wiros" / "config" / "localizer.yaml")
