"""Repair of an ``.mcap`` rosbag2 storage file whose writer died before the footer (``wiros bag reindex``).

The data section is kept up to the last complete top-level record (a chunk only if it decompresses and its records
parse), then a fresh summary is written: DataEnd, schemas, channels, one chunk index per chunk (with regenerated
message indexes), statistics, footer and end magic. The new file is built beside the original and atomically
replaces it only after rosbags has read every message of it back, so a failed repair never damages the original.
"""

from __future__ import annotations

import os
import struct
import tempfile
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from zlib import crc32

from wiros.csi.bag import _MCAP_MAGIC
from wiros.csi.bag_report import RepairReport, readable_messages
from wiros.csi.errors import CaptureError

# mcap opcodes (https://mcap.dev/spec)
_OP_HEADER, _OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = 0x01, 0x02, 0x03, 0x04, 0x05
_OP_CHUNK, _OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT, _OP_ATTACHMENT_INDEX = 0x06, 0x07, 0x08, 0x09, 0x0A
_OP_STATISTICS, _OP_METADATA, _OP_METADATA_INDEX, _OP_SUMMARY_OFFSET, _OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
# summary-section records found in a data section are dropped: the summary is regenerated
_SUMMARY_OPS = {_OP_MESSAGE_INDEX, _OP_CHUNK_INDEX, _OP_ATTACHMENT_INDEX, _OP_STATISTICS, _OP_METADATA_INDEX,
                _OP_SUMMARY_OFFSET}
_PREFIX = struct.Struct("<BQ")  # opcode, content length
_CHUNK_HEAD = struct.Struct("<QQQII")  # start time, end time, uncompressed size, crc, compression string length
_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_FOOTER_BYTES = _PREFIX.size + 20 + len(_MCAP_MAGIC)
_COPY_BLOCK_BYTES = 1 << 20


class _Damaged(Exception):
    """Internal: a record that does not parse."""


def _decompress(data: bytes, compression: str) -> bytes:
    if compression == "":
        return data
    try:
        if compression == "zstd":
            try:
                from compression import zstd  # type: ignore[import-not-found]  # stdlib from Python 3.14 on
            except ImportError:
                from backports import zstd
            return zstd.decompress(data)
        if compression == "lz4":
            import lz4.frame
            return lz4.frame.decompress(data)
    except Exception as exc:  # each codec raises its own error type on damaged input
        raise _Damaged(f"{compression} decompression failed: {exc}") from exc
    raise _Damaged(f"unsupported chunk compression {compression!r}")


@dataclass
class _Chunk:
    start_ns: int
    end_ns: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    index: dict[int, list[tuple[int, int]]]  # channel id -> [(log time ns, record offset in the chunk)]


@dataclass
class _Scan:
    """The keepable part of an mcap data section."""

    header_end: int
    end: int = 0                 # first byte not kept
    stop: str = ""               # why the scan stopped
    records: list[tuple[int, int, int]] = field(default_factory=list)  # (opcode, offset, whole length) to keep
    chunks: dict[int, _Chunk] = field(default_factory=dict)
    schemas: dict[int, bytes] = field(default_factory=dict)   # id -> whole record
    channels: dict[int, bytes] = field(default_factory=dict)
    per_channel: Counter = field(default_factory=Counter)
    start_ns: int = 2**63 - 1
    end_ns: int = 0
    loose_messages: int = 0      # message records outside chunks
    attachments: int = 0
    metadata: int = 0

    @property
    def messages(self) -> int:
        return sum(self.per_channel.values())

    def add_message(self, channel_id: int, log_time_ns: int) -> None:
        self.per_channel[channel_id] += 1
        self.start_ns = min(self.start_ns, log_time_ns)
        self.end_ns = max(self.end_ns, log_time_ns)


def _record_id(record: bytes) -> int:
    if len(record) < _PREFIX.size + 2:
        raise _Damaged("schema/channel record too short")
    return struct.unpack_from("<H", record, _PREFIX.size)[0]


