"""Frames: the datagrams of one transmission assembled into one MIMO CSI measurement.

A :class:`Frame` holds ``csi[n_sub, n_rx, n_tx]`` (fftshifted: index 0 = subcarrier ``-nfft/2``) with per-chain
validity; ``n_rx = n_tx = 4`` (the nexmon core and stream slots). Chains that were not received are zero *and* marked
invalid in ``valid[n_rx, n_tx]``: downstream code must use the mask, never the zeros.

Assembly rule (:class:`FrameAssembler`): datagrams from one router with the same transmitter MAC and sequence number
belong to one frame. A frame is emitted

- when it is complete (all the chains expected for that transmitter arrived),
- when a datagram for a chain it already holds arrives (a retransmission reusing the sequence number),
- when the next frame of the same transmitter starts (a new sequence number), or
- when it is older than ``timeout_s`` (``poll``) or at the end of the input (``flush``),

so the last frame of a burst is never lost. A frame's time stamp is its first datagram's receive time. Datagrams of
different transmitters may interleave freely.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import TYPE_CHECKING, Iterable, Iterator

import numpy as np

from wiros.csi.nexmon import Datagram, phy_status_mask

if TYPE_CHECKING:
    from wiros.csi.nexmon_batch import DatagramBatch

N_CHAINS = 4


@dataclass
class Frame:
    """One MIMO CSI measurement and its metadata (see module docstring for the layout)."""

    csi: np.ndarray                 # complex128 (n_sub, 4, 4), fftshifted
    valid: np.ndarray               # bool (4, 4): valid[rx, tx]
    txmac: str                      # transmitter MAC, lower-case "aa:bb:cc:dd:ee:ff"
    seq: int                        # raw 802.11 sequence-control field
    chan: int                       # centre channel
    bw_mhz: int
    rssi_dbm: int | None            # None when the header format carries no RSSI
    t: float                        # receive time of the first datagram, s
    rx_id: str = ""                 # receiver id (router IP)
    chanspec: int = 0
    chip: str = "4366c0"
    fc: int = 0
    n_datagrams: int = 0

    @property
    def n_sub(self) -> int:
        return int(self.csi.shape[0])

    @property
    def seq_number(self) -> int:
        """The 12-bit 802.11 sequence number (``seq >> 4``)."""
        return self.seq >> 4

    @property
    def subcarrier_valid(self) -> np.ndarray:
        """False (fftshifted order) for the subcarriers whose words carry PHY status instead of CSI."""
        return ~np.fft.fftshift(phy_status_mask(self.bw_mhz))

    @property
    def valid_rx(self) -> np.ndarray:
        """Receive chains with at least one valid stream."""
        return np.any(self.valid, axis=1)

    @property
    def valid_tx(self) -> np.ndarray:
        return np.any(self.valid, axis=0)


def _fftshift_into(out: np.ndarray, x: np.ndarray) -> None:
    """``out[:] = np.fft.fftshift(x)`` without the temporaries: 16 calls per frame made np.roll a hot spot."""
    n = x.shape[0]
    if n % 2:
        out[:] = np.fft.fftshift(x)
        return
    h = n // 2
    out[:h] = x[h:]
    out[h:] = x[:h]


class _Pending:
    """A frame in assembly: its chains as a bit mask (bit ``core * 4 + nss``) and, during :meth:`push_batch`, the
    batch positions whose CSI it still has to copy in."""

    __slots__ = ("frame", "chains", "nfft", "rows")

    def __init__(self, frame: Frame, nfft: int) -> None:
        self.frame = frame
        self.chains = 0
        self.nfft = nfft
        self.rows: list[int] | None = None


_NEVER = 1 << (N_CHAINS * N_CHAINS)  # the bit of a (core, stream) no datagram can carry


def _chain_bit(core: int, nss: int) -> int:
    return 1 << (core * N_CHAINS + nss) if 0 <= core < N_CHAINS and 0 <= nss < N_CHAINS else _NEVER


class FrameAssembler:
    """Incremental frame assembly; feed datagrams with :meth:`push` (or decoded batches with :meth:`push_batch`,
    same state and same frames), collect frames from the return values.

    ``expected_chains``: the (core, stream) pairs every complete frame has (from the router's core/stream masks).
    When ``None`` it is learned per transmitter as the union of chains seen in its earlier frames.
    ``max_pending``: bound on transmitters with a frame in assembly; the oldest is emitted when exceeded.
    """

    def __init__(self, expected_chains: Iterable[tuple[int, int]] | None = None, timeout_s: float = 0.05,
                 rx_id: str = "", max_pending: int = 1024, max_learned: int = 4096) -> None:
        self.expected = frozenset(expected_chains) if expected_chains is not None else None
        self._expected_mask = None if self.expected is None else _mask(self.expected)
        self.timeout_s = float(timeout_s)
        self.rx_id = rx_id
        self.max_pending = int(max_pending)
        self.max_learned = int(max_learned)
        self._pending: OrderedDict[tuple[str, str], _Pending] = OrderedDict()
        self._learned: OrderedDict[tuple[str, str], int] = OrderedDict()   # key -> chain mask
        self._batch: _BatchRows | None = None

    def _close(self, key: tuple[str, str]) -> Frame:
        pending = self._pending.pop(key)
        if pending.rows:
            self._copy_rows(pending)
        if self._expected_mask is None:
            learned = self._learned.pop(key, 0) | pending.chains
            self._learned[key] = learned
            while len(self._learned) > self.max_learned:
                self._learned.popitem(last=False)
        return pending.frame

    def _open(self, key: tuple[str, str], frame: Frame, out: list[Frame]) -> _Pending:
        pending = self._pending[key] = _Pending(frame, frame.csi.shape[0])
        while len(self._pending) > self.max_pending:
            out.append(self._close(next(iter(self._pending))))
        return pending

    def _completes(self, key: tuple[str, str], chains: int) -> bool:
        expected = self._expected_mask if self._expected_mask is not None else self._learned.get(key)
        return expected is not None and not expected & ~chains

    def push(self, d: Datagram) -> list[Frame]:
        """Add one datagram; returns the frames it completed or displaced (usually zero or one)."""
        out: list[Frame] = []
        key = (d.src, d.mac)
        pending = self._pending.get(key)
        bit = _chain_bit(d.core, d.nss)
        if pending is not None and (pending.frame.seq != d.seq or pending.chains & bit
                                    or pending.nfft != d.nfft or pending.frame.chanspec != d.chanspec.raw):
            out.append(self._close(key))
            pending = None
        if pending is None:
            frame = Frame(np.zeros((d.nfft, N_CHAINS, N_CHAINS), dtype=complex),
                          np.zeros((N_CHAINS, N_CHAINS), bool), d.mac, d.seq, d.chan, d.bw_mhz, d.rssi_dbm, d.t,
                          self.rx_id or d.src, d.chanspec.raw, d.chip, d.fc or 0)
            pending = self._open(key, frame, out)
        frame = pending.frame
        _fftshift_into(frame.csi[:, d.core, d.nss], d.csi)
        frame.valid[d.core, d.nss] = True
        frame.n_datagrams += 1
        pending.chains |= bit
        if self._completes(key, pending.chains):
            out.append(self._close(key))
        return out

    def push_batch(self, batch: DatagramBatch, rows: np.ndarray | None = None) -> list[Frame]:
        """:meth:`push` of rows ``rows`` (default: all, in order) of a decoded batch, with the same frames in the
        same order; the CSI is copied once per frame instead of once per datagram. With ``expected_chains``, a
        run of rows of one transmitter, sequence number and chanspec is taken at once when pushing it row by row
        provably closes nothing inside it (distinct chains, not complete before its last row)."""
        index = np.arange(len(batch)) if rows is None else np.asarray(rows, dtype=np.intp)
        if index.size == 0:
            return []
        self._batch = cols = _BatchRows(batch, index, (batch.core[index] * N_CHAINS + batch.nss[index]).astype(np.intp))
        out: list[Frame] = []
        touched: list[_Pending] = []
        try:
            if self._expected_mask is None:
                self._push_rows(cols, 0, index.size, out, touched)
            else:
                self._push_runs(cols, self._expected_mask, out, touched)
            for pending in touched:
                if pending.rows:
                    self._copy_rows(pending)
        finally:
            for pending in touched:
                pending.rows = None
            self._batch = None
        return out

    def _push_runs(self, cols: _BatchRows, expected: int, out: list[Frame], touched: list[_Pending]) -> None:
        n, nfft = cols.index.size, cols.nfft
        src, mac, seq, chanspec = (getattr(cols.batch, name)[cols.index] for name in ("src", "mac", "seq", "chanspec"))
        bits = np.left_shift(1, cols.chain)
        starts = np.flatnonzero(np.r_[True, (src[1:] != src[:-1]) | (mac[1:] != mac[:-1]) | (seq[1:] != seq[:-1])
                                      | (chanspec[1:] != chanspec[:-1])])
        stops = np.r_[starts[1:], n]
        run_or = np.bitwise_or.reduceat(bits, starts)
        distinct = run_or == np.add.reduceat(bits, starts)   # one bit per row: the sum equals the OR iff no repeat
        head = bits.copy()
        head[stops - 1] = 0
        head_or = np.bitwise_or.reduceat(head, starts)       # the chains of each run but its last row
        for a, b, r_or, h_or, ok, r_src, r_mac, r_seq, r_cs, bit_a in zip(
                starts.tolist(), stops.tolist(), run_or.tolist(), head_or.tolist(), distinct.tolist(),
                src[starts].tolist(), mac[starts].tolist(), seq[starts].tolist(), chanspec[starts].tolist(),
                bits[starts].tolist()):
            key = (r_src, r_mac)
            pending = self._pending.get(key)
            joins = pending is not None and not (pending.frame.seq != r_seq or pending.chains & bit_a
                                                 or pending.nfft != nfft or pending.frame.chanspec != r_cs)
            before = pending.chains if joins else 0      # type: ignore[union-attr]
            if not ok or before & r_or or (b - a > 1 and not expected & ~(before | h_or)):
                self._push_rows(cols, a, b, out, touched)  # something closes inside the run: row by row
                continue
            if not joins:
                if pending is not None:
                    out.append(self._close(key))
                pending = self._open(key, cols.frame(a, nfft, self.rx_id), out)
            assert pending is not None
            if pending.rows is None:
                pending.rows = []
                touched.append(pending)
            pending.rows.extend(range(a, b))
            pending.chains |= r_or
            if not expected & ~pending.chains:
                out.append(self._close(key))

    def _push_rows(self, cols: _BatchRows, start: int, stop: int, out: list[Frame], touched: list[_Pending]) -> None:
        """:meth:`push` of batch positions ``start:stop``, one by one."""
        nfft = cols.nfft
        src, mac, seq, chanspec = (cols.column(name) for name in ("src", "mac", "seq", "chanspec"))
        bits = cols.bits()
        pending_map = self._pending
        for j in range(start, stop):
            key = (src[j], mac[j])
            pending = pending_map.get(key)
            bit = bits[j]
            if pending is not None and (pending.frame.seq != seq[j] or pending.chains & bit
                                        or pending.nfft != nfft or pending.frame.chanspec != chanspec[j]):
                out.append(self._close(key))
                pending = None
            if pending is None:
                pending = self._open(key, cols.frame(j, nfft, self.rx_id), out)
            if pending.rows is None:
                pending.rows = []
                touched.append(pending)
            pending.rows.append(j)
            pending.chains |= bit
            if self._completes(key, pending.chains):
                out.append(self._close(key))

    def _copy_rows(self, pending: _Pending) -> None:
        """Copy the CSI of the current batch's rows ``pending.rows`` into the pending frame (fftshifted)."""
        assert self._batch is not None
        rows, pending.rows = pending.rows, []
        assert rows, "a pending frame of the current batch holds rows"
        frame, batch = pending.frame, self._batch
        first, n = rows[0], len(rows)
        if rows[-1] - first == n - 1 and batch.index[first + n - 1] - batch.index[first] == n - 1:
            chains = batch.chain[first:first + n]       # consecutive positions of consecutive rows: views
            x = batch.batch.csi[batch.index[first]:batch.index[first] + n]
        else:
            positions = np.array(rows, dtype=np.intp)
            chains = batch.chain[positions]
            x = batch.batch.csi[batch.index[positions]]
        csi = frame.csi.reshape(pending.nfft, N_CHAINS * N_CHAINS)
        h = pending.nfft // 2
        if pending.nfft % 2:
            csi[:, chains] = np.fft.fftshift(x, axes=-1).T
        else:
            csi[:h, chains] = x[:, h:].T
            csi[h:, chains] = x[:, :h].T
        frame.valid.reshape(-1)[chains] = True
        frame.n_datagrams += n

    def poll(self, now: float) -> list[Frame]:
        """Emit the frames whose first datagram is older than ``timeout_s`` at time ``now``."""
        stale = [k for k, p in self._pending.items() if now - p.frame.t >= self.timeout_s]
        return [self._close(k) for k in stale]

    def flush(self) -> list[Frame]:
        """Emit every frame still in assembly (end of input)."""
        return [self._close(k) for k in list(self._pending)]

    @property
    def n_pending(self) -> int:
        return len(self._pending)


def _mask(chains: Iterable[tuple[int, int]]) -> int:
    mask = 0
    for core, nss in chains:
        mask |= _chain_bit(core, nss)
    return mask


class _BatchRows:
    """The rows of a :class:`DatagramBatch` one :meth:`FrameAssembler.push_batch` call pushes (positions ``j`` =
    ``batch`` rows ``index[j]``), with the columns as Python lists on demand."""

    def __init__(self, batch: DatagramBatch, index: np.ndarray, chain: np.ndarray) -> None:
        self.batch, self.index, self.chain = batch, index, chain
        self.nfft = int(batch.csi.shape[1])
        self._columns: dict[str, list] = {}

    def column(self, name: str) -> list:
        if name not in self._columns:
            self._columns[name] = getattr(self.batch, name)[self.index].tolist()
        return self._columns[name]

    def bits(self) -> list[int]:
        """Each position's chain bit."""
        if "bits" not in self._columns:
            self._columns["bits"] = np.left_shift(1, self.chain).tolist()
        return self._columns["bits"]

    def frame(self, j: int, nfft: int, rx_id: str) -> Frame:
        """A new, empty frame with the metadata of position ``j`` (as :meth:`FrameAssembler.push` makes it)."""
        b, i = self.batch, int(self.index[j])
        rssi = float(b.rssi_dbm[i])
        new_format = rssi == rssi       # NaN: the old header format, which carries neither RSSI nor fc
        return Frame(np.zeros((nfft, N_CHAINS, N_CHAINS), dtype=complex), np.zeros((N_CHAINS, N_CHAINS), bool),
                     str(b.mac[i]), int(b.seq[i]), int(b.chan[i]), int(b.bw_mhz[i]), int(rssi) if new_format else None,
                     float(b.t[i]), rx_id or str(b.src[i]), int(b.chanspec[i]), str(b.chip[i]),
                     int(b.fc[i]) if new_format else 0)


def assemble(datagrams: Iterable[Datagram], **kwargs) -> Iterator[Frame]:
    """Assemble a finite datagram sequence into frames, honouring the timeout in datagram time."""
    asm = FrameAssembler(**kwargs)
    for d in datagrams:
        yield from asm.poll(d.t)
        yield from asm.push(d)
    yield from asm.flush()
