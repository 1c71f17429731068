"""Drain a UDP socket into preallocated slots: one ``recvmsg_into`` per datagram and no per-datagram objects
beyond what the call returns; the kernel receive stamps (``SO_TIMESTAMPNS``) are converted for the whole drain
at once.

:class:`ReceiveSlots` owns the buffer; :meth:`ReceiveSlots.drain` returns a :class:`Received`, which is also a
records object for :func:`wiros.csi.nexmon_batch.validate_batch` (``t``, ``src``, ``length``, ``rows``). A slot
holds ``MAX_PAYLOAD_BYTES + 1`` bytes, so a datagram longer than any valid payload fills it and still counts as
oversized, exactly as when it was read whole.
"""

from __future__ import annotations

import errno
import socket
import struct
import time
from typing import Callable

import numpy as np

from wiros.csi.nexmon import MAX_PAYLOAD_BYTES

SLOT_BYTES = MAX_PAYLOAD_BYTES + 1
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
TIMESPEC = struct.Struct("@qq")
_ANC_BYTES = socket.CMSG_SPACE(TIMESPEC.size)
_QUIET_ERRNOS = (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR,
                 errno.ECONNREFUSED)  # ECONNREFUSED: an ICMP error queued on the socket, not a datagram


class Received:
    """Datagrams ``0..n-1`` of one drain: payload i is ``buffer[slot[i], :length[i]]``, received at ``t[i]`` (s, after
    the source's stamp mapping) from ``src[i]`` (dotted IPv4). Valid until the next drain of the same slots."""

    def __init__(self, buffer: np.ndarray, slot: np.ndarray, length: np.ndarray, t: np.ndarray,
                 src: list[str]) -> None:
        self.buffer, self.slot, self.length, self.t, self.src = buffer, slot, length, t, src

    def __len__(self) -> int:
        return int(self.length.shape[0])

    def payload(self, i: int) -> bytes:
        """Datagram ``i`` as bytes (a copy)."""
        return self.buffer[self.slot[i], :self.length[i]].tobytes()

    def rows(self, index: np.ndarray, width: int, skip: int = 0) -> np.ndarray:
        """Bytes ``skip:skip + width`` of datagrams ``index``, (len(index), width) uint8 (a contiguous copy)."""
        return self.buffer[self.slot[index], skip:skip + width]

    def select(self, index: np.ndarray) -> "Received":
        """Datagrams ``index`` of this drain (same buffer)."""
        return Received(self.buffer, self.slot[index], self.length[index], self.t[index],
                        [self.src[i] for i in index.tolist()])


class ReceiveSlots:
    """``n_slots`` receive slots for :meth:`drain` (one buffer of ``n_slots * SLOT_BYTES`` bytes)."""

    def __init__(self, n_slots: int) -> None:
        self.buffer = np.zeros((max(0, int(n_slots)), SLOT_BYTES), dtype=np.uint8)
        view = self.buffer.reshape(-1).data                # one flat byte view of the slots
        self._targets = [[view[i * SLOT_BYTES:(i + 1) * SLOT_BYTES]] for i in range(self.buffer.shape[0])]

    def drain(self, sock: socket.socket, stamp: Callable[[float], float] | None = None) -> Received:
        """Read datagrams from the non-blocking ``sock`` until it is empty or every slot is used.

        A datagram's time is the kernel's receive stamp (wall clock; ``time.time()`` right after the read when the
        kernel gave none), mapped through ``stamp`` if given (called per datagram, at its read)."""
        lengths: list[int] = []
        srcs: list[str] = []
        stamps: list[bytes] = []
        times: list[float] | None = [] if stamp is not None else None
        missing: dict[int, float] = {}     # datagram -> time.time() at its read, when the kernel gave no stamp
        recv = sock.recvmsg_into
        for target in self._targets:
            try:
                nbytes, anc, _flags, addr = recv(target, _ANC_BYTES)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno in _QUIET_ERRNOS:
                    break
                raise
            if len(anc) == 1 and anc[0][1] == SO_TIMESTAMPNS and anc[0][0] == socket.SOL_SOCKET \
                    and len(anc[0][2]) == TIMESPEC.size:
                blob: bytes | None = anc[0][2]   # the usual case, checked inline: this loop runs per datagram
            else:
                blob = _timespec(anc)
            if blob is None:
                missing[len(lengths)] = time.time()
                blob = b"\0" * TIMESPEC.size
            if times is not None:
                sec, nsec = TIMESPEC.unpack(blob)
                wall = missing.get(len(lengths), sec + nsec * 1e-9)
                times.append(stamp(wall))  # type: ignore[misc]  # stamp is not None here
            lengths.append(nbytes)
            srcs.append(addr[0])
            stamps.append(blob)
        n = len(lengths)
        if times is not None:
            t = np.array(times, dtype=float)
        else:
            t = timespec_s(np.frombuffer(b"".join(stamps), dtype=np.int64).reshape(n, 2))
            for i, wall in missing.items():
                t[i] = wall
        return Received(self.buffer, np.arange(n), np.array(lengths, dtype=np.int64), t, srcs)


def timespec_s(spec: np.ndarray) -> np.ndarray:
    """Seconds of (sec, nsec) rows, each exactly as Python's ``sec + nsec * 1e-9`` (the per-datagram reading)."""
    return spec[:, 0].astype(float) + spec[:, 1].astype(float) * 1e-9


def _timespec(anc: list[tuple[int, int, bytes]]) -> bytes | None:
    """The SO_TIMESTAMPNS payload of a datagram's ancillary data (the last one, as the per-datagram path read it)."""
    found = None
    for level, kind, blob in anc:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(blob) >= TIMESPEC.size:
            found = blob[:TIMESPEC.size]
    return found
