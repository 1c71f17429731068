"""The SSH password never leaks from a running csi_node: not in its stdout/stderr, not in any file under its
ROS_LOG_DIR/ROS_HOME (rclpy's log files), not on the command line (``ps`` and /proc/<pid>/cmdline of the node and
every process below it), and not in the error reported when authentication fails.

Against the paramiko virtual router with password authentication (no key given to the node), with the password
from ``$WIROS_SSH_PASSWORD`` and from ``ssh_password_file``; a positive control checks the scanned log files exist
and hold the node's log lines. The ROS-free side (repr/str, connection errors) is tests/test_security_secrets.py.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from ros_helpers import ros_processes, ros_test_node, spin_until, stop_process, wait_for_line  # noqa: E402,F401
from sshd_fixture import virtual_router_factory  # noqa: E402,F401
from test_csi_node_ssh import Topics, free_udp_port, node_params  # noqa: E402

from wiros.sim.sshd import descendants  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.timeout(90)]

SECRET = "pw-Q7v!x-never-shown"
WRONG = "pw-W4rong-never-shown"


def _process_texts(pid: int) -> tuple[list[bytes], str]:
    """(/proc/<pid>/cmdline of the node and its descendants, ``ps`` output for the same pids)."""
    pids = [pid, *descendants(pid)]
    cmdlines = []
    for p in pids:
        try:
            cmdlines.append(Path(f"/proc/{p}/cmdline").read_bytes())
        except OSError:
            pass
    ps = subprocess.run(["ps", "-ww", "-o", "pid=,args=", "-p", ",".join(map(str, pids))], capture_output=True,
                        text=True, timeout=10).stdout
    return cmdlines, ps


def _files_text(*roots: Path) -> dict[Path, bytes]:
    return {f: f.read_bytes() for r in roots if r.exists() for f in sorted(r.rglob("*")) if f.is_file()}


def _run_env(tmp_path: Path, source: str, password: str) -> tuple[dict, dict]:
    """(env_extra, extra node params) giving the node ``password`` from ``source`` ("env" or "file")."""
    log_dir, home = tmp_path / "ros_log", tmp_path / "ros_home"
    env = {"RCUTILS_LOGGING_USE_STDOUT": "1", "ROS_LOG_DIR": str(log_dir), "ROS_HOME": str(home)}
    extra = {"ssh_key_file": "", "retry_attempts": 2}
    if source == "env":
        env["WIROS_SSH_PASSWORD"] = password
    else:
        pw = tmp_path / "router.password"
        pw.write_text(password + "\n")
        pw.chmod(0o600)
        extra["ssh_password_file"] = str(pw)
    return env, extra


def _start_node(virtual_router_factory, ros_processes, tmp_path: Path, source: str, password: str, ns: str):
    """A paramiko virtual router whose password is SECRET (on its own CLI only) and a csi_node in namespace ``ns``
    given ``password`` through ``source``; returns the node's process once it listens."""
    port = free_udp_port()
    (router,) = virtual_router_factory(1, ssh="paramiko", udp_dest=("127.0.0.1", port),
                                       extra=["--ssh-password", SECRET])
    env, extra = _run_env(tmp_path, source, password)
    params = node_params(tmp_path, router, port, **extra)
    proc = ros_processes(["python", "-m", "wiros.ros.csi_node", "--ros-args", "-r", f"__ns:={ns}", "--params-file",
                          str(params)], env)
    wait_for_line(proc, "listening on UDP", timeout_s=30)
    return proc


def _assert_nowhere(secret: str, texts: dict[str, bytes | str]) -> None:
    for where, text in texts.items():
        data = text.encode() if isinstance(text, str) else text
        assert secret.encode() not in data, f"password found in {where}"


@pytest.mark.parametrize("source", ["env", "file"])
def test_password_not_in_logs_ps_or_cmdline(source, virtual_router_factory, ros_processes, tmp_path):
    ns = f"/pw{source}"
    proc = _start_node(virtual_router_factory, ros_processes, tmp_path, source, SECRET, ns)
    with ros_test_node(f"secrets_{source}") as node:
        t = Topics(node, ns)
        t.wait_csi(lambda m: m.chan == 42, n=2)                  # the password really authenticated
        assert t.call(157, 80, "").success                       # and a second operation over that session
        cmdlines, ps = _process_texts(proc.pid)
        environ = Path(f"/proc/{proc.pid}/environ").read_bytes()
    assert cmdlines and str(proc.pid) in ps
    out, err = stop_process(proc)
    files = _files_text(tmp_path / "ros_log", tmp_path / "ros_home")
    # control: rclpy wrote its log file where we look, with the node's own lines in it
    assert any(b"listening on UDP" in data for data in files.values()), list(files)
    assert "router: configure (startup) done" in out
    texts: dict[str, bytes | str] = {"stdout": out, "stderr": err, "ps": ps, **{f"cmdline[{i}]": c for i, c in
                                                                            enumerate(cmdlines)}}
    texts.update({str(f): data for f, data in files.items()})
    _assert_nowhere(SECRET, texts)
    # neither route leaves it in the environment block that /proc/<pid>/environ and `ps e` show: the node takes
    # $WIROS_SSH_PASSWORD and overwrites it there (control: the variable itself is still listed, masked)
    assert SECRET.encode() not in environ
    masked = b"WIROS_SSH_PASSWORD=" + b"*" * len(SECRET) + b"\0"
    assert (masked in environ) == (source == "env")


@pytest.mark.parametrize("source", ["env", "file"])
def test_wrong_password_error_does_not_show_either_password(source, virtual_router_factory, ros_processes,
                                                            tmp_path):
    ns = f"/pwbad{source}"
    proc = _start_node(virtual_router_factory, ros_processes, tmp_path, source, WRONG, ns)
    with ros_test_node(f"secrets_bad_{source}") as node:
        t = Topics(node, ns)
        assert spin_until(node, lambda: any(s.state == "error" for s in t.status), 30), \
            [(s.state, s.message) for s in t.status[-3:]]
        msg = [s for s in t.status if s.state == "error"][-1].message
        assert "authentication failed" in msg, msg
        # the service's failure text (another error path) too
        res = t.call(157, 80, "")
        assert not res.success and "authentication failed" in res.result, res.result
        cmdlines, ps = _process_texts(proc.pid)
        assert proc.poll() is None
    out, err = stop_process(proc)
    files = _files_text(tmp_path / "ros_log", tmp_path / "ros_home")
    assert any(b"authentication failed" in data for data in files.values()), list(files)
    texts: dict[str, bytes | str] = {"stdout": out, "stderr": err, "ps": ps, "status": msg, "service": res.result,
                                     **{f"cmdline[{i}]": c for i, c in enumerate(cmdlines)}}
    texts.update({str(f): data for f, data in files.items()})
    for secret in (WRONG, SECRET):
        _assert_nowhere(secret, texts)
