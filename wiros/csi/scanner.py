"""Parse ``wl scanresults`` output into access points, split by band and sorted by RSSI (strongest first).

One block per BSS starts at an ``SSID:`` line (see docs/router_protocol.md). The channel comes from the
``Channel: 157/80`` field (``CH``, ``CH/BW``, ``CHl``/``CHu``) or, on real routers, from the ``Chanspec:`` line.
Unlike the original scanner, the last block is parsed too and both bands are sorted. Blocks without a BSSID, RSSI or
channel are skipped and counted in :attr:`ScanResult.skipped`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from wiros.csi.channels import decode_chanspec
from wiros.csi.errors import BadChanspec
from wiros.csi.macfilter import MacFilter


@dataclass(frozen=True)
class AccessPoint:
    mac: str            # BSSID, lower case "aa:bb:cc:dd:ee:ff"
    channel: int        # control channel
    bw: int             # MHz
    rssi_dbm: int
    ssid: str = ""

    @property
    def band_ghz(self) -> float:
        return 2.4 if self.channel <= 14 else 5.0


@dataclass
class ScanResult:
    aps_2g: list[AccessPoint] = field(default_factory=list)
    aps_5g: list[AccessPoint] = field(default_factory=list)
    skipped: int = 0

    @property
    def all(self) -> list[AccessPoint]:
        """Both bands, strongest first."""
        return sorted(self.aps_2g + self.aps_5g, key=lambda a: -a.rssi_dbm)


_SSID = re.compile(r'^\s*SSID:\s*"?(.*?)"?\s*$')
_RSSI = re.compile(r"RSSI:\s*(-?\d+)\s*dBm")
_BSSID = re.compile(r"BSSID:\s*((?:[0-9A-Fa-f]{2}:){5}[0-9A-Fa-f]{2})")
_CHANNEL = re.compile(r"(?<![A-Za-z])Channel:\s*(\d+)([lu]|/(\d+))?")
_CHANSPEC = re.compile(r"Chanspec:\s*[\d.]+GHz\s+channel\s+(\d+)\s+(\d+)MHz\s*\(0x([0-9a-fA-F]+)\)")


def _parse_block(lines: list[str]) -> AccessPoint | None:
    text = "\n".join(lines)
    ssid_m = _SSID.match(lines[0]) if lines else None
    rssi_m, bssid_m = _RSSI.search(text), _BSSID.search(text)
    if not (rssi_m and bssid_m):
        return None
    channel = bw = None
    cm = _CHANNEL.search(text)
    if cm:
        channel = int(cm.group(1))
        bw = 40 if cm.group(2) in ("l", "u") else int(cm.group(3)) if cm.group(3) else 20
    sm = _CHANSPEC.search(text)
    if sm:
        try:
            cs = decode_chanspec(int(sm.group(3), 16))
            channel, bw = cs.control_channel, cs.bw_mhz
        except (BadChanspec, KeyError, ValueError):
            pass
    if channel is None or bw not in (20, 40, 80, 160) or not 1 <= channel <= 196:
        return None
    return AccessPoint(bssid_m.group(1).lower(), channel, bw, int(rssi_m.group(1)),
                       ssid_m.group(1) if ssid_m else "")


def parse_scanresults(text: str, mac_filter: MacFilter | str = "") -> ScanResult:
    """Parse ``wl scanresults`` output (see module docstring)."""
    filt = mac_filter if isinstance(mac_filter, MacFilter) else MacFilter.parse(mac_filter)
    blocks: list[list[str]] = []
    for line in text.splitlines():
        if _SSID.match(line):
            blocks.append([line])
        elif blocks:
            blocks[-1].append(line)
    result = ScanResult()
    for block in blocks:
        ap = _parse_block(block)
        if ap is None:
            result.skipped += 1
            continue
        if not filt.matches(ap.mac):
            continue
        (result.aps_2g if ap.channel <= 14 else result.aps_5g).append(ap)
    result.aps_2g.sort(key=lambda a: -a.rssi_dbm)   # stable: ties keep scan order
    result.aps_5g.sort(key=lambda a: -a.rssi_dbm)
    return result
