"""No router command can be injected through any parameter, checked where an injection WOULD run: a real sshd on
loopback whose sessions run the command in /bin/sh (the ``shell_sshd`` fixture of tests/test_router_sshd.py, whose
positive control proves a command that gets through creates the marker file).

- every string AND numeric parameter of every RouterClient operation (configure, start_beacon, scan; stop_beacon and
  reboot take none) and of the constructor, with shell metacharacters and out-of-range values, raises
  :class:`ParameterError`; the marker never appears;
- those values are refused before any SSH traffic: a client pointed at a plain TCP listener never connects to it;
- the csi_node's ``configure_csi`` service (chan, bw, mac_filter) rejects the same kind of values, while a valid
  request provably reaches the real shell.

Already covered elsewhere (not repeated here): string payloads in mac_filter/beacon mac/iface/host/user
(test_router_sshd.py), node string parameters (test_csi_node_ssh.py), a changed host key refused by a real sshd
(test_router_sshd.py::test_changed_host_key_refused_by_real_sshd, test_csi_node_ssh.py::test_wrong_host_key_is_refused).
"""

from __future__ import annotations

import inspect
import socket
from pathlib import Path

import pytest
import yaml

from test_router_sshd import PAYLOADS, client, shell_sshd  # noqa: F401  (shell_sshd is a fixture)
from wiros.csi.errors import RouterError
from wiros.csi.router import RouterClient
from wiros.csi.router_commands import REBOOT_COMMAND, STOP_BEACON_COMMAND
from wiros.errors import ParameterError

pytestmark = [pytest.mark.ssh, pytest.mark.timeout(120)]

MAC = "11:11:11:aa:bb:cc"
# wrong type, out of range, or not a number at all; each string payload is formatted with the marker path
BAD_NUMBERS = [-1, 0, 2 ** 31, 10 ** 20, 1.5, float("nan"), True, None, "36", *PAYLOADS, *("157" + p for p in PAYLOADS)]


def _operations(c: RouterClient) -> dict:
    """operation.parameter -> call with that one parameter set to ``v`` (every other one valid)."""
    return {
        "configure.channel": lambda v: c.configure(v, 80),
        "configure.bw_mhz": lambda v: c.configure(157, v),
        "configure.core_mask": lambda v: c.configure(157, 80, v),
        "configure.nss_mask": lambda v: c.configure(157, 80, 15, v),
        "configure.mac_filter": lambda v: c.configure(157, 80, 15, 15, v),
        "start_beacon.bw_mhz": lambda v: c.start_beacon(v, 4, 100000, MAC),
        "start_beacon.nss": lambda v: c.start_beacon(80, v, 100000, MAC),
        "start_beacon.period_us": lambda v: c.start_beacon(80, 4, v, MAC),
        "start_beacon.mac": lambda v: c.start_beacon(80, 4, 100000, v),
        "start_beacon.iface": lambda v: c.start_beacon(80, 4, 100000, MAC, iface=v),
        "scan.iface": lambda v: c.scan(iface=v),
        "scan.settle_s": lambda v: c.scan(settle_s=v),
    }


# values that are valid for that parameter (so not expected to be refused)
VALID_FOR = {"configure.mac_filter": {"36"}, "scan.settle_s": {0}}   # a MAC prefix filter; no settle time


def _bad_values(name: str, marker: Path) -> list:
    out = []
    for v in BAD_NUMBERS + ["eth6" + p for p in PAYLOADS] + [MAC + p for p in PAYLOADS]:
        v = v.format(m=marker) if isinstance(v, str) else v
        if v not in VALID_FOR.get(name, ()) and not (v is None and name.endswith(("iface", "mac_filter"))):
            out.append(v)
    return out


def test_parameterless_operations_send_fixed_commands():
    # stop_beacon and reboot take no value that could reach the command line; a new parameter must extend this file
    for op in (RouterClient.stop_beacon, RouterClient.reboot):
        assert list(inspect.signature(op).parameters) == ["self"], op
    assert STOP_BEACON_COMMAND == "killall send.sh" and REBOOT_COMMAND == "reboot"


