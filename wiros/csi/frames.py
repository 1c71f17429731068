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
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

from wiros.csi.nexmon import Datagram, phy_status_mask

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


@dataclass
class _Pending:
    frame: Frame
    chains: set = field(default_factory=set)


class FrameAssembler:
    """Incremental frame assembly; feed datagrams with :meth:`push`, collect frames from its return values.

    ``expected_chains``: the (core, stream) pairs every complete frame has (from the router's core/stream masks).
    When ``None`` it is learned per transmitter as the union of chains seen in its earlier frames.
    ``max_pending``: bound on transmitters with a frame in assembly; the oldest is emitted when exceeded.
    """

    def __init__(self, expected_chains: Iterable[tuple[int, int]] | None = None, timeout_s: float = 0.05,
                 rx_id: str = "", max_pending: int = 1024, max_learned: int = 4096) -> None:
        self.expected = frozenset(expected_chains) if expected_chains is not None else None
        self.timeout_s = float(timeout_s)
        self.rx_id = rx_id
        self.max_pending = int(max_pending)
        self.max_learned = int(max_learned)
        self._pending: OrderedDict[tuple[str, str], _Pending] = OrderedDict()
        self._learned: OrderedDict[tuple[str, str], frozenset] = OrderedDict()

    def _expected_for(self, key: tuple[str, str]) -> frozenset | None:
        return self.expected if self.expected is not None else self._learned.get(key)

    def _close(self, key: tuple[str, str]) -> Frame:
        pending = self._pending.pop(key)
        if self.expected is None:
            learned = self._learned.pop(key, frozenset()) | frozenset(pending.chains)
            self._learned[key] = learned
            while len(self._learned) > self.max_learned:
                self._learned.popitem(last=False)
        return pending.frame

    def _start(self, key: tuple[str, str], d: Datagram) -> None:
        nfft = d.nfft
        frame = Frame(np.zeros((nfft, N_CHAINS, N_CHAINS), dtype=complex), np.zeros((N_CHAINS, N_CHAINS), bool),
                      d.mac, d.seq, d.chan, d.bw_mhz, d.rssi_dbm, d.t, self.rx_id or d.src, d.chanspec.raw, d.chip,
                      d.fc or 0)
        self._pending[key] = _Pending(frame)

    def push(self, d: Datagram) -> list[Frame]:
        """Add one datagram; returns the frames it completed or displaced (usually zero or one)."""
        out: list[Frame] = []
        key = (d.src, d.mac)
        pending = self._pending.get(key)
        chain = (d.core, d.nss)
        if pending is not None and (pending.frame.seq != d.seq or chain in pending.chains
                                    or pending.frame.n_sub != d.nfft or pending.frame.chanspec != d.chanspec.raw):
            out.append(self._close(key))
            pending = None
        if pending is None:
            self._start(key, d)
            pending = self._pending[key]
            while len(self._pending) > self.max_pending:
                out.append(self._close(next(iter(self._pending))))
        frame = pending.frame
        _fftshift_into(frame.csi[:, d.core, d.nss], d.csi)
        frame.valid[d.core, d.nss] = True
        frame.n_datagrams += 1
        pending.chains.add(chain)
        expected = self._expected_for(key)
        if expected is not None and expected <= pending.chains:
            out.append(self._close(key))
        return out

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


def assemble(datagrams: Iterable[Datagram], **kwargs) -> Iterator[Frame]:
    """Assemble a finite datagram sequence into frames, honouring the timeout in datagram time."""
    asm = FrameAssembler(**kwargs)
    for d in datagrams:
        yield from asm.poll(d.t)
        yield from asm.push(d)
    yield from asm.flush()
