"""Recover the written part of a rosbag2 recording whose writer died (in the spirit of ``ros2 bag reindex``).

What a killed :func:`wiros.csi.bag.write_frames` (or any rosbag2 writer) leaves, and what :func:`reindex` does:

- ``.mcap`` without its footer (:mod:`wiros.csi.bag_repair_mcap`): the data section is kept up to the last complete
  top-level record (a chunk only if it decompresses and its records parse), then a fresh summary is written:
  DataEnd, schemas, channels, one chunk index per chunk (with regenerated message indexes), statistics, footer and
  end magic. The new file is built beside the original and atomically replaces it only after rosbags has read every
  message of it back, so a failed repair never damages the original.
- ``.db3`` with a hot ``-journal`` (or a ``-wal``; :mod:`wiros.csi.bag_repair_db3`): opening it read-write makes
  SQLite roll the uncommitted transaction back (or check the WAL in); what was committed stays.
- a rosbag2 directory without ``metadata.yaml``: its one storage file is repaired as above, then ``metadata.yaml``
  is written from what the storage file holds.

A recording that was closed properly is left untouched. Anything else raises :class:`CaptureError` naming the file.
Run it only once the writer is gone: a recording still being written looks exactly like a cut-off one. This module
is the front end (files, directories, ``metadata.yaml``); the report type is :class:`wiros.csi.bag_report.RepairReport`.
"""

from __future__ import annotations

import os
from pathlib import Path

import yaml
from rosbags.interfaces import ConnectionExtRosbag2
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.metadata import dump_qos_v9

from wiros.csi.bag import _SUFFIX_STORAGE, interruption, storage_files
from wiros.csi.bag_repair_db3 import repair_db3
from wiros.csi.bag_repair_mcap import repair_mcap
from wiros.csi.bag_report import RepairReport, readable_messages
from wiros.csi.errors import CaptureError


def _repair_file(path: Path) -> RepairReport:
    storage = _SUFFIX_STORAGE.get(path.suffix)
    if storage == "mcap":
        return repair_mcap(path)
    if storage == "sqlite3":
        return repair_db3(path)
    raise CaptureError(path, "not a rosbag2 storage file (reindex handles .mcap, .db3 and rosbag2 directories)")


def _metadata(storage_file: Path, storage: str) -> dict:
    """rosbag2 metadata.yaml contents (version 9) describing ``storage_file``."""
    try:
        with Reader(storage_file) as reader:
            connections = list(reader.connections)  # the reader clears its list on close
            count = reader.message_count
            start_ns = reader.start_time if count else 0
            duration_ns = max(0, reader.end_time - 1 - start_ns) if count else 0
    except Exception as exc:  # rosbags, sqlite and codec errors have no common base
        raise CaptureError(storage_file, f"does not read back: {type(exc).__name__}: {exc}") from exc
    topics = []
    for conn in connections:
        ext = conn.ext
        if not isinstance(ext, ConnectionExtRosbag2):
            raise CaptureError(storage_file, f"topic {conn.topic} has no rosbag2 serialization info")
        topics.append({"topic_metadata": {"name": conn.topic, "type": conn.msgtype,
                                          "serialization_format": ext.serialization_format,
                                          "offered_qos_profiles": dump_qos_v9(ext.offered_qos_profiles),
                                          "type_description_hash": conn.digest},
                       "message_count": conn.msgcount})

    def span() -> dict:  # fresh dicts each time, so the YAML has no anchors
        return {"duration": {"nanoseconds": duration_ns}, "starting_time": {"nanoseconds_since_epoch": start_ns}}
    return {"rosbag2_bagfile_information": {
        "version": 9, "storage_identifier": storage, "relative_file_paths": [storage_file.name], **span(),
        "message_count": count, "topics_with_message_count": topics, "compression_format": "",
        "compression_mode": "", "files": [{"path": storage_file.name, **span(), "message_count": count}],
        "custom_data": None, "ros_distro": "wiros-reindex"}}


def _repair_directory(path: Path) -> RepairReport:
    found = storage_files(path)
    metadata = path / "metadata.yaml"
    if metadata.is_file() and all(interruption(p) is None for p in found):
        return RepairReport(path, _SUFFIX_STORAGE[found[0].suffix] if found else "rosbag2",
                            readable_messages(path))
    if len(found) != 1:
        listing = ", ".join(sorted(p.name for p in path.iterdir())) or "nothing"
        raise CaptureError(path, f"reindex needs exactly one .mcap or .db3 storage file in the directory; found: "
                                 f"{listing}")
    storage_file = found[0]
    inner = _repair_file(storage_file)
    storage = inner.storage
    tmp = metadata.with_name(".metadata.yaml.reindex")
    tmp.write_text(yaml.safe_dump(_metadata(storage_file, storage), sort_keys=False), encoding="utf-8")
    os.replace(tmp, metadata)
    readable = readable_messages(path)
    if readable != inner.messages:
        raise CaptureError(path, f"repair check failed: {inner.messages} messages in {storage_file.name}, "
                                 f"{readable} through metadata.yaml")
    actions = tuple(f"{storage_file.name}: {a}" for a in inner.actions) + ("wrote metadata.yaml",)
    return RepairReport(path, storage, readable, inner.bytes_truncated, actions)


def reindex(path: str | Path) -> RepairReport:
    """Make a rosbag2 recording cut off mid-write readable again, keeping everything that was written durably.

    ``path``: a ``.mcap`` or ``.db3`` storage file, a rosbag2 directory, or its ``metadata.yaml``. An intact recording
    is left untouched (``report.changed`` is False). Raises :class:`CaptureError` naming the file when it is not a
    rosbag2 recording or cannot be repaired; the original is then unchanged.
    """
    path = Path(path)
    if path.name == "metadata.yaml" and path.is_file():
        path = path.parent
    if not path.exists():
        raise CaptureError(path, "no such file or directory")
    try:
        return _repair_directory(path) if path.is_dir() else _repair_file(path)
    except OSError as exc:
        raise CaptureError(path, f"cannot repair: {exc.strerror or exc}") from exc


__all__ = ["reindex"]
