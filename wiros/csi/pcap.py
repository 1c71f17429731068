"""pcap and pcapng reading (and pcap writing) of nexmon UDP datagrams, without external dependencies.

Only IPv4/UDP datagrams to the nexmon port are returned. The UDP payload is sized from the UDP length field, never
from the capture record (real captures carry Ethernet trailer padding).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Iterator

import numpy as np

from wiros.csi.errors import CaptureError
from wiros.csi.nexmon import NEXMON_UDP_PORT

_PCAP_MAGIC = {b"\xd4\xc3\xb2\xa1": ("<", 1e-6), b"\xa1\xb2\xc3\xd4": (">", 1e-6),
               b"\x4d\x3c\xb2\xa1": ("<", 1e-9), b"\xa1\xb2\x3c\x4d": (">", 1e-9)}
_PCAPNG_SHB = 0x0A0D0D0A
LINK_ETHERNET, LINK_RAW, LINK_IPV4, LINK_SLL, LINK_SLL2 = 1, 101, 228, 113, 276


@dataclass
class UdpRecords:
    """UDP payloads of a capture: ``payloads[i]`` received at ``t[i]`` (s) from ``src[i]`` (dotted IPv4)."""

    t: np.ndarray
    src: list[str]
    payloads: list[bytes]
    record_bytes: list[int] = field(default_factory=list)  # captured length of each record (incl. padding)
    skipped: int = 0  # records that were not IPv4/UDP to the port, or were truncated

    def __len__(self) -> int:
        return len(self.payloads)


def _l3_offset(linktype: int, frame: bytes) -> int | None:
    if linktype == LINK_ETHERNET:
        if len(frame) < 14:
            return None
        off, ethertype = 14, struct.unpack_from(">H", frame, 12)[0]
        while ethertype in (0x8100, 0x88A8) and len(frame) >= off + 4:  # VLAN tags
            ethertype = struct.unpack_from(">H", frame, off + 2)[0]
            off += 4
        return off if ethertype == 0x0800 else None
    if linktype in (LINK_RAW, LINK_IPV4):
        return 0
    if linktype == LINK_SLL:
        return 16 if len(frame) >= 16 and struct.unpack_from(">H", frame, 14)[0] == 0x0800 else None
    if linktype == LINK_SLL2:
        return 20 if len(frame) >= 20 and struct.unpack_from(">H", frame, 0)[0] == 0x0800 else None
    return None


def _udp_payload(linktype: int, frame: bytes, port: int | None) -> tuple[str, bytes] | None:
    off = _l3_offset(linktype, frame)
    if off is None or len(frame) < off + 28:
        return None
    vihl = frame[off]
    if vihl >> 4 != 4 or frame[off + 9] != 17:
        return None
    ihl = (vihl & 0x0F) * 4
    udp = off + ihl
    if len(frame) < udp + 8:
        return None
    dport, ulen = struct.unpack_from(">2xHH", frame, udp)
    if port is not None and dport != port:
        return None
    end = udp + ulen
    if ulen < 8 or end > len(frame):
        return None
    src = ".".join(str(b) for b in frame[off + 12:off + 16])
    return src, frame[udp + 8:end]


def _iter_pcap(f: BinaryIO, path: Path, head: bytes) -> Iterator[tuple[int, float, bytes]]:
    endian, tick = _PCAP_MAGIC[head[:4]]
    rest = f.read(20)
    if len(rest) < 20:
        raise CaptureError(path, "truncated pcap global header")
    linktype = struct.unpack(endian + "I", rest[16:20])[0] & 0x0FFFFFFF
    rec = struct.Struct(endian + "IIII")
    data = f.read()
    pos, n = 0, len(data)
    while pos + 16 <= n:
        sec, frac, incl, _orig = rec.unpack_from(data, pos)
        pos += 16
        if incl > 262144 or pos + incl > n:
            raise CaptureError(path, f"truncated or corrupt packet record at byte {24 + pos - 16}")
        yield linktype, sec + frac * tick, data[pos:pos + incl]
        pos += incl
    if pos != n:
        raise CaptureError(path, f"truncated packet record header at byte {24 + pos}")


def _iter_pcapng(f: BinaryIO, path: Path, head: bytes) -> Iterator[tuple[int, float, bytes]]:
    data = head + f.read()
    pos, n = 0, len(data)
    endian = "<"
    interfaces: list[tuple[int, float]] = []
    while pos + 12 <= n:
        btype = struct.unpack_from(endian + "I", data, pos)[0]
        if btype == _PCAPNG_SHB:
            bom = data[pos + 8:pos + 12]
            endian = "<" if bom == b"\x4d\x3c\x2b\x1a" else ">" if bom == b"\x1a\x2b\x3c\x4d" else ""
            if not endian:
                raise CaptureError(path, f"bad pcapng byte-order magic at byte {pos}")
            interfaces = []
        blen = struct.unpack_from(endian + "I", data, pos + 4)[0]
        if blen < 12 or blen % 4 or pos + blen > n:
            raise CaptureError(path, f"truncated or corrupt pcapng block at byte {pos}")
        body = data[pos + 8:pos + blen - 4]
        if btype == 1:  # interface description
            linktype = struct.unpack_from(endian + "H", body, 0)[0]
            tsres = 1e-6
            opt = 8
            while opt + 4 <= len(body):
                code, olen = struct.unpack_from(endian + "HH", body, opt)
                if code == 0:
                    break
                if code == 9 and olen >= 1:
                    v = body[opt + 4]
                    tsres = 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0 ** -v
                opt += 4 + ((olen + 3) & ~3)
            interfaces.append((linktype, tsres))
        elif btype == 6:  # enhanced packet
            iface, ts_hi, ts_lo, cap = struct.unpack_from(endian + "IIII", body, 0)
            if iface >= len(interfaces) or 20 + cap > len(body):
                raise CaptureError(path, f"corrupt enhanced packet block at byte {pos}")
            linktype, tsres = interfaces[iface]
            yield linktype, ((ts_hi << 32) | ts_lo) * tsres, body[20:20 + cap]
        elif btype == 3 and interfaces:  # simple packet
            yield interfaces[0][0], 0.0, body[4:]
        pos += blen
    if pos != n:
        raise CaptureError(path, f"truncated pcapng block at byte {pos}")


def read_udp(path: str | Path, port: int | None = NEXMON_UDP_PORT) -> UdpRecords:
    """Read every IPv4/UDP payload to ``port`` (``None``: any port) from a pcap or pcapng file."""
    path = Path(path)
    try:
        f = path.open("rb")
    except OSError as exc:
        raise CaptureError(path, f"cannot open: {exc.strerror or exc}") from exc
    with f:
        head = f.read(4)
        if head in _PCAP_MAGIC:
            records = _iter_pcap(f, path, head)
        elif len(head) == 4 and struct.unpack("<I", head)[0] == _PCAPNG_SHB:
            records = _iter_pcapng(f, path, head)
        else:
            raise CaptureError(path, "not a pcap or pcapng file (unknown magic number)")
        times: list[float] = []
        srcs: list[str] = []
        payloads: list[bytes] = []
        record_bytes: list[int] = []
        skipped = 0
        for linktype, t, frame in records:
            got = _udp_payload(linktype, frame, port)
            if got is None:
                skipped += 1
                continue
            times.append(t)
            srcs.append(got[0])
            payloads.append(got[1])
            record_bytes.append(len(frame))
    return UdpRecords(np.asarray(times, dtype=float), srcs, payloads, record_bytes, skipped)


def write_pcap(path: str | Path, records: list[tuple[float, bytes]], *, src_ip: str = "10.10.10.10",
               dst_ip: str = "255.255.255.255", port: int = NEXMON_UDP_PORT) -> None:
    """Write UDP payloads as an Ethernet pcap, framed as the nexmon firmware sends them."""
    src = bytes(int(x) for x in src_ip.split("."))
    dst = bytes(int(x) for x in dst_ip.split("."))
    eth = b"\xff" * 6 + b"NEXMON" + b"\x08\x00"
    with Path(path).open("wb") as f:
        f.write(struct.pack("<IHHiIII", 0xA1B2C3D4, 2, 4, 0, 0, 65535, LINK_ETHERNET))
        for t, payload in records:
            udp = struct.pack(">HHHH", port, port, 8 + len(payload), 0) + payload
            ip = struct.pack(">BBHHHBBH4s4s", 0x45, 0, 20 + len(udp), 0, 0, 1, 17, 0, src, dst)
            frame = eth + ip + udp
            sec = int(t)
            f.write(struct.pack("<IIII", sec, int(round((t - sec) * 1e6)) % 1_000_000, len(frame), len(frame)))
            f.write(frame)
