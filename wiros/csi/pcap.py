"""pcap and pcapng reading (and pcap writing) of nexmon UDP datagrams, without external dependencies.

Only IPv4/UDP datagrams to the nexmon port are returned. The UDP payload is sized from the UDP length field, never
from the capture record (real captures carry Ethernet trailer padding). Reading is vectorised: record headers are
walked once, then the link, IP and UDP headers of all records are parsed with numpy, and payloads stay views into
the file buffer until someone asks for ``bytes``.
"""

from __future__ import annotations

import mmap
import os
import struct
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from wiros.csi.errors import CaptureError
from wiros.csi.nexmon import NEXMON_UDP_PORT

_PCAP_MAGIC = {b"\xd4\xc3\xb2\xa1": ("<", 1e-6), b"\xa1\xb2\xc3\xd4": (">", 1e-6),
               b"\x4d\x3c\xb2\xa1": ("<", 1e-9), b"\xa1\xb2\x3c\x4d": (">", 1e-9)}
_PCAPNG_SHB = 0x0A0D0D0A
LINK_ETHERNET, LINK_RAW, LINK_IPV4, LINK_SLL, LINK_SLL2 = 1, 101, 228, 113, 276
_MAX_RECORD = 262144


@dataclass
class UdpRecords:
    """UDP payloads of a capture. Payload i is ``buffer[offset[i]:offset[i] + length[i]]``, received at ``t[i]``
    (s) from ``src[i]`` (dotted IPv4). ``record_bytes`` is each record's captured length (including padding)."""

    t: np.ndarray
    src: np.ndarray
    buffer: np.ndarray
    offset: np.ndarray
    length: np.ndarray
    record_bytes: np.ndarray
    skipped: int = 0  # records that were not IPv4/UDP to the port, or were truncated

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @cached_property
    def payloads(self) -> list[bytes]:
        data = self.buffer.tobytes() if self.buffer.size else b""
        return [data[o:o + n] for o, n in zip(self.offset.tolist(), self.length.tolist())]

    def rows(self, index: np.ndarray, width: int, skip: int = 0) -> np.ndarray:
        """Bytes ``skip:skip + width`` of payloads ``index`` as a read-only (len(index), width) uint8 array: a view
        of the buffer when those payloads are evenly spaced in it (the usual capture: one record size), else a copy.
        Each row is contiguous either way."""
        windows = np.lib.stride_tricks.sliding_window_view(self.buffer, width)  # a view: row i = buffer[i:i+width]
        starts = self.offset[index] + skip
        if starts.size > 1:
            step = int(starts[1] - starts[0])
            if step > 0 and starts[-1] - starts[0] == step * (starts.size - 1) and (np.diff(starts) == step).all():
                return windows[int(starts[0])::step][:starts.size]
        copy = windows[starts]
        copy.setflags(write=False)
        return copy