def _parse_chunk(content: bytes, scan: _Scan) -> _Chunk:
    if len(content) < _CHUNK_HEAD.size:
        raise _Damaged("chunk header too short")
    start_ns, end_ns, usize, crc, clen = _CHUNK_HEAD.unpack_from(content)
    pos = _CHUNK_HEAD.size
    if pos + clen + 8 > len(content):
        raise _Damaged("chunk compression name runs past the record")
    try:
        compression = content[pos:pos + clen].decode("ascii")
    except UnicodeDecodeError as exc:
        raise _Damaged("chunk compression name is not ASCII") from exc
    pos += clen
    (rlen,) = struct.unpack_from("<Q", content, pos)
    pos += 8
    if pos + rlen != len(content):
        raise _Damaged("chunk records do not fill the chunk record")
    raw = _decompress(content[pos:], compression)
    if len(raw) != usize:
        raise _Damaged(f"chunk decompresses to {len(raw)} bytes, header says {usize}")
    if crc and crc32(raw) != crc:
        raise _Damaged("chunk checksum mismatch")
    index: dict[int, list[tuple[int, int]]] = defaultdict(list)
    schemas: dict[int, bytes] = {}
    channels: dict[int, bytes] = {}
    q = 0
    while q < usize:
        if q + _PREFIX.size > usize:
            raise _Damaged("record prefix cut inside the chunk")
        op, n = _PREFIX.unpack_from(raw, q)
        end = q + _PREFIX.size + n
        if op == 0 or end > usize:
            raise _Damaged(f"bad record (opcode {op:#04x}, {n} bytes) inside the chunk")
        if op == _OP_MESSAGE:
            if n < _MESSAGE_HEAD.size:
                raise _Damaged(f"message record of {n} bytes inside the chunk")
            channel_id, _seq, log_time_ns, _pub = _MESSAGE_HEAD.unpack_from(raw, q + _PREFIX.size)
            index[channel_id].append((log_time_ns, q))
        elif op == _OP_SCHEMA:
            schemas[_record_id(raw[q:end])] = raw[q:end]
        elif op == _OP_CHANNEL:
            channels[_record_id(raw[q:end])] = raw[q:end]
        q = end
    # only a chunk that parsed completely contributes
    for channel_id, entries in index.items():
        for log_time_ns, _ in entries:
            scan.add_message(channel_id, log_time_ns)
    scan.schemas.update(schemas)
    scan.channels.update(channels)
    return _Chunk(start_ns, end_ns, compression, len(content) - pos, usize, dict(index))


def _mcap_header_end(path: Path, f, size: int) -> int:
    if f.read(len(_MCAP_MAGIC)) != _MCAP_MAGIC:
        raise CaptureError(path, "not an mcap file (bad magic)")
    prefix = f.read(_PREFIX.size)
    if len(prefix) < _PREFIX.size:
        raise CaptureError(path, "cut inside the mcap header: nothing to recover")
    op, n = _PREFIX.unpack(prefix)
    if op != _OP_HEADER:
        raise CaptureError(path, f"no mcap header record after the magic (opcode {op:#04x})")
    end = len(_MCAP_MAGIC) + _PREFIX.size + n
    if end > size:
        raise CaptureError(path, "cut inside the mcap header: nothing to recover")
    content = f.read(n)
    plen = struct.unpack_from("<I", content)[0] if n >= 4 else n
    if 4 + plen > n or content[4:4 + plen] != b"ros2":  # the profile string comes first
        raise CaptureError(path, "mcap header profile is not 'ros2' (not a rosbag2 recording)")
    return end


def _scan_mcap(path: Path) -> _Scan:
    size = path.stat().st_size
    with path.open("rb") as f:
        scan = _Scan(_mcap_header_end(path, f, size))
        pos = scan.header_end
        while True:
            if pos + _PREFIX.size > size:
                scan.stop = "end of file" if pos == size else "record prefix cut off"
                break
            f.seek(pos)
            op, n = _PREFIX.unpack(f.read(_PREFIX.size))
            end = pos + _PREFIX.size + n
            if op == 0:
                scan.stop = f"invalid opcode 0 at byte {pos}"
                break
            if end > size:
                scan.stop = f"record (opcode {op:#04x}) at byte {pos} cut off"
                break
            if op in (_OP_DATA_END, _OP_FOOTER):
                scan.stop = "end of the data section"
                break
            if op == _OP_CHUNK:
                try:
                    scan.chunks[pos] = _parse_chunk(f.read(n), scan)
                except _Damaged as exc:
                    scan.stop = f"damaged chunk at byte {pos} ({exc})"
                    break
            elif op in (_OP_SCHEMA, _OP_CHANNEL):
                f.seek(pos)
                record = f.read(end - pos)
                try:
                    (scan.schemas if op == _OP_SCHEMA else scan.channels)[_record_id(record)] = record
                except _Damaged as exc:
                    scan.stop = f"damaged record at byte {pos} ({exc})"
                    break
            elif op == _OP_MESSAGE:
                if n < _MESSAGE_HEAD.size:
                    scan.stop = f"damaged message record at byte {pos}"
                    break
                channel_id, _seq, log_time_ns, _pub = _MESSAGE_HEAD.unpack(f.read(_MESSAGE_HEAD.size))
                scan.add_message(channel_id, log_time_ns)
                scan.loose_messages += 1
            scan.attachments += op == _OP_ATTACHMENT
            scan.metadata += op == _OP_METADATA
            if op not in _SUMMARY_OPS:
                scan.records.append((op, pos, end - pos))
            pos = end
        scan.end = pos
    return scan


