"""Drain a UDP socket into preallocated slots: on Linux one ``recvmmsg(2)`` call (through ctypes) for the whole
drain, elsewhere one ``recvmsg_into`` per datagram; no per-datagram objects beyond what the calls return; the
kernel receive stamps (``SO_TIMESTAMPNS``) are converted for the whole drain at once.

:class:`ReceiveSlots` owns the buffer; :meth:`ReceiveSlots.drain` returns a :class:`Received`, which is also a
records object for :func:`wiros.csi.nexmon_batch.validate_batch` (``t``, ``src``, ``length``, ``rows``). A slot
holds ``MAX_PAYLOAD_BYTES + 1`` bytes, so a datagram longer than any valid payload fills it and still counts as
oversized, exactly as when it was read whole.
"""

from __future__ import annotations

import ctypes
import errno
import os
import socket
import struct
import sys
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
    """``n_slots`` receive slots for :meth:`drain` (one buffer of ``n_slots * SLOT_BYTES`` bytes).

    ``multi``: drain an IPv4 socket with one ``recvmmsg`` call (Linux; the default where available) instead of one
    ``recvmsg_into`` per datagram: the same datagrams, lengths, sources and stamps for about half the CPU."""

    def __init__(self, n_slots: int, multi: bool | None = None) -> None:
        self.buffer = np.zeros((max(0, int(n_slots)), SLOT_BYTES), dtype=np.uint8)
        view = self.buffer.reshape(-1).data                # one flat byte view of the slots
        self._targets = [[view[i * SLOT_BYTES:(i + 1) * SLOT_BYTES]] for i in range(self.buffer.shape[0])]
        self._multi: _MultiReceive | None = None
        if (multi is None or multi) and self.buffer.shape[0] and _RECVMMSG is not None:
            self._multi = _MultiReceive(self.buffer)
        elif multi:
            raise OSError(errno.ENOSYS, "recvmmsg is not available here")

    @property
    def multi(self) -> bool:
        """True when :meth:`drain` uses ``recvmmsg``."""
        return self._multi is not None

    def drain(self, sock: socket.socket, stamp: Callable[[float], float] | None = None) -> Received:
        """Read datagrams from the non-blocking ``sock`` until it is empty or every slot is used.

        A datagram's time is the kernel's receive stamp (wall clock; ``time.time()`` right after the read when the
        kernel gave none), mapped through ``stamp`` if given (called per datagram, at its read; with ``recvmmsg``
        right after the one call that read them all)."""
        if self._multi is not None and sock.family == socket.AF_INET:
            return self._multi.drain(sock, stamp)
        return self._drain_each(sock, stamp)

    def _drain_each(self, sock: socket.socket, stamp: Callable[[float], float] | None) -> Received:
        """:meth:`drain` with one ``recvmsg_into`` per datagram."""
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


# --- recvmmsg(2) through ctypes (Linux) ----------------------------------------------------------------------
class _IoVec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _MsgHdr(ctypes.Structure):
    _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32), ("msg_iov", ctypes.c_void_p),
                ("msg_iovlen", ctypes.c_size_t), ("msg_control", ctypes.c_void_p),
                ("msg_controllen", ctypes.c_size_t), ("msg_flags", ctypes.c_int)]


class _MMsgHdr(ctypes.Structure):
    _fields_ = [("msg_hdr", _MsgHdr), ("msg_len", ctypes.c_uint)]


class _CMsgHdr(ctypes.Structure):
    _fields_ = [("cmsg_len", ctypes.c_size_t), ("cmsg_level", ctypes.c_int), ("cmsg_type", ctypes.c_int)]


_MSG_DONTWAIT = getattr(socket, "MSG_DONTWAIT", 0x40)
_SOCKADDR_IN_BYTES = 16
_STAMP_CMSG_LEN = socket.CMSG_LEN(TIMESPEC.size)


def _load_recvmmsg() -> Callable[..., int] | None:
    """libc's ``recvmmsg`` (errno kept, the GIL released during the call), or None off Linux / without it."""
    if not sys.platform.startswith("linux") or ctypes.sizeof(_CMsgHdr) + TIMESPEC.size > _ANC_BYTES:
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).recvmmsg
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
    fn.restype = ctypes.c_int
    return fn


_RECVMMSG = _load_recvmmsg()


