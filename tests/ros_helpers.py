"""Helpers for tests that run real ROS 2 nodes: isolated environment, child node processes, a test-side node.

Import from a test module (``tests/`` is on ``sys.path`` under pytest)::

    from ros_helpers import ros_processes, ros_test_node, spawn_ros_process, spin_until

Isolation (the house rules): discovery is limited to localhost, the domain id is non-zero, and ROS_HOME/ROS_LOG_DIR
point into a temp dir. ``tools/run_tests.sh`` exports all of these; :func:`ensure_ros_env` sets defaults when a test
is run some other way (plain ``pytest``), once per test session, in this process's environment so that children
inherit the same values.
"""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
TESTS_DIR = Path(__file__).resolve().parent
DEFAULT_TIMEOUT_S = 20.0


def ensure_ros_env() -> dict[str, str]:
    """Make sure this process's environment isolates ROS 2; returns the ROS variables in effect."""
    env = os.environ
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; would conflict with the range setting
    if env.get("ROS_DOMAIN_ID", "0") in ("", "0"):
        env["ROS_DOMAIN_ID"] = str(random.randint(1, 100))
    if not env.get("ROS_HOME"):
        env["ROS_HOME"] = tempfile.mkdtemp(prefix="wiros-ros-home-")
    env.setdefault("ROS_LOG_DIR", os.path.join(env["ROS_HOME"], "log"))
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    keys = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_HOME", "ROS_LOG_DIR", "AMENT_PREFIX_PATH")
    return {k: env[k] for k in keys}


def spawn_ros_process(args: Sequence[str], env_extra: dict[str, str] | None = None, *,
                      cwd: str | Path | None = None, stdout: Any = subprocess.PIPE,
                      stderr: Any = subprocess.PIPE) -> subprocess.Popen:
    """Start a ROS node process with the isolated ROS environment (plus ``env_extra``).

    ``args[0] == "python"`` is replaced by this interpreter (the venv python). The child gets its own process
    group, so :func:`stop_process` also ends anything it starts. Output is piped as text by default.
    """
    ensure_ros_env()
    argv = list(args)
    if argv and argv[0] == "python":
        argv[0] = sys.executable
    env = dict(os.environ)
    env["PYTHONUNBUFFERED"] = "1"
    if env_extra:
        env.update(env_extra)
    return subprocess.Popen(argv, env=env, cwd=str(cwd or REPO_ROOT), stdout=stdout, stderr=stderr,
                            stdin=subprocess.DEVNULL, text=True, start_new_session=True)


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> tuple[str, str]:
    """SIGINT the process group, then SIGKILL after ``timeout_s``; returns the remaining (stdout, stderr)."""
    for sig in (signal.SIGINT, signal.SIGKILL):
        if proc.poll() is not None:
            break
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, sig)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            continue
    with contextlib.suppress(ProcessLookupError):  # stragglers in the group
        os.killpg(proc.pid, signal.SIGKILL)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except (subprocess.TimeoutExpired, ValueError):
        out, err = "", ""
    return out or "", err or ""


def wait_for_line(proc: subprocess.Popen, marker: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> str:
    """Read the child's stdout until a line containing ``marker``; fails the test with its stderr otherwise."""
    import selectors

    deadline = time.monotonic() + timeout_s
    seen: list[str] = []
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(0.0, min(0.5, deadline - time.monotonic()))):
                if proc.poll() is not None:
                    break
                continue
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            if marker in line:
                return line
    _, err = stop_process(proc)
    pytest.fail(f"child {proc.args!r} did not print {marker!r} within {timeout_s} s "
                f"(rc={proc.returncode}); stdout: {''.join(seen)[-2000:]!r}; stderr: {err[-4000:]!r}")


@pytest.fixture
def ros_processes() -> Iterator[Callable[..., subprocess.Popen]]:
    """``spawn = ros_processes; p = spawn([...])``: like :func:`spawn_ros_process`, stopped at teardown."""
    procs: list[subprocess.Popen] = []

    def spawn(args: Sequence[str], env_extra: dict[str, str] | None = None, **kwargs: Any) -> subprocess.Popen:
        proc = spawn_ros_process(args, env_extra, **kwargs)
        procs.append(proc)
        return proc

    try:
        yield spawn
    finally:
        for proc in procs:
            stop_process(proc)


@contextlib.contextmanager
def ros_test_node(name: str = "wiros_test_node") -> Iterator[Any]:
    """An rclpy node in its own :class:`rclpy.Context`, with a single-threaded executor at ``node.executor``.

    Shut down (node, executor, context) on exit, even when the test fails.
    """
    ensure_ros_env()
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    node = rclpy.create_node(name, context=context)
    executor.add_node(node)
    try:
        yield node
    finally:
        executor.remove_node(node)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def spin_until(node: Any, condition: Callable[[], bool], timeout_s: float = DEFAULT_TIMEOUT_S) -> bool:
    """Spin ``node``'s executor (see :func:`ros_test_node`) until ``condition()`` or the timeout; returns it."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() >= deadline:
            return False
        node.executor.spin_once(timeout_sec=0.05)
    return True
