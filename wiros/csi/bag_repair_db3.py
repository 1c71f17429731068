"""Repair of a ``.db3`` (sqlite3) rosbag2 storage file whose writer died (``wiros bag reindex``).

With a hot ``-journal`` (or a ``-wal``), opening the database read-write makes SQLite roll the uncommitted
transaction back (or check the WAL in); what was committed stays. A journal that never reached the disk is removed.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

from wiros.csi.bag import _SQLITE_MAGIC, _SQLITE_SIDE_FILES
from wiros.csi.bag_report import RepairReport
from wiros.csi.errors import CaptureError


def _side_files(path: Path) -> list[Path]:
    return [p for side in _SQLITE_SIDE_FILES if (p := path.with_name(path.name + side)).is_file()
            and p.stat().st_size > 0]


def _sqlite_messages(conn: sqlite3.Connection, path: Path) -> int:
    tables = {row[0] for row in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    if not {"messages", "topics"} <= tables:
        raise CaptureError(path, "not a rosbag2 sqlite3 file (no messages/topics tables)")
    return int(conn.execute("SELECT count(*) FROM messages").fetchone()[0])


def _drop_cold_journal(conn: sqlite3.Connection, path: Path) -> None:
    """Delete a left-over journal that SQLite itself ignores (first byte zero: never synced, so no page of the
    database was overwritten and nothing needs undoing). Done under the write lock, so no live writer owns it."""
    journal = path.with_name(path.name + "-journal")
    try:
        conn.execute("BEGIN IMMEDIATE")
    except sqlite3.OperationalError as exc:
        raise CaptureError(path, f"is locked ({exc}): is the writer still running?") from exc
    try:
        if journal.is_file() and journal.stat().st_size > 0:
            with journal.open("rb") as f:
                first = f.read(1)
            if first != b"\x00":
                raise CaptureError(path, f"{journal.name} is still hot after the rollback")
            journal.unlink()
    finally:
        conn.execute("ROLLBACK")


def repair_db3(path: Path) -> RepairReport:
    """Repair a ``.db3`` left with a journal or WAL in place (see the module docstring); a clean one is only read."""
    with path.open("rb") as f:
        if f.read(len(_SQLITE_MAGIC)) != _SQLITE_MAGIC:
            raise CaptureError(path, "not a sqlite3 file (bad magic)")
    leftovers = _side_files(path)
    size = path.stat().st_size
    journal_hot = False  # SQLite writes the journal magic (first byte non-zero) before it overwrites any page
    for leftover in leftovers:
        with leftover.open("rb") as f:
            journal_hot |= leftover.name.endswith("-journal") and f.read(1) != b"\x00"
    try:
        if not leftovers:
            conn = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
            try:
                return RepairReport(path, "sqlite3", _sqlite_messages(conn, path))
            finally:
                conn.close()
        # the first read of a read-write connection rolls a hot journal back (or recovers the WAL)
        conn = sqlite3.connect(path, timeout=0, isolation_level=None)
        try:
            check = conn.execute("PRAGMA quick_check").fetchone()[0]
            if check != "ok":
                raise CaptureError(path, f"damaged beyond what the journal can undo: quick_check: {check}")
            if any(p.name.endswith("-wal") for p in leftovers):
                conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            messages = _sqlite_messages(conn, path)
            _drop_cold_journal(conn, path)
        finally:
            conn.close()
    except sqlite3.Error as exc:
        raise CaptureError(path, f"sqlite3 cannot repair it: {exc}") from exc
    if left := _side_files(path):
        raise CaptureError(path, f"{left[0].name} is still there after the rollback")
    actions = []
    for leftover in leftovers:
        if leftover.name.endswith("-wal"):
            actions.append(f"checked {leftover.name} into the database")
        elif journal_hot:
            actions.append(f"rolled the uncommitted transaction back ({leftover.name})")
        else:
            actions.append(f"removed {leftover.name} (never synced: the uncommitted rows had not reached the file)")
    truncated = max(0, size - path.stat().st_size)
    return RepairReport(path, "sqlite3", messages, truncated, tuple(actions))


__all__ = ["repair_db3"]
