"""The virtual router's command line: interprets the command strings a real nexmon RT-AC86U accepts over SSH.

Nothing is ever passed to a real shell: :mod:`wiros.sim.shell_syntax` parses the string, and the interpreter here
runs each command against the router's typed operations. Only ``/dev/null`` may be opened by a redirection.

Commands (paths as on the router): ``wl -i IFACE up|down|radio on|off|country CC|monitor 0|1|chanspec [X]|scan|
scanresults``, ``ifconfig IFACE up|down``, ``/jffs/csi/nexutil -I IFACE -s500 -b -l38 -v B64`` (and ``-g501``),
``/jffs/csi/makecsiparams`` (prints the same base64 as nexmon's tool), the scripts ``/jffs/csi/setup.sh``,
``configcsi.sh``, ``reload.sh``, ``send.sh`` (also through ``sh``/``bash``), ``killall``, ``sleep`` (at most
:data:`MAX_SLEEP_S`), ``reboot``, ``echo``, ``cat`` of a few ``/proc`` and ``/tmp`` files, ``uptime``, ``hostname``,
``cd``, ``true``, ``false``. Anything else: ``sh: X: not found`` on stderr, exit 127.

The router is a :class:`~wiros.sim.router_state.VirtualRouter` (in-process) or a
:class:`~wiros.sim.control.ControlClient` (the router process behind its control socket): both offer the same
methods.
"""

from __future__ import annotations

import getopt
import os
import re
import time
from dataclasses import dataclass
from typing import Any, Callable

from wiros.errors import ParameterError
from wiros.sim.errors import CommandError, RouterOffline
from wiros.sim.router_state import IFACES, CsiParams
from wiros.sim.shell_syntax import AndOr, ShellSyntaxError, SimpleCommand, parse
from wiros.sim.tool_formats import format_chanspec, format_scan_entry, makecsiparams, parse_chanspec_text, strtol

MAX_SLEEP_S = 30.0
RELOAD_MARKER = "/tmp/home/root/reload.txt"
CSI_DIR = "/jffs/csi"
_SCRIPTS = ("setup.sh", "configcsi.sh", "reload.sh", "send.sh")


@dataclass
class ShellResult:
    """What an SSH client gets back from one command string."""

    stdout: str
    stderr: str
    rc: int


class _Io:
    def __init__(self) -> None:
        self.out: list[str] = []
        self.err: list[str] = []
        self.fds = {1: "out", 2: "err"}

    def write(self, fd: int, text: str) -> None:
        sink = self.fds.get(fd, "null")
        if sink == "out":
            self.out.append(text)
        elif sink == "err":
            self.err.append(text)


