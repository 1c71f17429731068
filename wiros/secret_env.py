"""Take a secret out of this process's environment, including the copy the kernel shows in ``/proc/<pid>/environ``.

``os.environ.pop`` alone is not enough on Linux: ``/proc/<pid>/environ`` (and so ``ps e``) reads the environment block
the process was started with, which stays in memory unchanged. :func:`take_env_secret` reads the value, removes the
variable from ``os.environ`` (so child processes do not inherit it) and overwrites the value in that original block.
"""

from __future__ import annotations

import ctypes
import os


def _environ_block() -> tuple[int, int] | None:
    """(start, end) addresses of this process's initial environment block, from /proc/self/stat (fields 50, 51)."""
    try:
        stat = open("/proc/self/stat", "rb").read()
    except OSError:
        return None
    fields = stat[stat.rindex(b")") + 2:].split()     # after "pid (comm) ": field 3 onwards
    try:
        return int(fields[50 - 3]), int(fields[51 - 3])
    except (IndexError, ValueError):
        return None


def take_env_secret(name: str) -> str | None:
    """The value of environment variable ``name`` (None when unset), which is then gone from this process: removed
    from ``os.environ`` and overwritten with ``*`` in ``/proc/self/environ``. Best effort for the second part (no-op
    where /proc is missing)."""
    value = os.environ.pop(name, None)
    if value is None:
        return None
    block = _environ_block()
    if block is not None:
        start, end = block
        try:
            with open("/proc/self/environ", "rb") as f:
                data = f.read()
        except OSError:
            data = b""
        key = name.encode() + b"="
        offset = 0
        while True:
            i = data.find(key, offset)
            if i < 0:
                break
            if i == 0 or data[i - 1] == 0:               # a whole entry, not the tail of another one
                j = data.find(b"\0", i)
                j = len(data) if j < 0 else j
                first = i + len(key)
                if start + j <= end:
                    ctypes.memset(start + first, ord("*"), j - first)
            offset = i + len(key)
    return value


__all__ = ["take_env_secret"]
