"""Virtual router, in-process: command shell, CSI parameter struct, state machine, emission rules, paramiko SSH."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import paramiko
import pytest

sys.path.insert(0, str(Path(__file__).parent))
from sshd_fixture import AP36_MAC, AP157_MAC, write_test_scene  # noqa: E402

from wiros.csi.channels import encode_chanspec  # noqa: E402
from wiros.csi.nexmon import decode_datagram  # noqa: E402
from wiros.sim.beacons import BeaconRegistry  # noqa: E402
from wiros.sim.control import ControlClient  # noqa: E402
from wiros.sim.errors import NotLoopbackError  # noqa: E402
from wiros.sim.netutil import require_loopback  # noqa: E402
from wiros.sim.router import Emitter, RouterProcessConfig, main as router_main  # noqa: E402
from wiros.sim.router_source import SimulatorSource  # noqa: E402
from wiros.sim.router_state import CsiParams, VirtualRouter  # noqa: E402
from wiros.sim.shell import run_command  # noqa: E402
from wiros.sim.shell_syntax import parse  # noqa: E402
from wiros.sim.tool_formats import parse_chanspec_text  # noqa: E402

CONFIGURE_157 = ("sh /jffs/csi/reload.sh && /usr/sbin/wl -i eth6 up && /usr/sbin/wl -i eth6 radio on && "
                 "/usr/sbin/wl -i eth6 country UG && /usr/sbin/wl -i eth6 monitor 1 && /sbin/ifconfig eth6 up && "
                 "/usr/sbin/wl -i eth6 chanspec 157/80 && "
                 "/jffs/csi/nexutil -I eth6 -s500 -b -l38 -v m+IB/wAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABQAA==")


@pytest.fixture
def scene(tmp_path) -> Path:
    return write_test_scene(tmp_path / "scene.yaml")


@pytest.fixture
def registry(tmp_path) -> BeaconRegistry:
    return BeaconRegistry(tmp_path / "registry")


def make_router(scene: Path, registry: BeaconRegistry, rid: str = "r1", **kw) -> VirtualRouter:
    return VirtualRouter(rid, SimulatorSource(scene, seed=3), registry=registry, **kw)


def heard(router: VirtualRouter, t0: float, t1: float, beacons=()) -> list:
    return [decode_datagram(p) for _, p in router.emitted_datagrams(t0, t1, beacons)]


# --- makecsiparams / CSI struct ----------------------------------------------------------------------------------

@pytest.mark.parametrize("args, expected", [
    ("-e 1 -c 157/20 -C 0xf -N 0xf -d 0x50", "ndAB/wAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABQAA=="),
    ("-e 1 -m 11:11:00:00:00:00 -c 157/20 -C 0xf -N 0xf -d 0x50", "ndAB/wAAAQAREQAAAAAAAAAAAAAAAAAAAAAAAAAAAABQAA=="),
    ("-e 1 -c 157/80 -C 0xf -N 0xf -d 0x50", "m+IB/wAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABQAA=="),
])
def test_makecsiparams_matches_the_real_tool(scene, registry, args, expected):
    res = run_command(f"/jffs/csi/makecsiparams {args}", make_router(scene, registry))
    assert (res.rc, res.stdout.strip(), res.stderr) == (0, expected, "")
    p = CsiParams.from_base64(expected)
    assert p.to_base64() == expected and p.delay_us == 0x50 and (p.core_mask, p.nss_mask) == (0xF, 0xF)


def test_makecsiparams_rejects_bad_chanspecs(scene, registry):
    router = make_router(scene, registry)
    for spec in ("6/40", "157/160", "158/80", "abc", "$(reboot)"):
        res = run_command(f"/jffs/csi/makecsiparams -c '{spec}'", router)
        assert res.rc == 1 and "invalid chanspec" in res.stderr and res.stdout == ""
    assert parse_chanspec_text("6l") == encode_chanspec(6, 40)
    assert parse_chanspec_text("157/80") == 0xE29B


# --- shell parsing and injection --------------------------------------------------------------------------------

def test_protocol_commands_parse_into_simple_commands():
    lists = parse("/jffs/csi/send.sh 80 4 10000 eth6 11 11 11 77 63 02 </dev/null >/dev/null 2>&1 &")
    assert len(lists) == 1 and lists[0].background
    cmd = lists[0].commands[0]
    assert cmd.argv[0] == "/jffs/csi/send.sh" and len(cmd.argv) == 11
    assert cmd.redirects == [(0, "<", "/dev/null"), (1, ">", "/dev/null"), (2, ">&", "1")]


def test_injection_is_never_executed(scene, registry, monkeypatch):
    def forbidden(*a, **k):
        raise AssertionError("the virtual router shell must never start a process")
    for name in ("Popen", "run", "call", "check_output"):
        monkeypatch.setattr(subprocess, name, forbidden)
    monkeypatch.setattr(os, "system", forbidden)
    router = make_router(scene, registry)
    boot = router.boot_id
    res = run_command("wl -i eth6 chanspec '$(reboot)'", router)
    assert res.rc == 1 and res.stderr == "wl: Bad Channel\n"
    res = run_command("wl -i eth6 chanspec `reboot`", router)
    assert res.rc == 1 and res.stderr == "wl: Bad Channel\n"
    res = run_command("wl -i eth6 chanspec $(reboot)", router)
    assert res.rc == 1 and "Bad" in res.stderr
    res = run_command("echo hi; rm -rf /", router)
    assert (res.stdout, res.stderr, res.rc) == ("hi\n", "sh: rm: not found\n", 127)
    res = run_command("echo '; reboot' \"&& reboot\"", router)
    assert (res.stdout, res.rc) == ("; reboot && reboot\n", 0)
    res = run_command("/jffs/csi/setup.sh '157; reboot' 80 4", router)
    assert res.rc != 0
    assert router.online and router.boot_id == boot and router.wait_online(0.5)


@pytest.mark.parametrize("command, rc, stderr", [
    ("nc -l 4444", 127, "sh: nc: not found\n"),
    ("/bin/sh -c id", 127, "sh: /bin/sh: not found\n"),
    ("sh -c id", 2, "sh: -c is not supported by the virtual router\n"),
    ("&& wl -i eth6 up", 2, None),
    ("echo 'unterminated", 2, None),
    ("wl -i eth6 up |", 2, None),
    ("wl -i eth7 up", 1, "wl: wl driver adapter not found\n"),
    ("wl -i eth6 chanspec 6/20", 1, "wl: Bad Channel\n"),
    ("sleep 10000", 1, None),
    ("sleep x", 1, "sleep: invalid number 'x'\n"),
    ("echo x > /jffs/evil", 1, None),
    ("killall send.sh", 1, "killall: send.sh: no process killed\n"),
    ("/jffs/csi/nexutil -I eth6 -s500 -b -l38 -v m+IB/wAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAABQAA==", 1, None),
    ("/jffs/csi/send.sh 80 4 10 eth6 11 11 11 77 63 02", 1, None),
])
def test_errors_have_the_tools_messages_and_exit_codes(scene, registry, command, rc, stderr):
    res = run_command(command, make_router(scene, registry))
    assert res.rc == rc, res
    if stderr is not None:
        assert res.stderr == stderr
    else:
        assert res.stderr.strip()


def test_and_or_and_redirections(scene, registry):
    router = make_router(scene, registry)
    assert run_command("false && echo no; echo yes", router).stdout == "yes\n"
    assert run_command("false || echo alt", router).stdout == "alt\n"
    res = run_command("foo 2>&1", router)
    assert (res.stdout, res.stderr) == ("sh: foo: not found\n", "")
    res = run_command("foo 2>/dev/null", router)
    assert (res.stdout, res.stderr, res.rc) == ("", "", 127)


# --- state machine and emission ---------------------------------------------------------------------------------

def test_configure_then_channel_change_selects_transmitters(scene, registry):
    router = make_router(scene, registry)
    assert heard(router, 0.0, 1.0) == []                        # CSI collection is off after boot
    res = run_command(CONFIGURE_157, router)
    assert res.rc == 0 and "Chanspec set to 0xe29b" in res.stdout
    got = heard(router, 1.0, 2.0)
    assert len(got) == 10 * 16 and {d.mac for d in got} == {AP157_MAC.lower()}
    assert {d.chanspec.raw for d in got} == {0xE29B} and {(d.core, d.nss) for d in got} == {
        (c, s) for c in range(4) for s in range(4)}
    res = run_command("/jffs/csi/setup.sh 36 80 4 2>&1", router)
    assert res.rc == 0 and "Device has already reloaded" in res.stdout
    got = heard(router, 2.0, 3.0)
    assert got and {d.mac for d in got} == {AP36_MAC.lower()} and {d.chan for d in got} == {42}


def test_masks_and_two_byte_hardware_mac_filter(scene, registry):
    router = make_router(scene, registry)
    b64 = CsiParams(encode_chanspec(157, 80), core_mask=0b0101, nss_mask=0b0001).to_base64()
    assert run_command(f"sh /jffs/csi/reload.sh; /jffs/csi/nexutil -I eth6 -s500 -b -l38 -v {b64}", router).rc == 0
    got = heard(router, 0.0, 1.0)
    assert got and {(d.core, d.nss) for d in got} == {(0, 0), (2, 0)}
    # only the first two bytes count: 04:00:ff:.. passes the AP at 04:00:00:00:01:02, 02:00:.. blocks it
    for mac, expect in (("04:00:ff:ff:ff:ff", True), ("02:00:00:00:01:02", False)):
        b64 = run_command(f"/jffs/csi/makecsiparams -c 157/80 -C 0xf -N 0xf -m {mac}", router).stdout.strip()
        assert run_command(f"/jffs/csi/nexutil -I eth6 -s500 -b -l38 -v {b64}", router).rc == 0
        assert bool(heard(router, 1.0, 2.0)) is expect


def test_reboot_drops_everything_and_redraws_offsets(scene, registry):
    router = make_router(scene, registry, reboot_s=0.3)
    assert run_command(CONFIGURE_157, router).rc == 0
    before = router.status()
    assert before["firmware_loaded"] and before["ifaces"]["eth6"]["collecting"]
    offline_seen = []
    router.on_offline.append(lambda: offline_seen.append((router.online, router.emitted_datagrams(0.0, 1.0))))
    assert run_command("reboot", router).rc == 0
    assert router.wait_online(5.0)
    assert offline_seen == [(False, [])]
    after = router.status()
    assert after["boot_id"] != before["boot_id"] and after["boots"] == before["boots"] + 1
    assert not after["firmware_loaded"] and not after["ifaces"]["eth6"]["collecting"]
    assert after["hardware"]["resets"] == before["hardware"]["resets"] + 1
    assert after["hardware"]["phase_rad"] != before["hardware"]["phase_rad"]
    assert heard(router, 1.0, 2.0) == []
    assert run_command("cat /tmp/home/root/reload.txt", router).rc == 1


def test_beacon_makes_a_router_audible_to_another(scene, registry):
    r1, r2 = make_router(scene, registry, "r1"), make_router(scene, registry, "127.0.0.3")
    assert r2.router_id == "r2"
    assert run_command("/jffs/csi/setup.sh 157 80 4", r1).rc == 0
    assert run_command("/jffs/csi/setup.sh 157 80 4", r2).rc == 0
    beacon_mac = "11:11:11:77:63:02"
    res = run_command("/jffs/csi/send.sh 80 4 20000 eth6 11 11 11 77 63 02 </dev/null >/dev/null 2>&1 &", r2)
    assert res.rc == 0 and r2.beacon_running()
    on = heard(r1, 0.0, 1.0, registry.beacons(exclude="r1"))
    macs = {d.mac for d in on}
    assert macs == {AP157_MAC.lower(), beacon_mac}
    assert sum(d.mac == beacon_mac for d in on) == 50 * 16
    assert run_command("killall send.sh", r2).rc == 0 and registry.beacons() == []
    off = heard(r1, 1.0, 2.0, registry.beacons(exclude="r1"))
    assert off and {d.mac for d in off} == {AP157_MAC.lower()}
    # reload.sh (every setup) stops the beacon, as on the real router
    run_command("/jffs/csi/send.sh 80 4 20000 eth6 11 11 11 77 63 02 &", r2)
    run_command("/jffs/csi/setup.sh 157 80 4", r2)
    assert not r2.beacon_running()


def test_scanresults_format_is_parsed_by_the_csi_scanner(scene, registry):
    from wiros.csi.scanner import parse_scanresults
    router = make_router(scene, registry)
    assert run_command("/usr/sbin/wl -i eth6 scanresults", router).stdout == ""      # nothing scanned yet
    out = run_command("/usr/sbin/wl -i eth6 scan && sleep 0 && /usr/sbin/wl -i eth6 scanresults", router)
    assert out.rc == 0 and 'SSID: "lab-157"' in out.stdout
    aps = parse_scanresults(out.stdout).all
    assert {a.mac for a in aps} == {AP36_MAC.lower(), AP157_MAC.lower()}
    assert {a.channel for a in aps} == {36, 157}
    assert all(-90 < a.rssi_dbm < -10 for a in aps)


# --- loopback only ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("addr", ["10.10.10.10", "0.0.0.0", "192.168.1.1", "8.8.8.8", "localhost", "::1"])
def test_non_loopback_addresses_are_refused(addr):
    with pytest.raises(NotLoopbackError):
        require_loopback(addr, "UDP destination")
    with pytest.raises(NotLoopbackError):
        RouterProcessConfig("r1", udp_dest=f"{addr}:5500").validate()
    with pytest.raises(NotLoopbackError):
        RouterProcessConfig("r1", address=addr).validate()


def test_emitter_refuses_a_non_loopback_destination(scene, registry):
    with pytest.raises(NotLoopbackError):
        Emitter(make_router(scene, registry), "127.0.0.2", ("10.10.10.10", 5500), epoch_unix_s=0.0)


def test_cli_refuses_non_loopback_with_a_clear_error(scene, capsys):
    rc = router_main(["--id", "r1", "--scene", str(scene), "--udp-dest", "192.168.0.5:5500", "--no-ssh"])  # refused: not loopback
    assert rc == 2 and "not a loopback address" in capsys.readouterr().err


# --- paramiko server and control socket --------------------------------------------------------------------------

def test_paramiko_server_with_host_key_verification(scene, registry, tmp_path):
    from wiros.sim.ssh_server import ParamikoRouterServer
    router = make_router(scene, registry)
    server = ParamikoRouterServer(router, "127.0.0.2", 0, tmp_path / "ssh", user="admin", password="pw")
    server.start()
    try:
        info = server.info()
        c = paramiko.SSHClient()
        c.load_host_keys(info["known_hosts"])
        c.set_missing_host_key_policy(paramiko.RejectPolicy())
        c.connect(info["host"], info["port"], username="admin", key_filename=info["key_path"], look_for_keys=False,
                  allow_agent=False, timeout=5)
        _, out, err = c.exec_command(CONFIGURE_157)
        assert out.channel.recv_exit_status() == 0 and "0xe29b" in out.read().decode()
        _, out, err = c.exec_command("bogus")
        assert out.channel.recv_exit_status() == 127 and err.read() == b"sh: bogus: not found\n"
        c.close()
        assert router.status()["ifaces"]["eth6"]["chanspec"] == 0xE29B
        # wrong host key in known_hosts: refused
        bad = tmp_path / "bad_known_hosts"
        kind, blob = Path(info["key_path"] + ".pub").read_text().split()[:2]     # an ed25519 key, not the host's
        bad.write_text(f"[{info['host']}]:{info['port']} {kind} {blob}\n")
        c = paramiko.SSHClient()
        c.load_host_keys(str(bad))
        c.set_missing_host_key_policy(paramiko.RejectPolicy())
        with pytest.raises(paramiko.BadHostKeyException):
            c.connect(info["host"], info["port"], username="admin", password="pw", look_for_keys=False,
                      allow_agent=False, timeout=5)
        # wrong password: refused
        c = paramiko.SSHClient()
        c.load_host_keys(info["known_hosts"])
        c.set_missing_host_key_policy(paramiko.RejectPolicy())
        with pytest.raises(paramiko.AuthenticationException):
            c.connect(info["host"], info["port"], username="admin", password="nope", look_for_keys=False,
                      allow_agent=False, timeout=5)
    finally:
        server.stop()


def test_control_socket_round_trip(scene, registry, tmp_path):
    from wiros.sim.control import ControlServer
    router = make_router(scene, registry)
    server = ControlServer(router, tmp_path / "ctl.sock").start()
    try:
        with ControlClient(str(tmp_path / "ctl.sock")) as client:
            res = run_command("/jffs/csi/setup.sh 157 80 4 2>&1", client)
            assert res.rc == 0 and res.stdout.endswith("Chanspec set to 0xe29b\n")
            assert client.status()["ifaces"]["eth6"]["collecting"]
            res = run_command("wl -i eth5 chanspec 157/80", client)
            assert (res.rc, res.stderr) == (1, "wl: Bad Channel\n")
            assert client.exec(command="echo ok")["stdout"] == "ok\n"
    finally:
        server.close()
