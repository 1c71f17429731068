"""Recordings of ``rf_msgs/Wifi``: rosbag2 (mcap, sqlite3) writing and reading, ROS 1 ``.bag`` reading.

Uses :mod:`rosbags` only, no ROS runtime. The rf_msgs types are registered from the package's own ``.msg`` files
(:func:`wiros.csi.wifi_msg.rf_msgs_definitions`); when a bag embeds its message definitions those are used to
decode it.

Paths: a ``.mcap`` or ``.db3`` path is a single storage file; any other path is a rosbag2 directory
(``metadata.yaml`` plus one storage file). ``.bag`` files are ROS 1 bags.

Recordings survive ``kill -9`` of the writer up to the last flush (:func:`write_frames` ``flush_interval_s``). Such a
cut-off recording is refused by :func:`read_frames` with a :class:`CaptureError` that says to run
``wiros bag reindex`` (:func:`wiros.csi.bag_repair.reindex`).
"""

from __future__ import annotations

import math
import os
import shutil
import sqlite3
import tempfile
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from wiros.csi.errors import CaptureError, CsiError, ParameterError
from wiros.csi.frames import Frame
from wiros.csi.wifi_msg import WIFI_TYPE, WifiMessageError, frame_from_wifi_fields, frame_to_wifi_fields, \
    rf_msgs_definitions

Storage = Literal["mcap", "sqlite3"]
_SUFFIX_STORAGE = {".mcap": "mcap", ".db3": "sqlite3"}
_PLUGINS = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
_ROS1_MAGIC = b"#ROSBAG V2.0\n"
_MCAP_MAGIC = b"\x89MCAP0\r\n"
_SQLITE_MAGIC = b"SQLite format 3\x00"
# (suffix, magic, reader, description) of single-file recordings
_FILE_KINDS = ((".bag", _ROS1_MAGIC, "ros1", "a ROS 1 bag"), (".mcap", _MCAP_MAGIC, "ros2", "an mcap file"),
               (".db3", _SQLITE_MAGIC, "ros2", "a sqlite3 rosbag2 file"))
_WIFI_TYPES = {WIFI_TYPE, "rf_msgs/Wifi"}
_STORAGE_SUFFIXES = (".mcap", ".db3")
_SQLITE_SIDE_FILES = ("-journal", "-wal")  # non-empty after a writer died mid-transaction


class RecorderInternalsError(CsiError):
    """The installed rosbags lacks the writer internals the periodic flush relies on (pinned rosbags 0.11.9)."""


def _register_rf_msgs(store: Typestore) -> Typestore:
    types: dict[str, Any] = {}
    for name, text in rf_msgs_definitions().items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


@lru_cache(maxsize=None)
def wifi_typestore(ros1: bool = False) -> Typestore:
    """A rosbags typestore (ROS 2 Jazzy, or ROS 1 Noetic when ``ros1``) with every rf_msgs message registered."""
    return _register_rf_msgs(get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_JAZZY))


def wifi_message(fields: dict[str, Any], store: Typestore) -> Any:
    """Build a rosbags ``rf_msgs/msg/Wifi`` object from :func:`frame_to_wifi_fields` output."""
    types = store.types
    hdr = fields["header"]
    stamp = types["builtin_interfaces/msg/Time"](sec=hdr["stamp"]["sec"], nanosec=hdr["stamp"]["nanosec"])
    header_type = types["std_msgs/msg/Header"]
    # rosbags message classes are dataclasses, typed only as MsgType
    if "seq" in header_type.__dataclass_fields__:  # type: ignore[attr-defined]  # ROS 1 header
        header = header_type(seq=0, stamp=stamp, frame_id=hdr["frame_id"])
    else:
        header = header_type(stamp=stamp, frame_id=hdr["frame_id"])
    rest = {k: v for k, v in fields.items() if k != "header"}
    return types[WIFI_TYPE](header=header, **rest)