class Interpreter:
    """Runs parsed commands against a router (see module docstring: a router object or a control client).

    ``cancelled`` is polled by long-running commands (``sleep``, a foreground ``send.sh``) so a closed SSH channel
    ends them.
    """

    def __init__(self, router: Any, cancelled: Callable[[], bool] | None = None) -> None:
        self.router = router
        self.cancelled = cancelled or (lambda: False)
        self.cwd = "/tmp/home/root"
        self.io = _Io()

    # -- driver ----------------------------------------------------------------------------------------------
    def run(self, text: str) -> ShellResult:
        try:
            lists = parse(text)
        except ShellSyntaxError as exc:
            return ShellResult("", f"sh: syntax error: {exc}\n", 2)
        rc = 0
        try:
            for and_or in lists:
                rc = self._run_and_or(and_or)
        except RouterOffline:
            # the real router drops the session; an SSH client sees the channel close without a status
            return ShellResult("".join(self.io.out), "".join(self.io.err), 255)
        return ShellResult("".join(self.io.out), "".join(self.io.err), rc)

    def _run_and_or(self, and_or: AndOr) -> int:
        rc = self._run_simple(and_or.commands[0], and_or.background)
        for join, cmd in zip(and_or.joins, and_or.commands[1:]):
            if (join == "&&") == (rc == 0):
                rc = self._run_simple(cmd, and_or.background)
        return 0 if and_or.background else rc

    def _run_simple(self, cmd: SimpleCommand, background: bool) -> int:
        saved = dict(self.io.fds)
        try:
            for fd, op, target in cmd.redirects:
                if op in (">&", "<&"):
                    if target == "-":
                        self.io.fds[fd] = "null"
                    elif target.isdigit():
                        self.io.fds[fd] = self.io.fds.get(int(target), "null")
                    else:
                        self.io.write(2, f"sh: {target}: bad file descriptor\n")
                        return 1
                elif target != "/dev/null":
                    verb = "can't open" if op == "<" else "can't create"
                    self.io.write(2, f"sh: {verb} {target}: Read-only file system\n")
                    return 1
                elif op != "<":
                    self.io.fds[fd] = "null"
            if not cmd.argv:
                return 0
            return self.execute(cmd.argv, background)
        finally:
            self.io.fds = saved

    def out(self, text: str) -> None:
        self.io.write(1, text if text.endswith("\n") else text + "\n")

    def err(self, text: str) -> None:
        self.io.write(2, text if text.endswith("\n") else text + "\n")

    def execute(self, argv: list[str], background: bool = False) -> int:
        name = argv[0]
        path = name if name.startswith("/") or "/" not in name else os.path.normpath(os.path.join(self.cwd, name))
        base = os.path.basename(path)
        if name in ("sh", "bash") and len(argv) > 1:
            if argv[1] == "-c":
                self.err(f"{name}: -c is not supported by the virtual router")
                return 2
            script = argv[1] if argv[1].startswith("/") else os.path.normpath(os.path.join(self.cwd, argv[1]))
            if os.path.dirname(script) == CSI_DIR and os.path.basename(script) in _SCRIPTS:
                return self._script(os.path.basename(script), argv[2:], background)
            self.err(f"{name}: can't open '{argv[1]}': No such file or directory")
            return 2
        if os.path.dirname(path) == CSI_DIR and "/" in name:
            if base in _SCRIPTS:
                return self._script(base, argv[1:], background)
            if base == "nexutil":
                return self.cmd_nexutil(argv[1:])
            if base == "makecsiparams":
                return self.cmd_makecsiparams(argv[1:])
        builtin = _BUILTINS.get(name) if "/" not in name else _PATHS.get(path)
        if builtin is None:
            self.err(f"sh: {name}: not found")
            return 127
        try:
            return getattr(self, builtin)(argv[1:])
        except CommandError as exc:
            self.err(exc.message)
            return exc.rc

    def _tool(self, fn: Callable[[list[str]], int], args: list[str]) -> int:
        """Run a tool inside a script: its errors go to stderr and the script goes on (no ``set -e``)."""
        try:
            return fn(args)
        except CommandError as exc:
            self.err(exc.message)
            return exc.rc

    def _script(self, base: str, args: list[str], background: bool) -> int:
        try:
            if base == "send.sh":
                return self.script_send(args, background)
            return getattr(self, "script_" + base[:-3])(args)
        except CommandError as exc:
            self.err(exc.message)
            return exc.rc

    # -- builtins ----------------------------------------------------------------------------------------------
    def cmd_echo(self, args: list[str]) -> int:
        if args[:1] == ["-n"]:
            self.io.write(1, " ".join(args[1:]))
        else:
            self.out(" ".join(args))
        return 0

    def cmd_true(self, args: list[str]) -> int:
        return 0

    def cmd_false(self, args: list[str]) -> int:
        return 1

    def cmd_cd(self, args: list[str]) -> int:
        target = args[0] if args else "/tmp/home/root"
        target = os.path.normpath(os.path.join(self.cwd, target))
        if target not in ("/", "/jffs", CSI_DIR, "/tmp", "/tmp/home", "/tmp/home/root", "/proc"):
            self.err(f"sh: cd: can't cd to {args[0]}: No such file or directory")
            return 2
        self.cwd = target
        return 0

    def cmd_sleep(self, args: list[str]) -> int:
        if len(args) != 1:
            self.err("Usage: sleep [N]...")
            return 1
        try:
            seconds = float(args[0])
            if not 0 <= seconds < float("inf"):
                raise ValueError
        except ValueError:
            self.err(f"sleep: invalid number '{args[0]}'")
            return 1
        if seconds > MAX_SLEEP_S:
            self.err(f"sleep: the virtual router limits sleep to {MAX_SLEEP_S:g} s")
            return 1
        deadline = time.monotonic() + seconds
        while (left := deadline - time.monotonic()) > 0:
            if self.cancelled():
                return 130
            time.sleep(min(left, 0.1))
        return 0

    def cmd_reboot(self, args: list[str]) -> int:
        self.router.reboot()
        return 0

    def cmd_killall(self, args: list[str]) -> int:
        names = [a for a in args if not a.startswith("-")]
        if not names:
            self.err("Usage: killall [-l] [-q] [-SIG] PROCESS_NAME...")
            return 1
        rc = 0
        for n in names:
            if n == "send.sh" and self.router.beacon_stop():
                continue
            if "-q" not in args:
                self.err(f"killall: {n}: no process killed")
            rc = 1
        return rc

    def cmd_cat(self, args: list[str]) -> int:
        rc = 0
        for path in args:
            if path == "/proc/uptime":
                up = self.router.uptime_s()
                self.out(f"{up:.2f} {1.9 * up:.2f}")
            elif path == "/proc/sys/kernel/random/boot_id":
                self.out(self.router.get_boot_id())
            elif path == RELOAD_MARKER and self.router.status()["firmware_loaded"]:
                self.out("reloaded")
            else:
                self.err(f"cat: can't open '{path}': No such file or directory")
                rc = 1
        return rc

    def cmd_uptime(self, args: list[str]) -> int:
        up = int(self.router.uptime_s())
        self.out(f" {time.strftime('%H:%M:%S')} up {up // 60} min,  load average: 0.00, 0.00, 0.00")
        return 0

    def cmd_hostname(self, args: list[str]) -> int:
        self.out(f"RT-AC86U-{self.router.status()['router_id']}")
        return 0

    def cmd_ifconfig(self, args: list[str]) -> int:
        if len(args) != 2 or args[1] not in ("up", "down"):
            self.err("BusyBox ifconfig: usage: ifconfig IFACE up|down (virtual router)")
            return 1
        if args[0] not in IFACES:
            self.err("ifconfig: SIOCGIFFLAGS: No such device")
            return 1
        self.router.ifconfig(iface=args[0], up=args[1] == "up")
        return 0

    def cmd_brctl(self, args: list[str]) -> int:
        if args[:1] == ["show"]:
            self.out("bridge name\tbridge id\t\tSTP enabled\tinterfaces\nbr0\t\t8000.04d4c4000000\tno\t\teth0\n"
                     "\t\t\t\t\t\t\teth5\n\t\t\t\t\t\t\teth6")
            return 0
        return 0 if args[:1] == ["addif"] and len(args) == 3 else 1

    # -- wl ------------------------------------------------------------------------------------------------------
    def cmd_wl(self, args: list[str]) -> int:
        iface = "eth5"
        if args[:1] == ["-i"]:
            if len(args) < 2:
                self.err("wl: option -i requires an interface name")
                return 1
            iface, args = args[1], args[2:]
        if iface not in IFACES:
            self.err("wl: wl driver adapter not found")
            return 1
        if not args:
            self.err("wl: missing command")
            return 1
        cmd, rest = args[0], args[1:]
        r = self.router
        if cmd in ("up", "down") and not rest:
            r.wl_up(iface=iface, up=cmd == "up")
        elif cmd == "radio":
            if not rest:
                st = r.status()["ifaces"][iface]
                self.out("0x0000" if st["radio_on"] else "0x0001")
            elif rest[0] in ("on", "off") and len(rest) == 1:
                r.wl_radio(iface=iface, on=rest[0] == "on")
            else:
                raise CommandError("wl: Bad Argument")
        elif cmd == "country":
            if not rest:
                self.out(r.status()["ifaces"][iface]["country"])
            elif len(rest) == 1:
                r.wl_country(iface=iface, code=rest[0])
            else:
                raise CommandError("wl: Bad Argument")
        elif cmd == "monitor":
            if not rest:
                self.out("1" if r.status()["ifaces"][iface]["monitor"] else "0")
            elif len(rest) == 1 and rest[0] in ("0", "1"):
                r.wl_monitor(iface=iface, on=rest[0] == "1")
            else:
                raise CommandError("wl: Bad Argument")
        elif cmd == "chanspec":
            if not rest:
                raw = r.get_chanspec(iface=iface)
                self.out(f"{format_chanspec(raw)} (0x{raw:04x})")
            elif len(rest) == 1:
                try:
                    raw = parse_chanspec_text(rest[0])
                except ParameterError:
                    raise CommandError("wl: Bad Channel") from None
                raw = r.set_chanspec(iface=iface, chanspec=raw)
                self.out(f"Chanspec set to 0x{raw:04x}")
            else:
                raise CommandError("wl: Bad Argument")
        elif cmd == "scan" and not rest:
            r.scan(iface=iface)
        elif cmd == "scanresults" and not rest:
            for e in r.scan_results(iface=iface):
                self.out(format_scan_entry(e))
        else:
            self.err("wl: Unsupported" if cmd not in ("up", "down", "scan", "scanresults") else "wl: Bad Argument")
            return 1
        return 0

    # -- nexmon tools --------------------------------------------------------------------------------------------
    def cmd_nexutil(self, args: list[str]) -> int:
        try:
            opts, rest = getopt.getopt(args, "I:s:g:bl:v:")
        except getopt.GetoptError as exc:
            self.err(f"nexutil: {exc}")
            return 1
        o = dict(opts)
        iface = o.get("-I", "eth6")
        if iface not in IFACES or rest:
            self.err(f"nexutil: cannot use interface {iface!r}" if not rest else f"nexutil: unexpected {rest[0]!r}")
            return 1
        try:
            if "-s" in o:
                ioctl = strtol(o["-s"])
                if ioctl == 500:
                    if "-b" not in o or "-v" not in o:
                        raise ParameterError("ioctl 500 needs -b -v BASE64")
                    params = CsiParams.from_base64(o["-v"])
                    if "-l" in o and strtol(o["-l"]) < len(params.pack()):
                        raise ParameterError(f"buffer length {o['-l']} shorter than the 34-byte struct")
                    self.router.set_csi_params(iface=iface, params=params)
                    return 0
                raise ParameterError(f"ioctl {ioctl} is not supported by the virtual router")
            if "-g" in o and strtol(o["-g"]) == 501:
                self.out("1" if self.router.get_csi_collect(iface=iface) else "0")
                return 0
            raise ParameterError("usage: nexutil -I IFACE -s500 -b -l38 -v BASE64 | -g501")
        except ParameterError as exc:
            self.err(f"nexutil: {exc}")
            return 1
        except CommandError as exc:
            self.err(exc.message)
            return exc.rc

    def cmd_makecsiparams(self, args: list[str]) -> int:
        try:
            params = makecsiparams(args)
        except ParameterError as exc:
            self.err(f"makecsiparams: {exc}")
            return 1
        self.out(params.to_base64())
        return 0

    # -- scripts -------------------------------------------------------------------------------------------------
    def script_reload(self, args: list[str]) -> int:
        if not self.router.beacon_stop():
            self.err("killall: send.sh: no process killed")
        if not self.router.reload_firmware():
            self.out("Device has already reloaded")
            return 0
        return self.cmd_brctl(["show", "br0"])

    def script_configcsi(self, args: list[str]) -> int:
        if len(args) < 3:
            raise CommandError("usage: configcsi.sh CH BW SS [MAC]")
        ch, bw, ss = args[0], args[1], args[2]
        masks = {"1": "1", "2": "3", "3": "7", "4": "f"}
        if ss not in masks:
            return 1
        try:
            iface = "eth5" if int(ch) < 15 else "eth6"
        except ValueError:
            iface = "eth6"       # `[ "$1" -lt 15 ]` is false for a non-number
        spec = f"{ch}/{bw}"
        for step in (["up"], ["radio", "on"], ["country", "UG"]):       # the script ignores these exit codes
            self._tool(self.cmd_wl, ["-i", iface] + step)
        saved = dict(self.io.fds)
        self.io.fds = {1: "null", 2: saved.get(2, "null")}            # chspec=$(wl chanspec ...) is discarded
        self._tool(self.cmd_wl, ["-i", iface, "chanspec", spec])
        self.io.fds = saved
        self._tool(self.cmd_wl, ["-i", iface, "monitor", "1"])
        self._tool(self.cmd_ifconfig, [iface, "up"])
        self.out(masks[ss])
        mk = ["-e", "1", "-c", spec, "-C", "0xf", "-N", "0x" + masks[ss], "-d", "0x50"]
        if len(args) > 3:
            mk[2:2] = ["-m", args[3]]
        try:
            config = makecsiparams(mk).to_base64()
        except ParameterError as exc:
            self.err(f"makecsiparams: {exc}")
            config = ""
        if config:
            self.cmd_nexutil(["-I", iface, "-s500", "-b", "-l38", "-v", config])
        else:
            self.err("nexutil: option requires an argument -- 'v'")
        return self._tool(self.cmd_wl, ["-i", iface, "chanspec", spec])

    def script_setup(self, args: list[str]) -> int:
        self.script_reload([])
        return self.script_configcsi(args)

    def script_send(self, args: list[str], background: bool) -> int:
        if len(args) != 10:
            raise CommandError("usage: send.sh BW NSS PERIOD_US IFACE M1 M2 M3 M4 M5 M6")
        bw, nss, period, iface = args[:4]
        if not all(re.fullmatch(r"[0-9a-fA-F]{1,2}", m) for m in args[4:]):
            raise CommandError(f"send.sh: bad MAC bytes {' '.join(args[4:])!r}")
        if not (bw.isdigit() and nss.isdigit() and period.isdigit()) or iface not in IFACES:
            raise CommandError("send.sh: BW, NSS and PERIOD must be numbers and IFACE eth5 or eth6")
        mac = ":".join(f"{int(m, 16):02x}" for m in args[4:])
        self.router.beacon_start(iface=iface, bw_mhz=int(bw), nss=int(nss), period_us=int(period), mac=mac)
        if background:
            return 0
        while self.router.beacon_running() and not self.cancelled():   # the real loop runs until killed
            time.sleep(0.2)
        return 143


_BUILTINS = {"echo": "cmd_echo", "true": "cmd_true", "false": "cmd_false", "cd": "cmd_cd", "sleep": "cmd_sleep",
             "reboot": "cmd_reboot", "killall": "cmd_killall", "cat": "cmd_cat", "uptime": "cmd_uptime",
             "hostname": "cmd_hostname", "wl": "cmd_wl", "ifconfig": "cmd_ifconfig", "brctl": "cmd_brctl"}
_PATHS = {"/bin/echo": "cmd_echo", "/bin/true": "cmd_true", "/bin/false": "cmd_false", "/bin/sleep": "cmd_sleep",
          "/sbin/reboot": "cmd_reboot", "/usr/bin/killall": "cmd_killall", "/bin/cat": "cmd_cat",
          "/usr/bin/uptime": "cmd_uptime", "/bin/hostname": "cmd_hostname", "/usr/sbin/wl": "cmd_wl",
          "/sbin/ifconfig": "cmd_ifconfig", "/usr/sbin/brctl": "cmd_brctl"}


def run_command(command: str, router: Any, cancelled: Callable[[], bool] | None = None) -> ShellResult:
    """Interpret one SSH exec command string against ``router``."""
    return Interpreter(router, cancelled).run(command)

