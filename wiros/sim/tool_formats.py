"""Argument and output formats of the virtual router's tools: ``wl chanspec`` text (``wf_chspec_aton`` /
``wf_chspec_ntoa``), the ``makecsiparams`` options, C ``strtol`` numbers and the ``wl scanresults`` block."""

from __future__ import annotations

import getopt
import re

from wiros.csi.channels import BAND_2G, BW_MHZ_TO_CODE, decode_chanspec, encode_chanspec, valid_control_channels
from wiros.csi.errors import BadChanspec
from wiros.errors import ParameterError
from wiros.sim.router_state import CsiParams, ScanEntry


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
    """A chanspec as ``wl chanspec`` prints it: ``157/80``, ``36/40``, ``6``, ``6l``/``6u``."""
    spec = decode_chanspec(raw)
    ctl = spec.control_channel
    if spec.bw_mhz == 20:
        return str(ctl)
    if spec.band_ghz == 2.4:
        return f"{ctl}{'u' if spec.sideband else 'l'}"
    return f"{ctl}/{spec.bw_mhz}"


def strtol(text: str) -> int:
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
    core = strtol(o.get("-C", "1"))
    nss = strtol(o.get("-N", "1"))
    if not 1 <= core <= 0xF or not 1 <= nss <= 0xF:
        raise ParameterError("core and spatial stream masks must be 0x1..0xf")
    use_byte = "-b" in o
    first = strtol(o["-b"]) if use_byte else 0
    enable = strtol(o.get("-e", "1"))
    if enable not in (0, 1):
        raise ParameterError("-e takes 0 or 1")
    return CsiParams(chanspec, bool(enable), core, nss, use_byte, first, macs, strtol(o.get("-d", "0")))


def format_scan_entry(e: ScanEntry) -> str:
    """One ``wl scanresults`` block (three lines and a blank line)."""
    return (f'SSID: "{e.ssid}"\n'
            f"Mode: Managed\tRSSI: {e.rssi_dbm} dBm\tSNR: {e.rssi_dbm - e.noise_dbm} dB\tnoise: {e.noise_dbm} dBm\t"
            f"Flags: RSSI on-channel \tChannel: {format_chanspec(e.chanspec)}\n"
            f"BSSID: {e.bssid.upper()}\tCapability: ESS ShortSlot RRM\n\n")
