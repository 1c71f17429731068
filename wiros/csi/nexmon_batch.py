"""Vectorised decode of many nexmon payloads at once (captures): columnar output, bad datagrams counted by reason.

:func:`validate_batch` parses and validates the headers of a whole capture (exactly as
:func:`wiros.csi.nexmon.decode_datagram` does, with the same drop reasons) and leaves the CSI words packed in the
capture buffer (:class:`PackedBatch`); :func:`decode_batch` also unpacks them (:class:`DatagramBatch`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import partial
from typing import TYPE_CHECKING, cast

import numpy as np

from wiros.csi.channels import decode_chanspec
from wiros.csi.errors import (BadChanspec, BadCoreStream, BadMagic, LengthMismatch, OversizedDatagram,
                              TruncatedDatagram, UnknownChip)
from wiros.csi.nexmon import HEADER_BYTES, MAX_PAYLOAD_BYTES, Datagram, chip_name, mac_to_str, unpack_words

if TYPE_CHECKING:
    from wiros.csi.pcap import UdpRecords
    from wiros.csi.udp_slots import Received


@dataclass
class _HeaderColumns:
    """The per-datagram header columns shared by :class:`DatagramBatch` and :class:`PackedBatch`."""

    t: np.ndarray
    src: np.ndarray          # str
    mac: np.ndarray          # str
    seq: np.ndarray
    core: np.ndarray
    nss: np.ndarray
    chanspec: np.ndarray
    chan: np.ndarray
    bw_mhz: np.ndarray
    chip: np.ndarray         # str
    rssi_dbm: np.ndarray     # float, NaN = not carried
    fc: np.ndarray


@dataclass
class DatagramBatch(_HeaderColumns):
    """Columnar decode of many datagrams of one bandwidth. Row i is one datagram; ``csi`` is (M, nfft), firmware
    order. ``rssi_dbm`` is NaN where the old header format carries none."""

    csi: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def datagram(self, i: int) -> Datagram:
        rssi = None if np.isnan(self.rssi_dbm[i]) else int(self.rssi_dbm[i])
        fc = None if rssi is None else int(self.fc[i])
        return Datagram(str(self.mac[i]), int(self.seq[i]), int(self.core[i]), int(self.nss[i]),
                        decode_chanspec(int(self.chanspec[i])), str(self.chip[i]), rssi, fc, self.csi[i],
                        float(self.t[i]), str(self.src[i]))

    def __iter__(self):
        return (self.datagram(i) for i in range(len(self)))


_HDR_DTYPE = np.dtype([("m0", "u1"), ("m1", "u1"), ("rssi", "i1"), ("fc", "u1"), ("mac", "V6"), ("seq", "<u2"),
                       ("csiconf", "<u2"), ("chanspec", "<u2"), ("chip", "<u2")])


@dataclass
class PackedBatch(_HeaderColumns):
    """Validated datagrams of one bandwidth whose CSI is still packed: every column of :class:`DatagramBatch` but
    ``csi``, which :meth:`unpack` (all rows) or :meth:`iter_csi` (in chunks, one reused buffer) decode on demand."""

    nfft: int
    autoscale: bool
    chip_names: tuple[str, ...]  # the distinct values of ``chip``
    index: np.ndarray        # each row's position in the decoded input
    gather: Callable[[np.ndarray], np.ndarray]  # input positions -> their CSI words, (k, nfft) uint32

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def csi(self, start: int = 0, stop: int | None = None, *, out: np.ndarray | None = None) -> np.ndarray:
        """CSI of rows ``start:stop``, (rows, nfft) complex128 firmware order, written into ``out`` if given."""
        rows = slice(start, len(self) if stop is None else stop)
        words = self.gather(self.index[rows])
        if len(self.chip_names) == 1:
            return unpack_words(words, self.chip_names[0], self.autoscale, out=out)
        csi = np.empty(words.shape, dtype=np.complex128) if out is None else out
        chips = self.chip[rows]
        for name in self.chip_names:
            sel = chips == name
            csi[sel] = unpack_words(words[sel], name, self.autoscale)
        return csi

    def iter_csi(self, rows_per_chunk: int = 512) -> Iterator[np.ndarray]:
        """The CSI of every row, ``rows_per_chunk`` rows at a time. Each chunk is a view of ONE buffer that the
        next chunk overwrites: use (or copy) it before advancing."""
        buffer = np.empty((min(rows_per_chunk, len(self)), self.nfft), dtype=np.complex128)
        for start in range(0, len(self), rows_per_chunk):
            stop = min(start + rows_per_chunk, len(self))
            yield self.csi(start, stop, out=buffer[:stop - start])

    def unpack(self) -> DatagramBatch:
        """The :class:`DatagramBatch` of these rows, CSI decoded."""
        return DatagramBatch(self.t, self.src, self.mac, self.seq, self.core, self.nss, self.chanspec, self.chan,
                             self.bw_mhz, self.chip, self.rssi_dbm, self.fc, self.csi())


def decode_batch(payloads: "list[bytes] | UdpRecords | Received", t: np.ndarray | None = None, src: list[str] | None = None,
                 *, chip: str | None = None, autoscale: bool = False
                 ) -> tuple[dict[int, DatagramBatch], dict[str, int]]:
    """Decode many payloads at once: a list of ``bytes`` (with optional times and sources) or the
    :class:`~wiros.csi.pcap.UdpRecords` of a capture. Returns ``({nfft: batch}, drops_by_reason)``; row order within
    a batch follows the input order. Datagrams are validated exactly as :func:`decode_datagram` does."""
    packed, drops = validate_batch(payloads, t, src, chip=chip, autoscale=autoscale)
    return {nfft: batch.unpack() for nfft, batch in packed.items()}, drops


def validate_batch(payloads: "list[bytes] | UdpRecords | Received", t: np.ndarray | None = None, src: list[str] | None = None,
                   *, chip: str | None = None, autoscale: bool = False
                   ) -> tuple[dict[int, PackedBatch], dict[str, int]]:
    """:func:`decode_batch` without decoding the CSI: the headers are parsed and validated (same drops), the CSI
    words stay in ``payloads`` until the returned batches unpack them. ``payloads`` must outlive the batches."""
    if hasattr(payloads, "rows"):  # UdpRecords: gather straight from the capture buffer
        records = cast("UdpRecords", payloads)
        n = len(records)
        t, src_arr, lengths = records.t, np.asarray(records.src, dtype=object), records.length

        def gather(idx: np.ndarray, width: int, skip: int = 0) -> np.ndarray:
            return records.rows(idx, width, skip)
    else:
        n = len(payloads)
        t = np.zeros(n) if t is None else np.asarray(t, dtype=float)
        src_arr = np.asarray(src if src is not None else [""] * n, dtype=object)
        lengths = np.fromiter((len(p) for p in payloads), dtype=np.int64, count=n)

        def gather(idx: np.ndarray, width: int, skip: int = 0) -> np.ndarray:
            joined = np.frombuffer(b"".join(payloads[i][skip:skip + width] for i in idx), dtype=np.uint8)
            return joined.reshape(idx.size, width)
    drops: dict[str, int] = {}
    out: dict[int, PackedBatch] = {}

    def drop(reason: str, count: int | np.integer) -> None:
        if count:
            drops[reason] = drops.get(reason, 0) + int(count)

    drop(TruncatedDatagram.reason, np.count_nonzero(lengths < HEADER_BYTES + 256))
    drop(OversizedDatagram.reason, np.count_nonzero(lengths > MAX_PAYLOAD_BYTES))
    for length in _distinct(lengths[(lengths >= HEADER_BYTES + 256) & (lengths <= MAX_PAYLOAD_BYTES)]):
        idx = np.flatnonzero(lengths == length)
        hdr = gather(idx, HEADER_BYTES).view(_HDR_DTYPE)[:, 0]
        ok = (hdr["m0"] == 0x11) & (hdr["m1"] == 0x11)
        drop(BadMagic.reason, np.count_nonzero(~ok))
        bw = np.zeros(idx.size, dtype=np.int64)
        chan = np.zeros(idx.size, dtype=np.int64)
        for value in _distinct(hdr["chanspec"][ok]):
            rows = ok & (hdr["chanspec"] == value)
            try:
                cs = decode_chanspec(int(value))
            except BadChanspec:
                drop(BadChanspec.reason, np.count_nonzero(rows))
                ok &= ~rows
                continue
            bw[rows], chan[rows] = cs.bw_mhz, cs.centre_channel
        words_per_row = (int(length) - HEADER_BYTES) // 4
        fits = ((int(length) - HEADER_BYTES) % 4 == 0) & (bw > 0)
        fits &= np.where(bw > 0, np.rint(bw * 3.2).astype(np.int64) == words_per_row, False)
        drop(LengthMismatch.reason, np.count_nonzero(ok & ~fits))
        ok &= fits
        chips = np.empty(idx.size, dtype=object)
        for value in _distinct(hdr["chip"][ok]):
            rows = ok & (hdr["chip"] == value)
            try:
                chips[rows] = chip_name(int(value), chip)
            except UnknownChip:
                drop(UnknownChip.reason, np.count_nonzero(rows))
                ok &= ~rows
        is4366 = chips == "4366c0"
        conf = np.where(is4366, hdr["csiconf"] >> 8, hdr["csiconf"] & 0x3F).astype(np.int64)
        core, nss = conf & 0x7, (conf >> 3) & 0x7
        good_cs = (core <= 3) & (nss <= 3)
        drop(BadCoreStream.reason, np.count_nonzero(ok & ~good_cs))
        ok &= good_cs
        if not ok.any():
            continue
        rows = np.flatnonzero(ok)
        chip_names = tuple(sorted({chip_name(int(v), chip) for v in _distinct(hdr["chip"][rows])}))
        h = hdr[rows]
        new_format = ~((h["rssi"] == 0x11) & (h["fc"] == 0x11))
        macs = _mac_strings(h["mac"])
        # a valid row's length fixes its nfft (18 + 4 * nfft bytes), so each nfft comes from one length only
        out[words_per_row] = PackedBatch(
            t[idx[rows]], src_arr[idx[rows]], macs, h["seq"].astype(np.int64), core[rows], nss[rows],
            h["chanspec"].astype(np.int64), chan[rows], bw[rows], chips[rows],
            np.where(new_format, h["rssi"].astype(float), np.nan), h["fc"].astype(np.int64), words_per_row,
            autoscale, chip_names, idx[rows], partial(_gather_words, gather, words_per_row))
    return out, drops


_SMALL_ROWS = 1024  # below this many rows a Python set beats the array passes (a live wake-up, not a capture)


def _distinct(values: np.ndarray) -> np.ndarray:
    """Sorted distinct values of small non-negative integers (lengths, chanspecs, chip ids). ``np.unique`` would
    do, but in numpy 2 it imports numpy.ma (~30 ms of a ~0.8 s ``wiros decode``); a bincount over 16-bit values
    costs ~20 us, so short arrays go through a set."""
    if values.size < _SMALL_ROWS:
        return np.array(sorted(set(values.tolist())), dtype=np.intp)
    return np.flatnonzero(np.bincount(values.astype(np.intp, copy=False)))


def _mac_strings(fields: np.ndarray) -> np.ndarray:
    """The 6-byte MAC fields as ``"aa:bb:.."`` strings (an object array), each distinct MAC formatted once."""
    keys = _mac_keys(fields)
    if keys.size < _SMALL_ROWS:
        key_list = keys.tolist()
        names = {k: mac_to_str(k.to_bytes(8, "little")[:6]) for k in set(key_list)}
        return np.array([names[k] for k in key_list], dtype=object)
    unique_macs, mac_index = np.unique(keys, return_inverse=True)
    return np.array([mac_to_str(int(m).to_bytes(8, "little")[:6]) for m in unique_macs], dtype=object)[mac_index]


def _mac_keys(macs: np.ndarray) -> np.ndarray:
    """6-byte MAC fields as uint64 keys (little-endian, zero-padded): an integer sort instead of a bytes sort."""
    keys = np.zeros(macs.shape[0], dtype="<u8")
    keys.view(np.uint8).reshape(-1, 8)[:, :6] = np.ascontiguousarray(macs).view(np.uint8).reshape(-1, 6)
    return keys


def _gather_words(gather: Callable[..., np.ndarray], nfft: int, index: np.ndarray) -> np.ndarray:
    return gather(index, 4 * nfft, HEADER_BYTES).view("<u4")


__all__ = ["DatagramBatch", "PackedBatch", "decode_batch", "validate_batch"]
