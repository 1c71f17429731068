"""The setup tooling itself: tools/run_tests.sh environment and exit codes, Makefile idempotence."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
RUNNER = REPO_ROOT / "tools" / "run_tests.sh"
VENV = Path(sys.prefix)


def _run(args: list[str], cwd: Path = REPO_ROOT, **env: str) -> subprocess.CompletedProcess:
    full_env = {**os.environ, "VENV": str(VENV), **env}
    return subprocess.run(args, cwd=cwd, env=full_env, capture_output=True, text=True, timeout=120)


def test_no_tests_collected_is_a_failure(tmp_path: Path) -> None:
    (tmp_path / "test_nothing.py").write_text("# no tests here\n")
    res = _run([str(RUNNER), "-q", "-p", "no:cacheprovider", "--rootdir", str(tmp_path), str(tmp_path)])
    assert res.returncode == 1, res.stdout + res.stderr
    assert "no tests" in res.stderr


def test_failing_suite_fails_and_ros_env_is_isolated(tmp_path: Path) -> None:
    (tmp_path / "test_env.py").write_text(
        "import os\n"
        "def test_env():\n"
        "    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'\n"
        "    assert 1 <= int(os.environ['ROS_DOMAIN_ID']) <= 100\n"
        "    assert os.path.isdir(os.environ['ROS_HOME']) and os.path.isdir(os.environ['ROS_LOG_DIR'])\n"
        "    assert os.environ['AMENT_PREFIX_PATH']\n"
        "    print('HOME=' + os.environ['ROS_HOME'])\n"
        "def test_fails_when_asked():\n"
        "    assert not os.environ.get('WIROS_MAKE_IT_FAIL')\n")
    args = [str(RUNNER), "-q", "-s", "-p", "no:cacheprovider", "--rootdir", str(tmp_path), str(tmp_path)]
    ok = _run(args, ROS_DOMAIN_ID="0")
    assert ok.returncode == 0, ok.stdout + ok.stderr
    home = next(line.split("=", 1)[1] for line in ok.stdout.splitlines() if line.startswith("HOME="))
    assert not Path(home).exists(), "the temp ROS_HOME is removed afterwards"
    bad = _run(args, WIROS_MAKE_IT_FAIL="1")
    assert bad.returncode == 1, bad.stdout + bad.stderr


def test_make_setup_is_idempotent() -> None:
    """Right after ``make setup`` (``make test`` sets WIROS_SETUP_DONE), setup has nothing left to do."""
    if not os.environ.get("WIROS_SETUP_DONE"):
        pytest.skip("only meaningful under 'make test' (inputs may have changed since the last setup)")
    if shutil.which("make") is None:
        pytest.skip("make not installed")
    stamps = REPO_ROOT / ".venv" / ".wiros-stamps"
    if VENV.resolve() != (REPO_ROOT / ".venv").resolve() or not (stamps / "msgs").is_file():
        pytest.skip("not running from a 'make setup' venv")
    res = _run(["make", "-n", "deps", "msgs", "ament"])
    assert res.returncode == 0, res.stderr
    commands = [line for line in res.stdout.splitlines() if line.strip() and not line.startswith("make")]
    setup_done = float(os.environ["WIROS_SETUP_DONE"])  # epoch seconds when make test finished setup
    inputs = [REPO_ROOT / "requirements.txt", REPO_ROOT / "pyproject.toml", REPO_ROOT / "tools" / "register_ament.py",
              *(p for p in (REPO_ROOT / "msgs").rglob("*") if p.is_file())]
    changed = [str(p.relative_to(REPO_ROOT)) for p in inputs if p.stat().st_mtime > setup_done + 1]
    if commands and changed:
        pytest.skip(f"setup inputs edited during this test run: {changed}")
    assert commands == [], f"make setup would redo work: {commands}"