def _storage_for(path: Path, storage: str | None) -> tuple[str, bool]:
    """(storage name, single-file?) for an output path."""
    implied = _SUFFIX_STORAGE.get(path.suffix)
    if storage is not None and storage not in _PLUGINS:
        raise ParameterError(f"storage {storage!r} not one of {sorted(_PLUGINS)}")
    if implied and storage and storage != implied:
        raise ParameterError(f"{path}: suffix {path.suffix!r} implies storage {implied!r}, not {storage!r}")
    return (storage or implied or "mcap"), implied is not None


def storage_files(directory: Path) -> list[Path]:
    """The storage files (``*.mcap``, ``*.db3``) of a rosbag2 directory, sorted; hidden (temporary) files skipped."""
    return sorted(p for p in directory.iterdir()
                  if p.suffix in _STORAGE_SUFFIXES and not p.name.startswith(".") and p.is_file())


class _StorageInternals:
    """The one place that reaches into rosbags writer internals; rosbags has no public flush.

    Written against rosbags 0.11.9 (pinned in requirements.txt): ``Writer.storage``; ``McapWriter.path/bio/chunk/
    close_chunk``; ``Sqlite3Writer.path/conn/cursor``. They are checked on construction, before the first message, so
    a rosbags that moved them fails loudly with :class:`RecorderInternalsError` instead of silently never flushing.
    """

    def __init__(self, writer: Writer) -> None:
        storage = getattr(writer, "storage", None)
        needed: tuple[str, ...]
        if isinstance(storage, McapWriter):
            needed = ("path", "bio", "chunk", "close_chunk")
            ok = hasattr(getattr(storage, "chunk", None), "msgs") and hasattr(getattr(storage, "bio", None), "fileno")
        elif isinstance(storage, Sqlite3Writer):
            needed = ("path", "conn", "cursor")
            ok = isinstance(getattr(storage, "conn", None), sqlite3.Connection)
        else:
            raise RecorderInternalsError(f"rosbags Writer.storage is {type(storage).__name__}, not a known storage "
                                         "writer (expected rosbags 0.11.9)")
        if not ok or not all(hasattr(storage, name) for name in needed):
            raise RecorderInternalsError(f"rosbags {type(storage).__name__} lacks {'/'.join(needed)} "
                                         "(expected rosbags 0.11.9)")
        self.storage: McapWriter | Sqlite3Writer = storage

    def flush(self) -> None:
        """Make everything written so far durable: mcap closes the pending chunk and fsyncs; sqlite3 commits."""
        storage = self.storage
        if isinstance(storage, McapWriter):
            if storage.chunk.msgs:  # an empty chunk would only add records
                storage.close_chunk()
            storage.bio.flush()
            os.fsync(storage.bio.fileno())
        else:
            storage.conn.commit()

    def move_to(self, target: Path) -> None:
        """Move the just-created storage file (header/schema only) to ``target`` and keep writing it there."""
        storage = self.storage
        if isinstance(storage, McapWriter):
            os.replace(storage.path, target)  # the open file descriptor follows the rename
        else:
            # SQLite names its journal after the path it opened, so reconnect at the new one (the schema is committed)
            storage.conn.close()
            os.replace(storage.path, target)
            storage.conn = sqlite3.connect(target)
            storage.cursor = storage.conn.cursor()
        storage.path = target


