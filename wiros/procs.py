"""Process trees from /proc (Linux): used by the supervisor and the virtual router's sshd to leave no orphans."""

from __future__ import annotations

import os


def process_table() -> dict[int, tuple[int, int]]:
    """pid -> (ppid, start time in clock ticks) of every process."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                stat = fh.read()
        except OSError:
            continue
        rest = stat[stat.rindex(")") + 2:].split()
        out[int(entry)] = (int(rest[1]), int(rest[19]))
    return out


def descendants(pid: int, table: dict[int, tuple[int, int]] | None = None) -> set[tuple[int, int]]:
    """(pid, start time) of every process below ``pid``; the start time tells a reused pid apart."""
    table = process_table() if table is None else table
    children: dict[int, list[int]] = {}
    for p, (ppid, _) in table.items():
        children.setdefault(ppid, []).append(p)
    out, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.add((c, table[c][1]))
            todo.append(c)
    return out


def descendant_pids(pid: int) -> list[int]:
    """Process ids below ``pid`` (children first-level and deeper)."""
    return [p for p, _ in descendants(pid)]
