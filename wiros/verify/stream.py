"""Frames of a recording with bounded memory.

Bags are streamed message by message by :func:`wiros.csi.bag.read_frames`. pcap/pcapng captures are read by
:func:`wiros.csi.pcap.read_udp`, which loads the whole file; here a capture is cut into chunks of whole packet records
(each chunk written, with the file's global header or its pcapng section and interface blocks, to a scratch file and
decoded there), and all chunks feed one :func:`~wiros.csi.frames.assemble`, so a frame split across a chunk boundary
is still assembled. Memory is O(chunk), whatever the recording length.

A damaged recording raises :class:`~wiros.csi.errors.CaptureError` (naming the file and the byte) *after* every frame
before the damage was yielded, so callers can keep what was readable and report the damage.
"""

from __future__ import annotations

import struct
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable, Iterator

from wiros.csi.capture import CaptureStats, is_pcap
from wiros.csi.errors import CaptureError
from wiros.csi.frames import Frame, assemble
from wiros.csi.nexmon import Datagram
from wiros.csi.nexmon_batch import decode_batch
from wiros.csi.pcap import read_udp

CHUNK_BYTES = 2 << 20            # ~2000 datagrams at 80 MHz
ASSEMBLY_TIMEOUT_S = 0.05        # as wiros.csi.capture.iter_pcap_frames
_PCAP_MAGICS = {b"\xd4\xc3\xb2\xa1": "<", b"\xa1\xb2\xc3\xd4": ">", b"\x4d\x3c\xb2\xa1": "<", b"\xa1\xb2\x3c\x4d": ">"}
_PCAPNG_SHB = 0x0A0D0D0A
_MAX_RECORD = 262144


def _read_exact(f: BinaryIO, n: int) -> bytes:
    return f.read(n)


def _pcap_chunks(path: Path, f: BinaryIO, head: bytes, chunk_bytes: int) -> Iterator[tuple[bytes, int]]:
    """(file header + whole records, bytes consumed) of a classic pcap."""
    rest = f.read(20)
    if len(rest) < 20:
        raise CaptureError(path, "truncated pcap global header")
    header = head + rest
    endian = _PCAP_MAGICS[head]
    rec = struct.Struct(endian + "IIII")
    buf = bytearray()
    pos = 24
    while True:
        rh = f.read(16)
        if not rh:
            break
        if len(rh) < 16:
            if buf:
                yield header + bytes(buf), pos
            raise CaptureError(path, f"truncated packet record header at byte {pos}")
        incl = rec.unpack(rh)[2]
        body = f.read(incl) if incl <= _MAX_RECORD else b""
        if incl > _MAX_RECORD or len(body) < incl:
            if buf:
                yield header + bytes(buf), pos
            raise CaptureError(path, f"truncated or corrupt packet record at byte {pos}")
        buf += rh
        buf += body
        pos += 16 + incl
        if len(buf) >= chunk_bytes:
            yield header + bytes(buf), pos
            buf.clear()
    if buf:
        yield header + bytes(buf), pos


def _pcapng_chunks(path: Path, f: BinaryIO, head: bytes, chunk_bytes: int) -> Iterator[tuple[bytes, int]]:
    """(section header + interface blocks + packet blocks, bytes consumed) of a pcapng file."""
    preamble = bytearray()
    buf = bytearray()
    endian = "<"
    pos = 0
    pending = head
    while True:
        first = pending + f.read(8 - len(pending))
        pending = b""
        if not first:
            break
        if len(first) < 8:
            if buf:
                yield bytes(preamble + buf), pos
            raise CaptureError(path, f"truncated pcapng block at byte {pos}")
        btype = struct.unpack(endian + "I", first[:4])[0]
        if btype == _PCAPNG_SHB or struct.unpack("<I", first[:4])[0] == _PCAPNG_SHB:
            bom = f.read(4)
            endian = "<" if bom == b"\x4d\x3c\x2b\x1a" else ">" if bom == b"\x1a\x2b\x3c\x4d" else ""
            if not endian:
                raise CaptureError(path, f"bad pcapng byte-order magic at byte {pos}")
            btype = _PCAPNG_SHB
            blen = struct.unpack(endian + "I", first[4:8])[0]
            got = bom
        else:
            blen = struct.unpack(endian + "I", first[4:8])[0]
            got = b""
        if blen < 12 or blen % 4 or blen > _MAX_RECORD + 64:
            if buf:
                yield bytes(preamble + buf), pos
            raise CaptureError(path, f"truncated or corrupt pcapng block at byte {pos}")
        body = got + f.read(blen - 8 - len(got))
        if len(body) < blen - 8:
            if buf:
                yield bytes(preamble + buf), pos
            raise CaptureError(path, f"truncated pcapng block at byte {pos}")
        block = first + body
        pos += blen
        if btype == _PCAPNG_SHB:
            if buf:
                yield bytes(preamble + buf), pos - blen
                buf.clear()
            preamble = bytearray(block)
        elif btype == 1:                                   # interface description: every chunk needs all of them
            if buf:
                yield bytes(preamble + buf), pos - blen
                buf.clear()
            preamble += block
        elif btype in (3, 6):                              # simple / enhanced packet
            buf += block
            if len(buf) >= chunk_bytes:
                yield bytes(preamble + buf), pos
                buf.clear()
    if buf:
        yield bytes(preamble + buf), pos


