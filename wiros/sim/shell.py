"""The virtual router's command line: interprets the command strings a real nexmon RT-AC86U accepts over SSH.

Nothing is ever passed to a real shell. A command string is split into words and operators by a small scanner
that only tracks quoting (operators inside quotes are literal), and each run of words is split with
:func:`shlex.split`. Supported syntax: ``&&``, ``||``, ``;``, newlines, a trailing ``&`` (background), and the
redirections ``<F``, ``>F``, ``>>F``, ``N>F``, ``N>&M`` where only ``/dev/null`` may be opened. ``$``, backticks and
parentheses are not special: they stay literal characters of an argument, so ``$(reboot)`` is just a bad argument.

Commands (paths as on the router): ``wl -i IFACE up|down|radio on|off|country CC|monitor 0|1|chanspec [X]|scan|
scanresults``, ``ifconfig IFACE up|down``, ``/jffs/csi/nexutil -I IFACE -s500 -b -l38 -v B64`` (and ``-g501``),
``/jffs/csi/makecsiparams`` (prints the same base64 as nexmon's tool), the scripts ``/jffs/csi/setup.sh``,
``configcsi.sh``, ``reload.sh``, ``send.sh`` (also through ``sh``/``bash``), ``killall``, ``sleep`` (at most
:data:`MAX_SLEEP_S`), ``reboot``, ``echo``, ``cat`` of a few ``/proc`` and ``/tmp`` files, ``uptime``, ``hostname``,
``cd``, ``true``, ``false``. Anything else: ``sh: X: not found`` on stderr, exit 127.

As a program (the sshd ``ForceCommand``): ``python -m wiros.sim.shell --control SOCKET`` runs
``$SSH_ORIGINAL_COMMAND`` against the router process behind the control socket (:class:`ControlClient`).
"""

from __future__ import annotations

import argparse
import getopt
import json
import os
import re
import shlex
import socket
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from wiros.csi.channels import (BAND_2G, BW_MHZ_TO_CODE, decode_chanspec, encode_chanspec,
                                valid_control_channels)
from wiros.csi.errors import BadChanspec
from wiros.errors import ParameterError
from wiros.sim.router import (API_METHODS, IFACES, CommandError, CsiParams, RouterOffline, ScanEntry, _from_json)

MAX_SLEEP_S = 30.0
MAX_COMMAND_CHARS = 16384
RELOAD_MARKER = "/tmp/home/root/reload.txt"
CSI_DIR = "/jffs/csi"
_SCRIPTS = ("setup.sh", "configcsi.sh", "reload.sh", "send.sh")
_OPERATORS = ("&&", "||", ">>", ">&", "<&", ";", "&", "|", ">", "<", "\n")


@dataclass
class ShellResult:
    stdout: str
    stderr: str
    rc: int


class ShellSyntaxError(Exception):
    pass


# ---------------------------------------------------------------------------------------------------------------
# Parsing

@dataclass
class SimpleCommand:
    argv: list[str]
    redirects: list[tuple[int, str, str]] = field(default_factory=list)   # (fd, op, target)


@dataclass
class AndOr:
    commands: list[SimpleCommand]
    joins: list[str]           # "&&" / "||" between consecutive commands
    background: bool = False


def _scan(text: str) -> list[tuple[str, str]]:
    """Split into ('words', raw text) and ('op', operator) items; operators inside quotes stay in the words."""
    items: list[tuple[str, str]] = []
    buf: list[str] = []
    i, n = 0, len(text)
    quote = ""
    while i < n:
        c = text[i]
        if quote == "'":
            buf.append(c)
            quote = "" if c == "'" else quote
            i += 1
            continue
        if quote == '"':
            buf.append(c)
            if c == "\\" and i + 1 < n:
                buf.append(text[i + 1])
                i += 2
                continue
            quote = "" if c == '"' else quote
            i += 1
            continue
        if c in "'\"":
            quote = c
            buf.append(c)
            i += 1
            continue
        if c == "\\" and i + 1 < n:
            buf.extend((c, text[i + 1]))
            i += 2
            continue
        op = next((o for o in _OPERATORS if text.startswith(o, i)), None)
        if op is None:
            buf.append(c)
            i += 1
            continue
        if op in (">", ">>", ">&", "<", "<&"):
            m = re.search(r"(?:^|\s)(\d+)$", "".join(buf))       # an IO number: "2>" but not "a2>"
            if m:
                del buf[len(buf) - len(m.group(1)):]
                items.append(("words", "".join(buf)))
                items.append(("op", m.group(1) + op))
                buf = []
                i += len(op)
                continue
        items.append(("words", "".join(buf)))
        items.append(("op", op))
        buf = []
        i += len(op)
    if quote:
        raise ShellSyntaxError("unterminated quoted string")
    items.append(("words", "".join(buf)))
    return items