def write_frames(path: str | Path, frames: Iterable[Frame], topic: str = "/csi", storage: Storage | None = None,
                 overwrite: bool = False, flush_interval_s: float = 1.0) -> int:
    """Record frames as ``rf_msgs/msg/Wifi`` on ``topic``; returns the number of messages written.

    ``path`` ending in ``.mcap``/``.db3`` gives a single storage file (``storage`` defaults from the suffix), any
    other path a rosbag2 directory (``storage`` defaults to mcap). Each message's log time is the frame's time.
    An existing output raises :class:`CaptureError` unless ``overwrite``.

    Durability: every ``flush_interval_s`` of wall time (checked after each message) everything written so far is
    made durable, so a writer killed mid-recording loses at most the messages of the last interval; the cut-off
    recording reads back after :func:`wiros.csi.bag_repair.reindex`. If ``frames`` raises, the written part is
    flushed, the recording is left unfinished like a killed one, and the exception propagates.
    """
    path = Path(path)
    if (isinstance(flush_interval_s, bool) or not isinstance(flush_interval_s, (int, float))
            or not math.isfinite(flush_interval_s) or flush_interval_s <= 0):
        raise ParameterError(f"flush_interval_s must be a finite number > 0, got {flush_interval_s!r}")
    storage_name, single = _storage_for(path, storage)
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise CaptureError(path, "exists already, not overwriting")
        shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
    store = wifi_typestore()
    path.parent.mkdir(parents=True, exist_ok=True)
    # rosbags always writes a directory; for a single file its storage file is moved to the target path.
    work = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent)) / "bag" if single else path
    count = 0
    try:
        with Writer(work, version=9, storage_plugin=_PLUGINS[storage_name]) as writer:
            internals = _StorageInternals(writer)
            if single:  # grow the file at its final path, so a kill leaves the written part (and no temp dir)
                internals.move_to(path)
                shutil.rmtree(work.parent)
            conn = writer.add_connection(topic, WIFI_TYPE, typestore=store)
            next_flush_s = time.monotonic() + flush_interval_s
            try:
                for frame in frames:
                    msg = wifi_message(frame_to_wifi_fields(frame), store)
                    writer.write(conn, int(round(frame.t * 1e9)), store.serialize_cdr(msg, WIFI_TYPE))
                    count += 1
                    if time.monotonic() >= next_flush_s:
                        internals.flush()
                        next_flush_s = time.monotonic() + flush_interval_s
            except BaseException:
                try:
                    internals.flush()
                except Exception:  # the original error matters more than a failed last flush
                    pass
                raise
            if single:
                work.mkdir(parents=True)  # Writer.close writes metadata.yaml there; only the storage file is kept
    finally:
        if single:
            shutil.rmtree(work.parent, ignore_errors=True)
    return count


def interruption(storage_file: Path) -> str | None:
    """Why ``storage_file`` (``.mcap``/``.db3``) looks like a recording whose writer died, or None.

    mcap: no end magic (the footer is written at close). sqlite3: a non-empty ``-journal``/``-wal`` beside it (an
    uncommitted transaction; rosbags reads the file as immutable and would ignore it).
    """
    if storage_file.suffix == ".mcap":
        try:
            with storage_file.open("rb") as f:
                size = f.seek(0, os.SEEK_END)
                f.seek(max(0, size - len(_MCAP_MAGIC)))
                tail = f.read()
        except OSError as exc:
            raise CaptureError(storage_file, f"cannot open: {exc.strerror or exc}") from exc
        if size < 2 * len(_MCAP_MAGIC) or tail != _MCAP_MAGIC:
            return "no mcap footer"
    elif storage_file.suffix == ".db3":
        for side in _SQLITE_SIDE_FILES:
            extra = storage_file.with_name(storage_file.name + side)
            if extra.is_file() and extra.stat().st_size > 0:
                return f"uncommitted sqlite3 transaction ({extra.name} left beside it)"
    return None


def _interrupted_error(path: Path, why: str) -> CaptureError:
    return CaptureError(path, f"{why}: the recording was interrupted (writer killed?); "
                              f"run `wiros bag reindex {path}` to recover the written part")


def _bag_kind(path: Path) -> tuple[str, Path]:
    """('ros1' | 'ros2', path to open) after checking the file exists, looks like a bag and was closed properly."""
    if path.is_dir():
        found = storage_files(path)
        if not (path / "metadata.yaml").is_file():
            if len(found) == 1:  # what a rosbag2 writer leaves until it closes
                raise _interrupted_error(path, f"no metadata.yaml beside {found[0].name}")
            held = f"; it holds {len(found)} storage files, open them one by one" if found else ""
            raise CaptureError(path, f"directory is not a rosbag2 recording (no metadata.yaml){held}")
        for storage_file in found:
            if (why := interruption(storage_file)) is not None:
                raise _interrupted_error(path, f"{storage_file.name}: {why}")
        return "ros2", path
    if not path.is_file():
        raise CaptureError(path, "no such file or directory")
    if path.name == "metadata.yaml":
        return _bag_kind(path.parent)
    try:
        with path.open("rb") as f:
            head = f.read(16)
    except OSError as exc:
        raise CaptureError(path, f"cannot open: {exc.strerror or exc}") from exc
    for suffix, magic, kind, what in _FILE_KINDS:
        if path.suffix == suffix or head.startswith(magic):
            if not head.startswith(magic):
                raise CaptureError(path, f"not {what} (bad magic)")
            if path.suffix != suffix:
                raise CaptureError(path, f"{what} without the {suffix} suffix; rename it to *{suffix}")
            if (why := interruption(path)) is not None:
                raise _interrupted_error(path, why)
            return kind, path
    raise CaptureError(path, "not a recording (expected a rosbag2 directory, .mcap, .db3 or ROS 1 .bag)")


