"""Writing ``.npz`` archives whose big arrays are produced in chunks, never held whole.

:func:`save_npz` writes what ``np.savez(path, **arrays)`` writes -- the same members in the same order, each member
byte for byte the same ``.npy`` (header and data) -- but an entry may be a :class:`StreamedArray`: its shape and dtype
up front and its rows as an iterator of chunks. ``wiros decode --per-datagram`` streams its CSI through this: the
decoded chunk is checksummed and written while it is still in the cache, instead of building a 360 MB array and
copying it again for ``np.savez``.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import numpy as np


@dataclass(frozen=True)
class StreamedArray:
    """An array written chunk by chunk: ``chunks`` yield C-contiguous arrays of ``dtype`` whose rows, concatenated
    along axis 0, make the ``shape`` array (at least one axis; no object dtype). Each chunk is written before the
    next is asked for, so a producer may reuse one buffer."""

    shape: tuple[int, ...]
    dtype: np.dtype
    chunks: Iterable[np.ndarray]


def save_npz(path: str | Path, arrays: Mapping[str, np.ndarray | StreamedArray]) -> Path:
    """Write ``arrays`` to an uncompressed ``.npz`` like ``np.savez(path, **arrays)``, and return the path written
    (as ``np.savez`` does, ``.npz`` is appended to a path that does not end with it). A :class:`StreamedArray`
    whose chunks do not add up to its shape, or do not have its dtype, raises ``ValueError``."""
    name = os.fspath(path)
    if not name.endswith(".npz"):
        name += ".npz"
    with zipfile.ZipFile(name, mode="w", compression=zipfile.ZIP_STORED, allowZip64=True) as archive:
        for key, value in arrays.items():
            # force_zip64 as numpy does (gh-10776): members over 4 GiB stay readable
            with archive.open(key + ".npy", "w", force_zip64=True) as member:
                if isinstance(value, StreamedArray):
                    _write_streamed(member, value, key)
                else:
                    np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=True)
    return Path(name)


def _write_streamed(member: IO[bytes], value: StreamedArray, key: str) -> None:
    dtype = np.dtype(value.dtype)
    if dtype.hasobject or not value.shape:
        raise ValueError(f"{key}: only arrays of plain dtypes with at least one axis can be streamed")
    header = {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False, "shape": tuple(value.shape)}
    try:
        np.lib.format.write_array_header_1_0(member, header)
    except ValueError:  # header over 64 KiB: numpy falls back to version 2.0 the same way
        np.lib.format.write_array_header_2_0(member, header)
    row_shape, rows = tuple(value.shape[1:]), 0
    for chunk in value.chunks:
        if chunk.dtype != dtype or tuple(chunk.shape[1:]) != row_shape or not chunk.flags.c_contiguous:
            raise ValueError(f"{key}: chunk {chunk.dtype} {chunk.shape} does not fit {dtype} {value.shape}")
        rows += chunk.shape[0]
        member.write(chunk.data.cast("B"))
    if rows != value.shape[0]:
        raise ValueError(f"{key}: chunks hold {rows} rows, the shape says {value.shape}")