def parse(text: str) -> list[AndOr]:
    """Parse a command string into and-or lists (see module docstring); raises :class:`ShellSyntaxError`."""
    if len(text) > MAX_COMMAND_CHARS:
        raise ShellSyntaxError(f"command longer than {MAX_COMMAND_CHARS} characters")
    tokens: list[tuple[str, str]] = []
    for kind, value in _scan(text):
        if kind == "op":
            tokens.append(("op", value))
        else:
            try:
                tokens.extend(("word", w) for w in shlex.split(value, posix=True))
            except ValueError as exc:
                raise ShellSyntaxError(str(exc).lower()) from None
    lists: list[AndOr] = []
    cur = AndOr([], [])
    cmd = SimpleCommand([])
    i = 0

    def finish_command(op: str) -> None:
        nonlocal cmd
        if not cmd.argv and not cmd.redirects:
            raise ShellSyntaxError(f"unexpected \"{op.strip() or 'newline'}\"")
        cur.commands.append(cmd)
        cmd = SimpleCommand([])

    while i < len(tokens):
        kind, value = tokens[i]
        if kind == "word":
            cmd.argv.append(value)
        elif value in ("&&", "||"):
            finish_command(value)
            cur.joins.append(value)
        elif value in (";", "&", "\n"):
            if cmd.argv or cmd.redirects:
                finish_command(value)
            elif cur.commands and len(cur.joins) >= len(cur.commands):
                raise ShellSyntaxError(f"unexpected \"{value.strip() or 'newline'}\"")
            elif not cur.commands and value != "\n":
                raise ShellSyntaxError(f"unexpected \"{value}\"")
            if cur.commands:
                cur.background = value == "&"
                lists.append(cur)
                cur = AndOr([], [])
        elif value == "|":
            raise ShellSyntaxError("pipes are not supported by the virtual router")
        else:  # redirection
            m = re.fullmatch(r"(\d*)(>>|>&|<&|>|<)", value)
            assert m
            fd = int(m.group(1)) if m.group(1) else (0 if m.group(2).startswith("<") else 1)
            if i + 1 >= len(tokens) or tokens[i + 1][0] != "word":
                raise ShellSyntaxError(f"unexpected redirection target after \"{value}\"")
            cmd.redirects.append((fd, m.group(2), tokens[i + 1][1]))
            i += 1
        i += 1
    if cmd.argv or cmd.redirects:
        cur.commands.append(cmd)
    if cur.commands:
        if len(cur.joins) >= len(cur.commands):
            raise ShellSyntaxError("unexpected end of file")
        lists.append(cur)
    elif cur.joins:
        raise ShellSyntaxError("unexpected end of file")
    return lists


# ---------------------------------------------------------------------------------------------------------------
# Chanspec text (wf_chspec_aton / wf_chspec_ntoa)

