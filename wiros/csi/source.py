"""Live UDP source of nexmon CSI datagrams.

:class:`UdpSource` owns one UDP socket. Each :meth:`UdpSource.read` waits at most ``timeout_s`` for data, drains a
bounded number of datagrams without blocking, and returns the frames the :class:`~wiros.csi.frames.FrameAssembler`
completed or timed out, so the last frame of a burst is emitted after ``frame_timeout_s`` instead of being lost.

Only datagrams whose source address is one of the configured router addresses are decoded; others are dropped and
counted as ``foreign_source``. Decode errors are counted by their ``reason``; nothing raised by bad input leaves
:meth:`read`. The datagrams are read into preallocated slots (:mod:`wiros.csi.udp_slots`). When one wake-up drains a
backlog of at least ``BATCH_MIN`` datagrams they are decoded together by :func:`~wiros.csi.nexmon_batch.decode_batch`
(same validation and drop reasons), MAC-filtered once per distinct transmitter and assembled by
:meth:`~wiros.csi.frames.FrameAssembler.push_batch` (the same frames as datagram by datagram), so a loaded node
spends less per datagram exactly when it matters. A frame's stamp is the kernel receive time (``SO_TIMESTAMPNS``) of
its first datagram.
"""

from __future__ import annotations

import os
import select
import socket
import time
from collections import Counter
from typing import Callable, Iterable

import numpy as np

from wiros.csi.errors import DecodeError
from wiros.csi.frames import Frame, FrameAssembler
from wiros.csi.nexmon import NEXMON_UDP_PORT, Datagram, decode_datagram
from wiros.csi.nexmon_batch import DatagramBatch, decode_batch
from wiros.csi.udp_slots import SO_TIMESTAMPNS, Received, ReceiveSlots
from wiros.errors import ParameterError

