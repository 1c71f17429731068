"""Live UDP source of nexmon CSI datagrams.

:class:`UdpSource` owns one UDP socket. Each :meth:`UdpSource.read` waits at most ``timeout_s`` for data, drains a
bounded number of datagrams without blocking, and returns the frames the :class:`~wiros.csi.frames.FrameAssembler`
completed or timed out, so the last frame of a burst is emitted after ``frame_timeout_s`` instead of being lost.

Only datagrams whose source address is one of the configured router addresses are decoded; others are dropped and
counted as ``foreign_source``. Decode errors are counted by their ``reason``; nothing raised by bad input leaves
:meth:`read`. When one wake-up drains a backlog of at least ``BATCH_MIN`` datagrams they are decoded together by
:func:`~wiros.csi.nexmon_batch.decode_batch` (same validation and drop reasons, ~2-5x less CPU per datagram), so a
loaded node spends less per datagram exactly when it matters. A frame's stamp is the kernel receive time
(``SO_TIMESTAMPNS``) of its first datagram.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import time
from collections import Counter
from typing import Callable, Iterable

import numpy as np

from wiros.csi.errors import DecodeError
from wiros.csi.frames import Frame, FrameAssembler
from wiros.csi.nexmon import NEXMON_UDP_PORT, Datagram, decode_datagram
from wiros.csi.nexmon_batch import decode_batch
from wiros.errors import ParameterError

DEFAULT_RCVBUF_BYTES = 4 * 1024 * 1024
_RECV_BYTES = 4096                     # > the largest valid payload (1042 B), so oversized datagrams are detected
_TIMESPEC = struct.Struct("@qq")
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
BATCH_MIN = 16                         # below this the per-datagram decoder is cheaper than the batch set-up


def resolve_ipv4(host: str) -> str:
    """The IPv4 address of ``host`` (a dotted quad or a resolvable name); :class:`ParameterError` otherwise."""
    try:
        return socket.gethostbyname(host)
    except (OSError, UnicodeError) as exc:
        raise ParameterError(f"cannot resolve address {host!r}: {exc}") from None


def kernel_drops(sock: socket.socket) -> int | None:
    """Datagrams the kernel dropped for ``sock`` (receive buffer full), from ``/proc/net/udp``; None if unknown."""
    try:
        inode = os.fstat(sock.fileno()).st_ino
    except OSError:
        return None
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            with open(table) as fh:
                next(fh, None)
                for line in fh:
                    fields = line.split()
                    if len(fields) >= 13 and fields[9] == str(inode):
                        return int(fields[12])
        except OSError:
            continue
    return None


class UdpSource:
    """A UDP socket that turns router datagrams into frames (see module docstring).

    ``allowed_sources``: router host names or IPv4 addresses; datagrams from any other address are dropped.
    ``accept``: optional predicate on decoded datagrams (the receiver's MAC filter); rejects count as ``mac_filter``.
    ``max_batch``: most datagrams handled per :meth:`read` call, which bounds the time one call takes.
    ``stamp``: maps a datagram's receive time (the kernel's, wall clock) to its frame stamp, s (default: the wall
    time itself). A node on a simulated clock passes that clock's mapping.
    """

    def __init__(self, bind_address: str = "0.0.0.0", port: int = NEXMON_UDP_PORT,
                 allowed_sources: Iterable[str] = (), *, rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
                 frame_timeout_s: float = 0.05, rx_id: str = "", chip: str | None = None,
                 expected_chains: Iterable[tuple[int, int]] | None = None, max_batch: int = 2048,
                 accept: Callable[[Datagram], bool] | None = None,
                 stamp: Callable[[float], float] | None = None) -> None:
        if not 0 <= int(port) <= 65535:
            raise ParameterError(f"UDP port {port} out of range 0..65535")
        if frame_timeout_s <= 0:
            raise ParameterError(f"frame_timeout_s must be > 0, got {frame_timeout_s}")
        self.allowed = frozenset(resolve_ipv4(h) for h in allowed_sources)
        if not self.allowed:
            raise ParameterError("at least one router address is needed to filter datagram sources")
        self.chip = chip
        self.max_batch = int(max_batch)
        self.accept = accept
        self.stamp = stamp
        self.assembler = FrameAssembler(expected_chains, timeout_s=frame_timeout_s, rx_id=rx_id)
        self.datagrams_received = 0        # every datagram read from the socket
        self.datagrams_decoded = 0         # decoded and accepted into assembly
        self.drops: Counter[str] = Counter()
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, int(rcvbuf_bytes))
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
                self._timestamps = True
            except OSError:
                self._timestamps = False
            self._sock.bind((resolve_ipv4(bind_address), int(port)))
        except OSError as exc:
            self._sock.close()
            raise ParameterError(f"cannot bind UDP {bind_address}:{port}: {exc}") from None
        self._sock.setblocking(False)
        # Linux doubles the requested size for bookkeeping and caps it at net.core.rmem_max.
        self.rcvbuf_bytes = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); useful with ``port=0``."""
        return self._sock.getsockname()

    def kernel_drops(self) -> int | None:
        return kernel_drops(self._sock)

    def _recv_one(self) -> tuple[bytes, str, float] | None:
        try:
            if self._timestamps:
                data, anc, flags, addr = self._sock.recvmsg(_RECV_BYTES, socket.CMSG_SPACE(_TIMESPEC.size))
            else:
                data, addr = self._sock.recvfrom(_RECV_BYTES)
                anc, flags = [], 0
        except (BlockingIOError, InterruptedError):
            return None
        except OSError as exc:
            if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR):
                return None
            if exc.errno == errno.ECONNREFUSED:  # ICMP error queued on the socket: not a datagram
                return None
            raise
        t = time.time()
        for level, kind, blob in anc:
            if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(blob) >= _TIMESPEC.size:
                sec, nsec = _TIMESPEC.unpack_from(blob)
                t = sec + nsec * 1e-9
        if flags & socket.MSG_TRUNC:
            data = data + b"\0"  # keep it longer than any valid payload so it counts as oversized
        return data, addr[0], (t if self.stamp is None else self.stamp(t))

    def _handle(self, data: bytes, src: str, t: float) -> list[Frame]:
        self.datagrams_received += 1
        if src not in self.allowed:
            self.drops["foreign_source"] += 1
            return []
        try:
            d = decode_datagram(data, chip=self.chip, t=t, src=src)
        except DecodeError as exc:
            self.drops[exc.reason] += 1
            return []
        except Exception:  # noqa: BLE001 - a decoder bug must not stop reception; it is still counted
            self.drops["decode_exception"] += 1
            return []
        return self._admit(d)

    def _admit(self, d: Datagram) -> list[Frame]:
        if self.accept is not None and not self.accept(d):
            self.drops["mac_filter"] += 1
            return []
        self.datagrams_decoded += 1
        return self.assembler.push(d)

    def _handle_batch(self, items: list[tuple[bytes, str, float]]) -> list[Frame]:
        """:meth:`_handle` for many datagrams at once, with the same counts and the same frames."""
        ours = [item for item in items if item[1] in self.allowed]
        if len(ours) < len(items):
            self.datagrams_received += len(items) - len(ours)
            self.drops["foreign_source"] += len(items) - len(ours)
        try:
            batches, drops = decode_batch([p for p, _, _ in ours], np.array([t for _, _, t in ours]),
                                          [s for _, s, _ in ours], chip=self.chip)
        except Exception:  # noqa: BLE001 - fall back so a batch-decoder bug costs speed, not data
            return [f for item in ours for f in self._handle(*item)]
        self.datagrams_received += len(ours)
        for reason, count in drops.items():
            self.drops[reason] += count
        decoded = [d for batch in batches.values() for d in batch]
        if len(batches) > 1:  # bandwidths decode separately; restore arrival order (kernel stamps are monotonic)
            decoded.sort(key=lambda d: d.t)
        return [f for d in decoded for f in self._admit(d)]

    def read(self, timeout_s: float = 0.1) -> list[Frame]:
        """Wait up to ``timeout_s`` for datagrams, handle up to ``max_batch`` of them, return finished frames."""
        frames: list[Frame] = []
        wait = max(0.0, float(timeout_s))
        if self.assembler.n_pending:
            wait = min(wait, self.assembler.timeout_s)
        try:
            ready, _, _ = select.select([self._sock], [], [], wait)
        except InterruptedError:
            ready = []
        if ready:
            items = []
            for _ in range(self.max_batch):
                item = self._recv_one()
                if item is None:
                    break
                items.append(item)
            if len(items) >= BATCH_MIN:
                frames.extend(self._handle_batch(items))
            else:
                for item in items:
                    frames.extend(self._handle(*item))
        frames.extend(self.assembler.poll(time.time() if self.stamp is None else self.stamp(time.time())))
        return frames

    def flush(self) -> list[Frame]:
        """Emit every frame still in assembly."""
        return self.assembler.flush()

    def close(self) -> None:
        self._sock.close()

    def __enter__(self) -> "UdpSource":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