def parse_chanspec_text(text: str) -> int:
    """``157/80``, ``36/40``, ``157``, ``6``, ``6l``/``6u`` (2.4 GHz 40 MHz), optional ``2g``/``5g`` prefix,
    or a hex chanspec ``0xe29b`` -> the d11ac chanspec. Raises :class:`ParameterError`."""
    s = text.strip().lower()
    if s.startswith("0x"):
        try:
            raw = int(s, 16)
            decode_chanspec(raw)
            return raw
        except (ValueError, BadChanspec):
            raise ParameterError(f"invalid chanspec {text!r}") from None
    m = re.fullmatch(r"(?:(2g|5g))?(\d{1,3})(?:/(\d{2,3}))?([lu])?", s)
    if not m:
        raise ParameterError(f"invalid chanspec {text!r}")
    band, ch, bw_text, side = m.group(1), int(m.group(2)), m.group(3), m.group(4)
    is_2g = ch <= 14
    if band and (band == "2g") != is_2g:
        raise ParameterError(f"invalid chanspec {text!r}")
    if side:
        if bw_text or not is_2g or not 1 <= ch <= 13:
            raise ParameterError(f"invalid chanspec {text!r}")
        centre = ch + 2 if side == "l" else ch - 2
        if not 3 <= centre <= 11:
            raise ParameterError(f"invalid chanspec {text!r}")
        return BAND_2G | (BW_MHZ_TO_CODE[40] << 11) | ((1 if side == "u" else 0) << 8) | centre
    bw = int(bw_text) if bw_text else 20
    if bw not in (20, 40, 80) or (is_2g and bw != 20) or ch not in valid_control_channels(bw):
        raise ParameterError(f"invalid chanspec {text!r}")
    return encode_chanspec(ch, bw)


def format_chanspec(raw: int) -> str:
    spec = decode_chanspec(raw)
    ctl = spec.control_channel
    if spec.bw_mhz == 20:
        return str(ctl)
    if spec.band_ghz == 2.4:
        return f"{ctl}{'u' if spec.sideband else 'l'}"
    return f"{ctl}/{spec.bw_mhz}"


def _strtol(text: str) -> int:
    """C ``strtol(text, NULL, 0)`` for the whole string: decimal, 0x hex or 0 octal."""
    t = text.strip().lower()
    try:
        if t.startswith("0x"):
            return int(t, 16)
        if len(t) > 1 and t.startswith("0"):
            return int(t, 8)
        return int(t, 10)
    except ValueError:
        raise ParameterError(f"invalid number {text!r}") from None


def _parse_mac(text: str) -> bytes:
    parts = text.split(":")
    if len(parts) != 6 or not all(re.fullmatch(r"[0-9a-fA-F]{1,2}", p) for p in parts):
        raise ParameterError(f"invalid MAC address {text!r}")
    return bytes(int(p, 16) for p in parts)


def makecsiparams(argv: list[str]) -> CsiParams:
    """The ``makecsiparams`` options: ``-c CHSPEC -C COREMASK -N NSSMASK -m MAC[,MAC..] -b BYTE -d DELAY -e 0|1``.

    Defaults as nexmon's tool: collection on, core and stream masks 1, no filters, delay 0.
    """
    try:
        opts, rest = getopt.getopt(argv, "c:C:N:m:b:d:e:rh")
    except getopt.GetoptError as exc:
        raise ParameterError(str(exc)) from None
    if rest:
        raise ParameterError(f"unexpected argument {rest[0]!r}")
    o = dict(opts)
    if "-c" not in o:
        raise ParameterError("missing chanspec (-c)")
    chanspec = parse_chanspec_text(o["-c"])
    macs = tuple(_parse_mac(m) for m in o["-m"].split(",")) if "-m" in o else ()
    if len(macs) > 4:
        raise ParameterError("at most 4 MAC addresses")
    core = _strtol(o.get("-C", "1"))
    nss = _strtol(o.get("-N", "1"))
    if not 1 <= core <= 0xF or not 1 <= nss <= 0xF:
        raise ParameterError("core and spatial stream masks must be 0x1..0xf")
    use_byte = "-b" in o
    first = _strtol(o["-b"]) if use_byte else 0
    enable = _strtol(o.get("-e", "1"))
    if enable not in (0, 1):
        raise ParameterError("-e takes 0 or 1")
    return CsiParams(chanspec, bool(enable), core, nss, use_byte, first, macs, _strtol(o.get("-d", "0")))


