"""Simulated frames to real bcm4366c0 nexmon payloads (new header format, with RSSI), one per (rx chain, stream).

The CSI of each datagram is the fftshifted column ``csi[:, core, nss]`` put back into firmware order
(``np.fft.ifftshift``: index 0 = DC) and packed with :func:`wiros.csi.nexmon.encode_datagram_4366c0`.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from wiros.csi.nexmon import encode_datagram_4366c0

DATAGRAM_SPACING_S = 1e-5   # receive-time spacing of the datagrams of one frame (keeps their order in captures)


def frame_payloads(csi: np.ndarray, *, mac: str, seq: int, chanspec: int, rssi_dbm: int,
                   phy_status: bytes | None = None, cores: Iterable[int] | None = None,
                   streams: Iterable[int] | None = None) -> list[tuple[int, int, bytes]]:
    """``[(core, nss, payload)]`` in firmware order (core outer, stream inner) for ``csi`` (nfft, n_rx, n_streams).

    ``cores``/``streams`` restrict the chains (the router's core and NSS masks); chains beyond the array are skipped.
    """
    nfft, n_rx, n_tx = csi.shape
    cores = range(n_rx) if cores is None else [c for c in cores if c < n_rx]
    streams = list(range(n_tx) if streams is None else [s for s in streams if s < n_tx])
    raw = np.fft.ifftshift(csi, axes=0)
    rssi = int(np.clip(rssi_dbm, -128, 127))
    out = []
    for core in cores:
        for nss in streams:
            out.append((core, nss, encode_datagram_4366c0(raw[:, core, nss], mac=mac, seq=seq, core=core, nss=nss,
                                                          chanspec=chanspec, rssi_dbm=rssi, fc=0,
                                                          phy_status=phy_status)))
    return out


def mask_bits(mask: int) -> list[int]:
    """Indices of the set bits of a 4-bit core/NSS mask."""
    return [i for i in range(4) if (int(mask) >> i) & 1]


__all__ = ["DATAGRAM_SPACING_S", "frame_payloads", "mask_bits"]