def _iter_wifi(path: Path, topic: str | None) -> Iterator[Any]:
    kind, target = _bag_kind(path)
    try:
        with AnyReader([target], default_typestore=wifi_typestore(kind == "ros1")) as reader:
            wifi = [c for c in reader.connections if c.msgtype in _WIFI_TYPES]
            if topic is not None:
                conns = [c for c in wifi if c.topic == topic]
                if not conns:
                    topics = sorted({f"{c.topic} ({c.msgtype})" for c in reader.connections})
                    raise CaptureError(path, f"no rf_msgs/Wifi topic {topic!r}; topics: {', '.join(topics) or 'none'}")
            else:
                conns = wifi
            if not conns:
                return
            for conn, _t, raw in reader.messages(connections=conns):
                yield reader.deserialize(raw, conn.msgtype)
    except CaptureError:
        raise
    except Exception as exc:  # rosbags, sqlite/apsw, mcap and cdr errors on damaged files have no common base
        raise CaptureError(path, f"corrupt or truncated recording: {type(exc).__name__}: {exc}") from exc


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a recording."""

    topic: str
    msgtype: str
    messages: int


@dataclass(frozen=True)
class BagInfo:
    """What a recording holds. ``start_ns``/``end_ns`` are the first and last message log times (None if empty)."""

    path: Path
    kind: str  # "ros1" or "ros2"
    topics: tuple[TopicInfo, ...]
    messages: int
    start_ns: int | None
    end_ns: int | None

    @property
    def duration_s(self) -> float:
        return 0.0 if self.start_ns is None or self.end_ns is None else (self.end_ns - self.start_ns) / 1e9


def bag_info(path: str | Path) -> BagInfo:
    """Topics, message counts and time span of a recording (any path :func:`read_frames` accepts)."""
    path = Path(path)
    kind, target = _bag_kind(path)
    try:
        with AnyReader([target], default_typestore=wifi_typestore(kind == "ros1")) as reader:
            counts: dict[tuple[str, str], int] = {}
            for c in reader.connections:
                counts[(c.topic, c.msgtype)] = counts.get((c.topic, c.msgtype), 0) + c.msgcount
            messages = reader.message_count
            span = (reader.start_time, reader.end_time - 1) if messages else (None, None)  # end_time is exclusive
    except Exception as exc:  # rosbags, sqlite/apsw and mcap errors on damaged files have no common base
        raise CaptureError(path, f"corrupt or truncated recording: {type(exc).__name__}: {exc}") from exc
    topics = tuple(TopicInfo(topic, msgtype, n) for (topic, msgtype), n in sorted(counts.items()))
    return BagInfo(path, kind, topics, messages, *span)


def read_frames(path: str | Path, topic: str | None = None) -> Iterator[Frame]:
    """Frames from the ``rf_msgs/Wifi`` messages of a recording, in time order.

    ``path``: rosbag2 directory, its ``metadata.yaml``, a single ``.mcap``/``.db3`` file, or a ROS 1 ``.bag``.
    ``topic=None`` reads every Wifi topic. Damaged files and inconsistent messages raise :class:`CaptureError`.
    """
    path = Path(path)
    for msg in _iter_wifi(path, topic):
        try:
            yield frame_from_wifi_fields(msg)
        except WifiMessageError as exc:
            raise CaptureError(path, f"bad Wifi message: {exc}") from exc


__all__ = ["BagInfo", "RecorderInternalsError", "TopicInfo", "bag_info", "interruption", "read_frames",
           "storage_files", "wifi_message", "wifi_typestore", "write_frames"]
