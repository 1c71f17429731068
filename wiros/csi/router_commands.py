"""The shell commands the CSI node sends to a nexmon router (docs/router_protocol.md), built without any I/O.

Every value put into a command is validated first and then ``shlex.quote``-d, so no parameter can inject a command;
:class:`~wiros.csi.router.RouterClient` runs them over SSH.
"""

from __future__ import annotations

import base64
import shlex
import struct
from dataclasses import dataclass

from wiros.csi.channels import encode_chanspec, validate_channel
from wiros.csi.macfilter import MacFilter, parse_mac
from wiros.errors import ParameterError

CSI_DIR = "/jffs/csi"
WL = "/usr/sbin/wl"
IFCONFIG = "/sbin/ifconfig"
CSI_DELAY_US = 0x50


def check_int(name: str, value: object, lo: int, hi: int) -> int:
    """``value`` when it is an integer (not a bool) in ``lo..hi``, else :class:`ParameterError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParameterError(f"{name} must be an integer, got {value!r}")
    if not lo <= value <= hi:
        raise ParameterError(f"{name} {value} out of range {lo}..{hi}")
    return value


def iface_for_channel(channel: int) -> str:
    """``eth6`` (5 GHz radio) for channels >= 32, else ``eth5`` (2.4 GHz)."""
    return "eth6" if channel >= 32 else "eth5"


def chanspec_arg(channel: int, bw_mhz: int) -> str:
    """The ``wl chanspec`` argument: ``CH`` at 20 MHz, ``CH/BW`` at 5 GHz, ``CHl``/``CHu`` for 2.4 GHz 40 MHz."""
    validate_channel(channel, bw_mhz)
    if bw_mhz == 20:
        return str(channel)
    if channel <= 14:
        sideband = (encode_chanspec(channel, bw_mhz) >> 8) & 0x7
        return f"{channel}{'l' if sideband == 0 else 'u'}"
    return f"{channel}/{bw_mhz}"


def csi_params(channel: int, bw_mhz: int, core_mask: int = 0xF, nss_mask: int = 0xF,
               mac_filter: MacFilter | str = "") -> bytes:
    """The 34-byte nexmon CSI parameter struct (what ``makecsiparams`` builds) for ``nexutil -s500``."""
    validate_channel(channel, bw_mhz)
    check_int("core_mask", core_mask, 1, 0xF)
    check_int("nss_mask", nss_mask, 1, 0xF)
    filt = mac_filter if isinstance(mac_filter, MacFilter) else MacFilter.parse(mac_filter)
    entry = filt.hardware_entry()
    macs = (entry or b"").ljust(4 * 6, b"\0")
    return struct.pack("<HBBBBH24sH", encode_chanspec(channel, bw_mhz), 1, (nss_mask << 4) | core_mask, 0, 0,
                       1 if entry else 0, macs, CSI_DELAY_US)


def configure_command(channel: int, bw_mhz: int, core_mask: int = 0xF, nss_mask: int = 0xF,
                      mac_filter: MacFilter | str = "") -> str:
    """The receiver-mode configuration command (one exec, steps joined with ``&&``)."""
    b64 = base64.b64encode(csi_params(channel, bw_mhz, core_mask, nss_mask, mac_filter)).decode("ascii")
    q = shlex.quote
    iface = q(iface_for_channel(channel))
    steps = [
        f"sh {CSI_DIR}/reload.sh",
        f"{WL} -i {iface} up",
        f"{WL} -i {iface} radio on",
        f"{WL} -i {iface} country UG",
        f"{WL} -i {iface} monitor 1",
        f"{IFCONFIG} {iface} up",
        f"{WL} -i {iface} chanspec {q(chanspec_arg(channel, bw_mhz))}",
        f"{CSI_DIR}/nexutil -I {iface} -s500 -b -l38 -v {q(b64)}",
    ]
    return " && ".join(steps)


def beacon_command(bw_mhz: int, nss: int, period_us: int, mac: str, iface: str = "eth6") -> str:
    """Start the beacon injector in the background (returns at once; its output goes to /dev/null)."""
    if bw_mhz not in (20, 40, 80):
        raise ParameterError(f"beacon bandwidth must be 20, 40 or 80 MHz, got {bw_mhz!r}")
    if iface not in ("eth5", "eth6"):
        raise ParameterError(f"interface must be eth5 or eth6, got {iface!r}")
    check_int("beacon nss", nss, 1, 4 if iface == "eth6" else 3)
    check_int("beacon period_us", period_us, 1000, 60_000_000)
    octets = [f"{b:02x}" for b in parse_mac(mac)]
    args = " ".join(shlex.quote(a) for a in [str(bw_mhz), str(nss), str(period_us), iface, *octets])
    return f"{CSI_DIR}/send.sh {args} </dev/null >/dev/null 2>&1 &"


STOP_BEACON_COMMAND = "killall send.sh"
REBOOT_COMMAND = "reboot"


def scan_command(iface: str = "eth6", settle_s: int = 3) -> str:
    """The AP scan: ``wl scan``, wait ``settle_s``, then ``wl scanresults``."""
    if iface not in ("eth5", "eth6"):
        raise ParameterError(f"interface must be eth5 or eth6, got {iface!r}")
    check_int("scan settle_s", settle_s, 0, 60)
    i = shlex.quote(iface)
    return f"{WL} -i {i} scan && sleep {settle_s} && {WL} -i {i} scanresults"


@dataclass(frozen=True)
class CsiConfig:
    """A receiver configuration as applied to the router."""

    channel: int
    bw_mhz: int
    core_mask: int = 0xF
    nss_mask: int = 0xF
    mac_filter: str = ""

    def validate(self) -> "CsiConfig":
        """This configuration, after checking it (:func:`csi_params`; raises :class:`ParameterError`)."""
        csi_params(self.channel, self.bw_mhz, self.core_mask, self.nss_mask, self.mac_filter)
        return self


__all__ = ["CSI_DELAY_US", "CSI_DIR", "CsiConfig", "IFCONFIG", "REBOOT_COMMAND", "STOP_BEACON_COMMAND", "WL",
           "beacon_command", "chanspec_arg", "check_int", "configure_command", "csi_params", "iface_for_channel",
           "scan_command"]