DEFAULT_RCVBUF_BYTES = 4 * 1024 * 1024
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
    ``accept_mac``: optional predicate on the transmitter MAC (the receiver's MAC filter), asked once per distinct
    MAC of a batch; ``accept``: optional predicate on decoded datagrams (asked per datagram). Rejects of either
    count as ``mac_filter``.
    ``max_batch``: most datagrams handled per :meth:`read` call, which bounds the time one call takes.
    ``stamp``: maps a datagram's receive time (the kernel's, wall clock) to its frame stamp, s (default: the wall
    time itself). A node on a simulated clock passes that clock's mapping.
    """

    def __init__(self, bind_address: str = "0.0.0.0", port: int = NEXMON_UDP_PORT,
                 allowed_sources: Iterable[str] = (), *, rcvbuf_bytes: int = DEFAULT_RCVBUF_BYTES,
                 frame_timeout_s: float = 0.05, rx_id: str = "", chip: str | None = None,
                 expected_chains: Iterable[tuple[int, int]] | None = None, max_batch: int = 2048,
                 accept: Callable[[Datagram], bool] | None = None,
                 accept_mac: Callable[[str], bool] | None = None,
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
        self.accept_mac = accept_mac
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
                self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            except OSError:
                pass                       # the datagrams are then stamped with time.time() at their read
            self._sock.bind((resolve_ipv4(bind_address), int(port)))
        except OSError as exc:
            self._sock.close()
            raise ParameterError(f"cannot bind UDP {bind_address}:{port}: {exc}") from None
        self._sock.setblocking(False)
        # Linux doubles the requested size for bookkeeping and caps it at net.core.rmem_max.
        self.rcvbuf_bytes = self._sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        self._slots = ReceiveSlots(self.max_batch)

    @property
    def address(self) -> tuple[str, int]:
        """The bound (host, port); useful with ``port=0``."""
        return self._sock.getsockname()

    def kernel_drops(self) -> int | None:
        return kernel_drops(self._sock)

    def _handle(self, data: bytes, src: str, t: float) -> list[Frame]:
        """One datagram: source filter, decode, MAC filter, assembly (the path of small wake-ups)."""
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
        if not self._accepted(d):
            self.drops["mac_filter"] += 1
            return []
        self.datagrams_decoded += 1
        return self.assembler.push(d)

    def _accepted(self, d: Datagram) -> bool:
        return (self.accept_mac is None or self.accept_mac(d.mac)) and (self.accept is None or self.accept(d))

    def _handle_batch(self, items: list[tuple[bytes, str, float]]) -> list[Frame]:
        """:meth:`_handle` for many ``(payload, source, time)`` at once, with the same counts and the same frames."""
        return self._handle_records([p for p, _, _ in items], np.array([t for _, _, t in items], dtype=float),
                                    [s for _, s, _ in items])

    def _handle_received(self, received: Received) -> list[Frame]:
        """:meth:`_handle` for one drain of the receive slots."""
        return self._handle_records(received, received.t, received.src)

    def _handle_records(self, records: "list[bytes] | Received", t: np.ndarray, src: list[str]) -> list[Frame]:
        """Source filter, batch decode, MAC filter and assembly of payloads ``records`` (received at ``t`` from
        ``src``)."""
        n = len(src)
        foreign = [i for i, s in enumerate(src) if s not in self.allowed]
        if foreign:
            self.datagrams_received += len(foreign)
            self.drops["foreign_source"] += len(foreign)
            keep = np.ones(n, dtype=bool)
            keep[foreign] = False
            ours = np.flatnonzero(keep)
            records = records.select(ours) if isinstance(records, Received) else [records[i] for i in ours.tolist()]
            t, src = t[ours], [src[i] for i in ours.tolist()]
        try:
            batches, drops = decode_batch(records, t, src, chip=self.chip)
        except Exception:  # noqa: BLE001 - fall back so a batch-decoder bug costs speed, not data
            payloads = [records.payload(i) for i in range(len(src))] if isinstance(records, Received) else records
            return [f for i, p in enumerate(payloads) for f in self._handle(p, src[i], float(t[i]))]
        self.datagrams_received += len(src)
        for reason, count in drops.items():
            self.drops[reason] += count
        return [f for batch, rows in self._arrival_runs(batches) for f in self._admit_rows(batch, rows)]

    @staticmethod
    def _arrival_runs(batches: dict[int, DatagramBatch]) -> list[tuple[DatagramBatch, np.ndarray]]:
        """The decoded rows in arrival order as runs of one batch each. Bandwidths decode separately; across them
        the order is by receive time (kernel stamps are monotonic), ties in decode order (a stable sort)."""
        if len(batches) <= 1:
            return [(batch, np.arange(len(batch))) for batch in batches.values()]
        parts = list(batches.values())
        which = np.concatenate([np.full(len(b), k) for k, b in enumerate(parts)])
        row = np.concatenate([np.arange(len(b)) for b in parts])
        order = np.argsort(np.concatenate([b.t for b in parts]), kind="stable")
        which, row = which[order], row[order]
        starts = np.flatnonzero(np.r_[True, which[1:] != which[:-1]])
        stops = np.r_[starts[1:], which.size]
        return [(parts[which[a]], row[a:b]) for a, b in zip(starts.tolist(), stops.tolist())]

    def _admit_rows(self, batch: DatagramBatch, rows: np.ndarray) -> list[Frame]:
        """MAC filter and assembly of ``rows`` of ``batch`` (in that order)."""
        n = rows.size
        if self.accept_mac is not None:
            macs = batch.mac[rows].tolist()
            verdict = {mac: bool(self.accept_mac(mac)) for mac in set(macs)}
            if not all(verdict.values()):
                rows = rows[np.array([verdict[mac] for mac in macs], dtype=bool)]
        if self.accept is not None:
            rows = rows[np.array([bool(self.accept(batch.datagram(i))) for i in rows.tolist()], dtype=bool)]
        if rows.size < n:
            self.drops["mac_filter"] += n - rows.size
        self.datagrams_decoded += rows.size
        return self.assembler.push_batch(batch, rows)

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
            received = self._slots.drain(self._sock, self.stamp)
            if len(received) >= BATCH_MIN:
                frames.extend(self._handle_received(received))
            else:
                for i in range(len(received)):
                    frames.extend(self._handle(received.payload(i), received.src[i], float(received.t[i])))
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