def _record(op: int, content: bytes) -> bytes:
    return _PREFIX.pack(op, len(content)) + content


def _string(text: str) -> bytes:
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _copy_range(src, dst, offset: int, length: int) -> None:
    src.seek(offset)
    while length > 0:
        block = src.read(min(length, _COPY_BLOCK_BYTES))
        if not block:
            raise OSError("source file shrank while copying")
        dst.write(block)
        length -= len(block)


def _write_mcap(src_path: Path, scan: _Scan, out) -> None:
    """The kept data section of ``src_path`` plus a regenerated summary, into the open file ``out``."""
    chunk_indexes: list[bytes] = []
    with src_path.open("rb") as src:
        _copy_range(src, out, 0, scan.header_end)
        for op, offset, length in scan.records:
            chunk_start = out.tell()
            _copy_range(src, out, offset, length)
            if op != _OP_CHUNK:
                continue
            chunk = scan.chunks[offset]
            index_start = out.tell()
            index_offsets: list[tuple[int, int]] = []
            for channel_id, entries in chunk.index.items():
                index_offsets.append((channel_id, out.tell()))
                body = b"".join(struct.pack("<QQ", t, o) for t, o in entries)
                out.write(_record(_OP_MESSAGE_INDEX, struct.pack("<HI", channel_id, len(body)) + body))
            offsets = b"".join(struct.pack("<HQ", c, o) for c, o in index_offsets)
            chunk_indexes.append(_record(_OP_CHUNK_INDEX, b"".join([
                struct.pack("<QQQQ", chunk.start_ns, chunk.end_ns, chunk_start, length),
                struct.pack("<I", len(offsets)), offsets, struct.pack("<Q", out.tell() - index_start),
                _string(chunk.compression), struct.pack("<QQ", chunk.compressed_size, chunk.uncompressed_size)])))
    out.write(_record(_OP_DATA_END, struct.pack("<I", 0)))
    summary_start = 0
    # rosbags reads messages outside chunks only from an unindexed file (summary_start 0: it scans the data section)
    if not scan.loose_messages:
        summary_start = out.tell()
        for record in (*scan.schemas.values(), *scan.channels.values(), *chunk_indexes):
            out.write(record)
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(scan.per_channel.items()))
        start_ns, end_ns = (scan.start_ns, scan.end_ns) if scan.messages else (0, 0)
        out.write(_record(_OP_STATISTICS, struct.pack(
            "<QHIIIIQQI", scan.messages, len(scan.schemas), len(scan.channels), scan.attachments, scan.metadata,
            len(scan.chunks), start_ns, end_ns, len(counts)) + counts))
    out.write(_record(_OP_FOOTER, struct.pack("<QQI", summary_start, 0, 0)))
    out.write(_MCAP_MAGIC)


def _has_footer(path: Path, header_end: int) -> bool:
    size = path.stat().st_size
    if size < header_end + _FOOTER_BYTES:
        return False
    with path.open("rb") as f:
        f.seek(size - _FOOTER_BYTES)
        tail = f.read()
    return tail.endswith(_MCAP_MAGIC) and _PREFIX.unpack_from(tail) == (_OP_FOOTER, 20)


def repair_mcap(path: Path) -> RepairReport:
    """Repair a cut-off ``.mcap`` in place (see the module docstring); an intact one is only read back."""
    with path.open("rb") as f:
        header_end = _mcap_header_end(path, f, path.stat().st_size)
    if _has_footer(path, header_end):
        try:
            return RepairReport(path, "mcap", readable_messages(path))
        except CaptureError as exc:
            raise CaptureError(path, f"has an mcap footer but is damaged ({exc.problem}); reindex repairs only "
                                     "recordings cut off at the end") from exc
    size = path.stat().st_size
    scan = _scan_mcap(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.reindex-", suffix=".mcap", dir=path.parent)
    tmp = Path(tmp_name)
    try:
        with os.fdopen(fd, "wb") as out:
            _write_mcap(path, scan, out)
            out.flush()
            os.fsync(out.fileno())
        readable = readable_messages(tmp)
        if readable != scan.messages:
            raise CaptureError(path, f"repair check failed: {scan.messages} messages kept, {readable} read back")
        os.chmod(tmp, path.stat().st_mode & 0o7777)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    truncated = size - scan.end
    cut = f"cut {truncated} bytes after the last complete record ({scan.stop})" if truncated else "nothing cut"
    return RepairReport(path, "mcap", scan.messages, truncated,
                        (f"{cut}, {len(scan.chunks)} chunks kept", "wrote a fresh summary and footer"))


__all__ = ["repair_mcap"]
