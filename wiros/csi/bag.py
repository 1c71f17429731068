"""Recordings of ``rf_msgs/Wifi``: rosbag2 (mcap, sqlite3) writing and reading, ROS 1 ``.bag`` reading.

Uses :mod:`rosbags` only, no ROS runtime. The rf_msgs types are registered from the package's own ``.msg`` files
(:func:`wiros.csi.wifi_msg.rf_msgs_definitions`); when a bag embeds its message definitions those are used to
decode it.

Paths: a ``.mcap`` or ``.db3`` path is a single storage file; any other path is a rosbag2 directory
(``metadata.yaml`` plus one storage file). ``.bag`` files are ROS 1 bags.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterable, Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any, Literal

from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from wiros.csi.errors import CaptureError, ParameterError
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
    if "seq" in header_type.__dataclass_fields__:  # ROS 1 header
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


def write_frames(path: str | Path, frames: Iterable[Frame], topic: str = "/csi", storage: Storage | None = None,
                 overwrite: bool = False) -> int:
    """Record frames as ``rf_msgs/msg/Wifi`` on ``topic``; returns the number of messages written.

    ``path`` ending in ``.mcap``/``.db3`` gives a single storage file (``storage`` defaults from the suffix), any
    other path a rosbag2 directory (``storage`` defaults to mcap). Each message's log time is the frame's time.
    An existing output raises :class:`CaptureError` unless ``overwrite``.
    """
    path = Path(path)
    storage_name, single = _storage_for(path, storage)
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise CaptureError(path, "exists already, not overwriting")
        shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()
    store = wifi_typestore()
    path.parent.mkdir(parents=True, exist_ok=True)
    # rosbags always writes a directory; for a single file, write beside the target and move the storage file.
    work = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent)) / "bag" if single else path
    count = 0
    try:
        with Writer(work, version=9, storage_plugin=_PLUGINS[storage_name]) as writer:
            conn = writer.add_connection(topic, WIFI_TYPE, typestore=store)
            for frame in frames:
                msg = wifi_message(frame_to_wifi_fields(frame), store)
                writer.write(conn, int(round(frame.t * 1e9)), store.serialize_cdr(msg, WIFI_TYPE))
                count += 1
        if single:
            data = [p for p in work.iterdir() if p.name != "metadata.yaml"]
            if len(data) != 1:
                raise CaptureError(path, f"expected one storage file from the writer, got {len(data)}")
            data[0].replace(path)
    finally:
        if single:
            shutil.rmtree(work.parent, ignore_errors=True)
    return count


def _bag_kind(path: Path) -> tuple[str, Path]:
    """('ros1' | 'ros2', path to open) after checking the file exists and looks like a bag."""
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise CaptureError(path, "directory is not a rosbag2 recording (no metadata.yaml)")
        return "ros2", path
    if not path.is_file():
        raise CaptureError(path, "no such file or directory")
    if path.name == "metadata.yaml":
        return "ros2", path.parent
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


__all__ = ["read_frames", "wifi_message", "wifi_typestore", "write_frames"]