# ---------------------------------------------------------------------------------------------------------------
# Control client (the router behind a Unix socket)

class ControlClient:
    """The router API (:data:`wiros.sim.router.API_METHODS`) over a control socket; errors come back typed."""

    def __init__(self, path: str, timeout_s: float = 40.0) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        try:
            self.sock.connect(path)
        except OSError as exc:
            self.sock.close()
            raise RouterOffline(f"control socket {path}: {exc.strerror or exc}") from None
        self._rfile = self.sock.makefile("rb")

    def call(self, method: str, **params: Any) -> Any:
        params = {k: ({"__csi_b64__": v.to_base64()} if isinstance(v, CsiParams) else v) for k, v in params.items()}
        try:
            self.sock.sendall((json.dumps({"method": method, "params": params}) + "\n").encode())
            line = self._rfile.readline(1 << 20)
        except OSError as exc:
            raise RouterOffline(f"control socket {self.path}: {exc}") from None
        if not line:
            raise RouterOffline(f"control socket {self.path}: connection closed")
        reply = json.loads(line)
        if "error" in reply:
            err = reply["error"]
            if err["type"] == "RouterOffline":
                raise RouterOffline(err["message"])
            raise CommandError(err["message"], int(err.get("rc", 1)))
        return _from_json(reply["result"])

    def __getattr__(self, name: str) -> Callable[..., Any]:
        if name in API_METHODS:
            return lambda **kw: self.call(name, **kw)
        raise AttributeError(name)

    def close(self) -> None:
        self._rfile.close()
        self.sock.close()

    def __enter__(self) -> "ControlClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------------------------
# The interpreter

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
    """Runs parsed commands against a router (a :class:`~wiros.sim.router.VirtualRouter` or a :class:`ControlClient`).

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
                ioctl = _strtol(o["-s"])
                if ioctl == 500:
                    if "-b" not in o or "-v" not in o:
                        raise ParameterError("ioctl 500 needs -b -v BASE64")
                    params = CsiParams.from_base64(o["-v"])
                    if "-l" in o and _strtol(o["-l"]) < len(params.pack()):
                        raise ParameterError(f"buffer length {o['-l']} shorter than the 34-byte struct")
                    self.router.set_csi_params(iface=iface, params=params)
                    return 0
                raise ParameterError(f"ioctl {ioctl} is not supported by the virtual router")
            if "-g" in o and _strtol(o["-g"]) == 501:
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


def format_scan_entry(e: ScanEntry) -> str:
    """One ``wl scanresults`` block (three lines and a blank line)."""
    return (f'SSID: "{e.ssid}"\n'
            f"Mode: Managed\tRSSI: {e.rssi_dbm} dBm\tSNR: {e.rssi_dbm - e.noise_dbm} dB\tnoise: {e.noise_dbm} dBm\t"
            f"Flags: RSSI on-channel \tChannel: {format_chanspec(e.chanspec)}\n"
            f"BSSID: {e.bssid.upper()}\tCapability: ESS ShortSlot RRM\n\n")


def run_command(command: str, router: Any, cancelled: Callable[[], bool] | None = None) -> ShellResult:
    """Interpret one SSH exec command string against ``router``."""
    return Interpreter(router, cancelled).run(command)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wiros.sim.shell", description="Virtual router command line (sshd ForceCommand)")
    p.add_argument("--control", required=True, help="the router process's control socket")
    p.add_argument("--command", help="command string (default: $SSH_ORIGINAL_COMMAND)")
    args = p.parse_args(argv)
    command = args.command if args.command is not None else os.environ.get("SSH_ORIGINAL_COMMAND")
    if command is None:
        print("virtual router: interactive shells are not supported; run a command", file=sys.stderr)
        return 1
    try:
        client = ControlClient(args.control)
    except RouterOffline as exc:
        print(f"virtual router unavailable: {exc}", file=sys.stderr)
        return 255
    with client:
        res = run_command(command, client)
    sys.stdout.write(res.stdout)
    sys.stderr.write(res.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    return res.rc


if __name__ == "__main__":
    sys.exit(main())
