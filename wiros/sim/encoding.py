"""Simulated frames to real bcm4366c0 nexmon payloads (new header format, with RSSI), one per (rx chain, stream).

The CSI of each datagram is the fftshifted column ``csi[:, core, nss]`` put back into firmware order
(``np.fft.ifftshift``: index 0 = DC) and packed with :func:`wiros.csi.nexmon.pack_words_4366c0`; the header is the
one :func:`wiros.csi.nexmon.encode_datagram_4366c0` writes. :func:`encode_frames` packs every column of a batch of
frames in one call and builds all headers as one numpy structured array.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from wiros.csi.nexmon import HEADER_BYTES, mac_to_bytes, pack_words_4366c0

DATAGRAM_SPACING_S = 1e-5   # receive-time spacing of the datagrams of one frame (keeps their order in captures)
CHIP_ID_4366C0 = 0x006A
CHUNK_FRAMES = 4            # frames packed per pass: the packer's temporaries stay in cache (2x faster than 32)

_HEADER = np.dtype([("magic", "<u2"), ("rssi", "i1"), ("fc", "u1"), ("mac", "u1", (6,)), ("seq", "<u2"),
                    ("csiconf", "<u2"), ("chanspec", "<u2"), ("chip", "<u2")])
assert _HEADER.itemsize == HEADER_BYTES


def _chains(n: int, wanted: Iterable[int] | None) -> np.ndarray:
    return np.arange(n) if wanted is None else np.array([c for c in wanted if c < n], dtype=int)


def encode_frames(csi: np.ndarray, *, mac: str, seq: np.ndarray, chanspec: int, rssi_dbm: np.ndarray,
                  phy_status: np.ndarray | None = None, cores: Iterable[int] | None = None,
                  streams: Iterable[int] | None = None) -> list[bytes]:
    """Payloads of F frames of one transmitter, frame by frame and within a frame in firmware order (core outer,
    stream inner). ``csi`` is chain-major and fftshifted: (F, n_rx, n_streams, nfft).

    ``seq`` and ``rssi_dbm`` are per frame (F,); ``phy_status`` (F, 12) uint8 overwrites the status words;
    ``cores``/``streams`` restrict the chains (the router's core and NSS masks), chains beyond the array skipped.
    """
    n_frames, n_rx, n_tx, nfft = csi.shape
    core_i, nss_i = _chains(n_rx, cores), _chains(n_tx, streams)
    n_c, n_s = core_i.size, nss_i.size
    width = HEADER_BYTES + 4 * nfft
    out = np.empty((n_frames, n_c, n_s, width), dtype=np.uint8)
    if out.size == 0:
        return []
    hdr = np.zeros((n_frames, n_c, n_s), dtype=_HEADER)
    hdr["magic"] = 0x1111
    hdr["rssi"] = np.clip(np.asarray(rssi_dbm), -128, 127).astype(np.int8)[:, None, None]
    hdr["mac"] = np.frombuffer(mac_to_bytes(mac), dtype=np.uint8)
    hdr["seq"] = (np.asarray(seq).astype(np.int64) & 0xFFFF)[:, None, None]
    hdr["csiconf"] = ((nss_i[None, :] << 3 | core_i[:, None]) << 8)[None]
    hdr["chanspec"] = chanspec
    hdr["chip"] = CHIP_ID_4366C0
    out[..., :HEADER_BYTES] = hdr.view(np.uint8).reshape(n_frames, n_c, n_s, HEADER_BYTES)
    if n_c != n_rx or n_s != n_tx:
        csi = csi[:, core_i][:, :, nss_i]
    half = nfft // 2                    # firmware order: ifftshift, i.e. the upper half (DC first), then the lower
    cols = np.empty((min(CHUNK_FRAMES, n_frames), n_c, n_s, nfft), dtype=complex)
    for s in range(0, n_frames, CHUNK_FRAMES):
        chunk = csi[s:s + CHUNK_FRAMES]
        c = cols[:len(chunk)]
        c[..., :nfft - half], c[..., nfft - half:] = chunk[..., half:], chunk[..., :half]
        words = np.ascontiguousarray(pack_words_4366c0(c), dtype="<u4")
        out[s:s + CHUNK_FRAMES, ..., HEADER_BYTES:] = words.view(np.uint8).reshape(words.shape[:3] + (4 * nfft,))
    if phy_status is not None:
        start = HEADER_BYTES + 4 * (28 if nfft == 64 else 0)
        out[..., start:start + 12] = np.asarray(phy_status, dtype=np.uint8)[:, None, None, :]
    buf = out.tobytes()
    return [buf[i:i + width] for i in range(0, len(buf), width)]


def frame_payloads(csi: np.ndarray, *, mac: str, seq: int, chanspec: int, rssi_dbm: int,
                   phy_status: bytes | None = None, cores: Iterable[int] | None = None,
                   streams: Iterable[int] | None = None) -> list[tuple[int, int, bytes]]:
    """``[(core, nss, payload)]`` in firmware order (core outer, stream inner) for ``csi`` (nfft, n_rx, n_streams).

    ``cores``/``streams`` restrict the chains (the router's core and NSS masks); chains beyond the array are skipped.
    """
    _, n_rx, n_tx = csi.shape
    core_i, nss_i = _chains(n_rx, cores), _chains(n_tx, streams)
    status = None
    if phy_status is not None:
        status = np.frombuffer(phy_status[:12].ljust(12, b"\0"), dtype=np.uint8)[None]
    payloads = encode_frames(np.transpose(csi, (1, 2, 0))[None], mac=mac, seq=np.array([seq]), chanspec=chanspec,
                             rssi_dbm=np.array([rssi_dbm]), phy_status=status, cores=core_i, streams=nss_i)
    return [(int(c), int(n), p) for (c, n), p in zip(((c, n) for c in core_i for n in nss_i), payloads)]


def mask_bits(mask: int) -> list[int]:
    """Indices of the set bits of a 4-bit core/NSS mask."""
    return [i for i in range(4) if (int(mask) >> i) & 1]


__all__ = ["DATAGRAM_SPACING_S", "encode_frames", "frame_payloads", "mask_bits"]