def _walk_pcap(data: memoryview, path: Path, endian: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Record data offsets, captured lengths, and the two timestamp words of a classic pcap."""
    rec = struct.Struct(endian + "IIII")
    n = len(data)
    if n >= 40:  # fast path: every record has the same captured length (one bandwidth, no padding)
        incl = rec.unpack_from(data, 24)[2]
        stride = 16 + incl
        if 0 < incl <= _MAX_RECORD and (n - 24) % stride == 0:
            count = (n - 24) // stride
            headers = np.frombuffer(data, dtype=np.dtype(endian + "u4"), offset=24).reshape(-1)
            headers = np.lib.stride_tricks.as_strided(headers, (count, 4), (stride, 4))
            if np.all(headers[:, 2] == incl):
                offsets = 24 + 16 + stride * np.arange(count, dtype=np.int64)
                return (offsets, np.full(count, incl, np.int64), headers[:, 0].astype(np.float64),
                        headers[:, 1].astype(np.float64))
    offsets, lengths, sec, frac = [], [], [], []
    pos = 24
    while pos + 16 <= n:
        s, f, incl, _orig = rec.unpack_from(data, pos)
        pos += 16
        if incl > _MAX_RECORD or pos + incl > n:
            raise CaptureError(path, f"truncated or corrupt packet record at byte {pos - 16}")
        offsets.append(pos)
        lengths.append(incl)
        sec.append(s)
        frac.append(f)
        pos += incl
    if pos != n:
        raise CaptureError(path, f"truncated packet record header at byte {pos}")
    return (np.asarray(offsets, np.int64), np.asarray(lengths, np.int64), np.asarray(sec, np.float64),
            np.asarray(frac, np.float64))


def _walk_pcapng(data: memoryview, path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Record data offsets, captured lengths, timestamps and link types of a pcapng file."""
    pos, n = 0, len(data)
    endian = "<"
    interfaces: list[tuple[int, float]] = []
    offsets, lengths, times, links = [], [], [], []
    while pos + 12 <= n:
        btype = struct.unpack_from(endian + "I", data, pos)[0]
        if btype == _PCAPNG_SHB:
            bom = bytes(data[pos + 8:pos + 12])
            endian = "<" if bom == b"\x4d\x3c\x2b\x1a" else ">" if bom == b"\x1a\x2b\x3c\x4d" else ""
            if not endian:
                raise CaptureError(path, f"bad pcapng byte-order magic at byte {pos}")
            interfaces = []
        blen = struct.unpack_from(endian + "I", data, pos + 4)[0]
        if blen < 12 or blen % 4 or pos + blen > n:
            raise CaptureError(path, f"truncated or corrupt pcapng block at byte {pos}")
        body = pos + 8
        if btype == 1:  # interface description
            linktype = struct.unpack_from(endian + "H", data, body)[0]
            tsres, opt, end = 1e-6, body + 8, pos + blen - 4
            while opt + 4 <= end:
                code, olen = struct.unpack_from(endian + "HH", data, opt)
                if code == 0:
                    break
                if code == 9 and olen >= 1:
                    v = data[opt + 4]
                    tsres = 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0 ** -v
                opt += 4 + ((olen + 3) & ~3)
            interfaces.append((linktype, tsres))
        elif btype == 6:  # enhanced packet
            iface, ts_hi, ts_lo, cap = struct.unpack_from(endian + "IIII", data, body)
            if iface >= len(interfaces) or 28 + cap > blen:
                raise CaptureError(path, f"corrupt enhanced packet block at byte {pos}")
            linktype, tsres = interfaces[iface]
            offsets.append(body + 20)
            lengths.append(cap)
            times.append(((ts_hi << 32) | ts_lo) * tsres)
            links.append(linktype)
        elif btype == 3 and interfaces:  # simple packet
            offsets.append(body + 4)
            lengths.append(blen - 16)
            times.append(0.0)
            links.append(interfaces[0][0])
        pos += blen
    if pos != n:
        raise CaptureError(path, f"truncated pcapng block at byte {pos}")
    return (np.asarray(offsets, np.int64), np.asarray(lengths, np.int64), np.asarray(times, np.float64),
            np.asarray(links, np.int64))


def _l3_offsets(buf: np.ndarray, start: np.ndarray, length: np.ndarray, links: np.ndarray) -> np.ndarray:
    """Offset of the IPv4 header in each record (-1 when the record carries no IPv4)."""
    l3 = np.full(start.shape, -1, np.int64)

    def byte(off: np.ndarray, sel: np.ndarray) -> np.ndarray:
        ok = off < start + length
        out = np.zeros(off.shape, np.int64)
        out[sel & ok] = buf[off[sel & ok]]
        return out

    eth = links == LINK_ETHERNET
    if eth.any():
        pos = start + 12
        etype = byte(pos, eth) << 8 | byte(pos + 1, eth)
        for _ in range(2):  # up to two VLAN tags
            vlan = eth & ((etype == 0x8100) | (etype == 0x88A8))
            pos = np.where(vlan, pos + 4, pos)
            etype = np.where(vlan, byte(pos, vlan) << 8 | byte(pos + 1, vlan), etype)
        l3 = np.where(eth & (etype == 0x0800), pos + 2, l3)
    raw = (links == LINK_RAW) | (links == LINK_IPV4)
    l3 = np.where(raw, start, l3)
    sll = links == LINK_SLL
    if sll.any():
        l3 = np.where(sll & ((byte(start + 14, sll) << 8 | byte(start + 15, sll)) == 0x0800), start + 16, l3)
    sll2 = links == LINK_SLL2
    if sll2.any():
        l3 = np.where(sll2 & ((byte(start, sll2) << 8 | byte(start + 1, sll2)) == 0x0800), start + 20, l3)
    return l3


def read_udp(path: str | Path, port: int | None = NEXMON_UDP_PORT, *, mapped: bool = False) -> UdpRecords:
    """Read every IPv4/UDP payload to ``port`` (``None``: any port) from a pcap or pcapng file.

    ``mapped=True`` maps a regular file into memory instead of copying it (~50 ms less for a 100 MB capture). The
    records then read the file itself: truncating it while they are in use kills the process (SIGBUS), so only a
    short-lived reader (``wiros decode``) asks for it; appending, as a running capture does, is harmless."""
    path = Path(path)
    try:
        mapping = _map(path) if mapped else None
        raw_bytes: bytes | mmap.mmap = path.read_bytes() if mapping is None else mapping
    except OSError as exc:
        raise CaptureError(path, f"cannot open: {exc.strerror or exc}") from exc
    data = memoryview(raw_bytes)
    head = bytes(data[:4])
    if head in _PCAP_MAGIC:
        if len(data) < 24:
            raise CaptureError(path, "truncated pcap global header")
        endian, tick = _PCAP_MAGIC[head]
        linktype = struct.unpack_from(endian + "I", data, 20)[0] & 0x0FFFFFFF
        start, length, sec, frac = _walk_pcap(data, path, endian)
        t = sec + frac * tick
        links = np.full(start.shape, linktype, np.int64)
    elif len(head) == 4 and struct.unpack("<I", head)[0] == _PCAPNG_SHB:
        start, length, t, links = _walk_pcapng(data, path)
    else:
        raise CaptureError(path, "not a pcap or pcapng file (unknown magic number)")

    buf = np.frombuffer(raw_bytes, dtype=np.uint8)
    end = start + length
    l3 = _l3_offsets(buf, start, length, links)
    ok = (l3 >= 0) & (l3 + 28 <= end)
    safe_l3 = np.where(ok, l3, 0)
    vihl = buf[safe_l3].astype(np.int64)
    ok &= (vihl >> 4 == 4) & (buf[np.minimum(safe_l3 + 9, buf.size - 1)] == 17)
    udp = safe_l3 + (vihl & 0x0F) * 4
    ok &= udp + 8 <= end
    udp = np.where(ok, udp, 0)

    def be16(off: np.ndarray) -> np.ndarray:
        off = np.minimum(off, buf.size - 2)
        return buf[off].astype(np.int64) << 8 | buf[off + 1]

    if port is not None:
        ok &= be16(udp + 2) == port
    ulen = be16(udp + 4)
    ok &= (ulen >= 8) & (udp + ulen <= end)
    index = np.flatnonzero(ok)
    src_ip = buf[safe_l3[index, None] + np.arange(12, 16)]
    src_u32 = src_ip.astype(np.uint32) @ np.array([1 << 24, 1 << 16, 1 << 8, 1], np.uint32)
    unique_src, inverse = np.unique(src_u32, return_inverse=True)
    names = np.array([f"{s >> 24}.{(s >> 16) & 255}.{(s >> 8) & 255}.{s & 255}" for s in unique_src.tolist()],
                     dtype=object)
    return UdpRecords(t[index], names[inverse] if index.size else np.array([], dtype=object), buf,
                      udp[index] + 8, ulen[index] - 8, length[index], int(start.size - index.size))


def _map(path: Path) -> mmap.mmap | None:
    """A read-only map of ``path``; None for what is not mapped (missing, empty, not a regular file: those are
    read, so they fail or succeed exactly as without mapping)."""
    if not path.is_file():
        return None
    with path.open("rb") as f:
        if os.fstat(f.fileno()).st_size == 0:
            return None
        return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)


def write_pcap(path: str | Path, records: list[tuple[float, bytes]], *, src_ip: str = "10.10.10.10",
               dst_ip: str = "255.255.255.255", port: int = NEXMON_UDP_PORT) -> None:  # header fields of a file, as the firmware frames them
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