def test_every_string_and_numeric_parameter_refused_in_real_shell(shell_sshd, tmp_path):
    marker = tmp_path / "pwned"
    refused = 0
    with client(shell_sshd) as c:
        for name, call in _operations(c).items():
            for v in _bad_values(name, marker):
                with pytest.raises(ParameterError):
                    call(v)
                refused += 1
        assert not c.connected                    # nothing was ever sent: no session was opened
    for kw in ({"port": 0}, {"port": 70000}, {"port": "22; touch x"}, {"port": 22.0}):
        with pytest.raises(ParameterError):
            client(shell_sshd, **kw)
    assert refused > 12 * 20 and not marker.exists()


def test_bad_values_refused_before_any_connection(tmp_path):
    kh = tmp_path / "known_hosts"
    kh.write_text("")
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(64)
        listener.setblocking(False)
        c = RouterClient("127.0.0.1", "root", password="unused", known_hosts=str(kh),
                         port=listener.getsockname()[1], connect_timeout_s=1.0)
        for name, call in _operations(c).items():
            for v in _bad_values(name, tmp_path / "m"):
                with pytest.raises(ParameterError):
                    call(v)
        with pytest.raises(BlockingIOError):      # the kernel would have queued any connection attempt
            listener.accept()
        # control: a valid operation does connect (so the listener would have seen the invalid ones)
        with pytest.raises(RouterError):       # no SSH banner from a bare listener
            c.scan(settle_s=0)
        conn, _ = listener.accept()
        conn.close()


@pytest.mark.ros
def test_configure_csi_service_fields_refused_valid_request_reaches_shell(shell_sshd, tmp_path):
    pytest.importorskip("rclpy")
    pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")
    from ros_helpers import ros_test_node, spawn_ros_process, spin_until, stop_process, wait_for_line
    from rf_msgs.srv import ConfigureCSI

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        udp_port = s.getsockname()[1]
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": dict(
        router_host="127.0.0.1", ssh_port=shell_sshd["port"], ssh_user="root", ssh_key_file=shell_sshd["key"],
        known_hosts_file=shell_sshd["known_hosts"], udp_bind_address="127.0.0.1", udp_port=udp_port,
        channel=157, bw=80, retry_attempts=1, ssh_command_timeout_s=10.0, service_timeout_s=20.0)}}))
    marker = tmp_path / "pwned-service"
    proc = spawn_ros_process(["python", "-m", "wiros.ros.csi_node", "--ros-args", "-r", "__ns:=/si", "--params-file",
                              str(params)], {"RCUTILS_LOGGING_USE_STDOUT": "1"})
    try:
        wait_for_line(proc, "listening on UDP", timeout_s=30)
        with ros_test_node("service_injection_test") as node:
            cli = node.create_client(ConfigureCSI, "/si/configure_csi")
            assert cli.wait_for_service(timeout_sec=20.0)

            def call(chan: int, bw: int, mac_filter: str):
                fut = cli.call_async(ConfigureCSI.Request(chan=chan, bw=bw, mac_filter=mac_filter))
                assert spin_until(node, fut.done, 30), "configure_csi did not answer"
                return fut.result()

            bad = [(c, -1, "") for c in (-2, 0, 15, 200, 2 ** 31 - 1, -2 ** 31)]
            bad += [(-1, b, "") for b in (-2, 0, 10, 160, 2 ** 31 - 1, -2 ** 31)]
            bad += [(-1, -1, p.format(m=marker)) for p in PAYLOADS]
            bad += [(36, 80, "aa:bb" + p.format(m=marker)) for p in PAYLOADS]
            for chan, bw, filt in bad:
                res = call(chan, bw, filt)
                assert not res.success and res.result.startswith("rejected:"), (chan, bw, filt, res.result)
            # control: a valid request is executed by the real shell (which has no /jffs/csi: reload.sh fails)
            res = call(36, 80, "")
            assert not res.success and "reload.sh" in res.result, res.result
            assert proc.poll() is None
    finally:
        stop_process(proc)
    assert not marker.exists()