class _MultiReceive:
    """One ``mmsghdr`` per slot of ``buffer`` (its source address and control buffer preallocated beside it); the
    fields the kernel writes are read back for the whole drain as numpy views."""

    def __init__(self, buffer: np.ndarray) -> None:
        n, width = buffer.shape
        self.buffer = buffer
        self.names = np.zeros((n, _SOCKADDR_IN_BYTES), dtype=np.uint8)
        self.control = np.zeros((n, _ANC_BYTES), dtype=np.uint8)
        self._iov = (_IoVec * n)()
        self._msgs = (_MMsgHdr * n)()
        iov_size = ctypes.sizeof(_IoVec)
        for i in range(n):
            self._iov[i].iov_base = buffer.ctypes.data + i * width
            self._iov[i].iov_len = width
            h = self._msgs[i].msg_hdr
            h.msg_name = self.names.ctypes.data + i * _SOCKADDR_IN_BYTES
            h.msg_iov = ctypes.addressof(self._iov) + i * iov_size
            h.msg_iovlen = 1
            h.msg_control = self.control.ctypes.data + i * _ANC_BYTES
        raw = np.frombuffer(self._msgs, dtype=np.uint8).reshape(n, ctypes.sizeof(_MMsgHdr))
        hdr = _MMsgHdr.msg_hdr.offset
        self._namelen = _column(raw, hdr + _MsgHdr.msg_namelen.offset, ctypes.c_uint32)
        self._controllen = _column(raw, hdr + _MsgHdr.msg_controllen.offset, ctypes.c_size_t)
        self._len = _column(raw, _MMsgHdr.msg_len.offset, ctypes.c_uint)
        self._cmsg_len = _column(self.control, _CMsgHdr.cmsg_len.offset, ctypes.c_size_t)
        self._cmsg_level = _column(self.control, _CMsgHdr.cmsg_level.offset, ctypes.c_int)
        self._cmsg_type = _column(self.control, _CMsgHdr.cmsg_type.offset, ctypes.c_int)
        at = ctypes.sizeof(_CMsgHdr)    # CMSG_DATA: the header is already aligned on Linux
        self._spec = self.control[:, at:at + TIMESPEC.size].view(np.int64)
        self._ip = self.names[:, 4:8].view(np.uint32)[:, 0]    # sin_addr, network order

    def drain(self, sock: socket.socket, stamp: Callable[[float], float] | None) -> Received:
        """:meth:`ReceiveSlots.drain` with one ``recvmmsg`` call."""
        self._namelen[:] = _SOCKADDR_IN_BYTES        # value-result fields: the kernel overwrites them
        self._controllen[:] = _ANC_BYTES
        assert _RECVMMSG is not None
        n = _RECVMMSG(sock.fileno(), ctypes.addressof(self._msgs), len(self._msgs), _MSG_DONTWAIT, None)
        after_s = time.time()
        if n < 0:
            err = ctypes.get_errno()
            if err in _QUIET_ERRNOS:
                n = 0
            else:
                raise OSError(err, os.strerror(err))
        # as the per-datagram read: the stamp is the (last) SO_TIMESTAMPNS item; a datagram without one has the time
        # right after its read
        stamped = (self._controllen[:n] >= _STAMP_CMSG_LEN) & (self._cmsg_len[:n] == _STAMP_CMSG_LEN) \
            & (self._cmsg_level[:n] == socket.SOL_SOCKET) & (self._cmsg_type[:n] == SO_TIMESTAMPNS)
        t = timespec_s(self._spec[:n])
        if not stamped.all():
            t[~stamped] = after_s
        if stamp is not None:
            t = np.array([stamp(wall) for wall in t.tolist()], dtype=float)
        ips = self._ip[:n].tolist()
        names = {ip: socket.inet_ntoa(struct.pack("=I", ip)) for ip in set(ips)}
        return Received(self.buffer, np.arange(n), self._len[:n].astype(np.int64), t,
                        [names[ip] for ip in ips])


def _column(rows: np.ndarray, offset: int, ctype: type) -> np.ndarray:
    """The C field of type ``ctype`` at byte ``offset`` of every row of the uint8 array ``rows``, as a writable view."""
    size = ctypes.sizeof(ctype)
    kind = "i" if ctype(-1).value == -1 else "u"
    return rows[:, offset:offset + size].view(np.dtype(f"={kind}{size}"))[:, 0]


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