def capture_chunks(path: str | Path, chunk_bytes: int = CHUNK_BYTES) -> Iterator[tuple[bytes, int]]:
    """Self-contained pcap/pcapng byte strings of at most ~``chunk_bytes`` of whole records each, with the file
    offset reached after each. Raises :class:`CaptureError` at the first damaged record (after the chunks before)."""
    path = Path(path)
    try:
        f = path.open("rb")
    except OSError as exc:
        raise CaptureError(path, f"cannot open: {exc.strerror or exc}") from exc
    with f:
        head = f.read(4)
        if head in _PCAP_MAGICS:
            yield from _pcap_chunks(path, f, head, chunk_bytes)
        elif len(head) == 4 and struct.unpack("<I", head)[0] == _PCAPNG_SHB:
            yield from _pcapng_chunks(path, f, head, chunk_bytes)
        else:
            raise CaptureError(path, "not a pcap or pcapng file (unknown magic number)")


def iter_capture_frames(path: str | Path, *, chunk_bytes: int = CHUNK_BYTES, stats: CaptureStats | None = None,
                        on_bytes: Callable[[int], object] | None = None) -> Iterator[Frame]:
    """Frames of a nexmon pcap/pcapng capture, decoded chunk by chunk (see module docstring).
    ``on_bytes(n)`` is called with the bytes consumed by each chunk (progress bars)."""
    path = Path(path)
    stats = stats if stats is not None else CaptureStats()
    damage: list[CaptureError] = []

    def datagrams() -> Iterator[Datagram]:
        # every chunk's datagrams in one stream, so one assembler sees them all (frames across a chunk boundary);
        # damage ends the stream and is raised after the frames still in assembly are emitted
        done = 0
        with tempfile.TemporaryDirectory(prefix="wiros-verify-") as tmp:
            scratch = Path(tmp) / "chunk.pcap"
            try:
                for data, reached in capture_chunks(path, chunk_bytes):
                    scratch.write_bytes(data)
                    del data
                    records = read_udp(scratch)
                    batches, drops = decode_batch(records)
                    stats.drops.update(drops)
                    if records.skipped:
                        stats.drops["not_nexmon_udp"] += records.skipped
                    del records
                    chunk = sorted((d for batch in batches.values() for d in batch), key=lambda d: d.t)
                    del batches
                    stats.datagrams += len(chunk)
                    yield from chunk
                    del chunk
                    if on_bytes is not None:
                        on_bytes(reached - done)
                    done = reached
            except CaptureError as exc:
                if Path(exc.path) != scratch:
                    damage.append(exc)
                else:                                      # a problem found inside a chunk: name the real file
                    named = CaptureError(path, f"{exc.problem} (in the chunk ending at byte {done})")
                    named.__cause__ = exc
                    damage.append(named)

    for frame in assemble(datagrams(), timeout_s=ASSEMBLY_TIMEOUT_S):
        stats.frames += 1
        yield frame
    if damage:
        raise damage[0]


def iter_recording(path: str | Path, *, stats: CaptureStats | None = None,
                   on_bytes: Callable[[int], object] | None = None, chunk_bytes: int = CHUNK_BYTES) -> Iterator[Frame]:
    """Frames of any supported recording with bounded memory: pcap/pcapng chunked, bags streamed."""
    path = Path(path)
    if not path.exists():
        raise CaptureError(path, "file not found")
    if is_pcap(path):
        yield from iter_capture_frames(path, chunk_bytes=chunk_bytes, stats=stats, on_bytes=on_bytes)
        return
    from wiros.csi import bag

    for frame in bag.read_frames(path):
        if stats is not None:
            stats.frames += 1
        yield frame


def recording_size_bytes(path: str | Path) -> int:
    """Size of a recording on disk (a rosbag2 directory: all its files)."""
    p = Path(path)
    if p.is_dir():
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
    return p.stat().st_size if p.exists() else 0


__all__ = ["CHUNK_BYTES", "capture_chunks", "iter_capture_frames", "iter_recording", "recording_size_bytes"]
