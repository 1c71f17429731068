"""The simulator engine's value types: a receiver's :class:`Tuning`, the :class:`SimFrame` it hears, a link's
:class:`GroundTruth` and a :class:`ScanResult`; and the cached channel-number and subcarrier-frequency helpers they
and :class:`~wiros.sim.engine.Simulator` share (``lru_cache``: the engine asks for the same few channels per frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from wiros.csi.channels import centre_channel, encode_chanspec, subcarrier_frequencies_hz
from wiros.sim.channel import PathArrays


@lru_cache(maxsize=None)
def cached_centre_channel(channel: int, bw_mhz: int) -> int:
    """:func:`wiros.csi.channels.centre_channel`, cached."""
    return centre_channel(channel, bw_mhz)


@lru_cache(maxsize=None)
def cached_chanspec(channel: int, bw_mhz: int) -> int:
    """:func:`wiros.csi.channels.encode_chanspec`, cached."""
    return encode_chanspec(channel, bw_mhz)


@lru_cache(maxsize=None)
def cached_subcarrier_frequencies_hz(centre: int, bw_mhz: int) -> np.ndarray:
    """:func:`wiros.csi.channels.subcarrier_frequencies_hz`, cached (read-only: every caller shares the array)."""
    f = subcarrier_frequencies_hz(centre, bw_mhz)
    f.setflags(write=False)
    return f


def nfft_half(bw_mhz: int) -> int:
    """Half the FFT size at ``bw_mhz`` (the index of the centre subcarrier in fftshifted order)."""
    return int(round(bw_mhz * 3.2)) // 2


@dataclass
class Tuning:
    """A receiver's configuration: control channel, bandwidth, core/NSS masks and MAC filter (empty: all)."""

    channel: int
    bw_mhz: int
    core_mask: int = 0xF
    nss_mask: int = 0xF
    mac_filter: tuple[str, ...] = ()

    @property
    def centre_channel(self) -> int:
        return cached_centre_channel(self.channel, self.bw_mhz)

    @property
    def chanspec(self) -> int:
        return cached_chanspec(self.channel, self.bw_mhz)


@dataclass
class SimFrame:
    """One frame heard by a receiver: ``csi`` (nfft, n_rx, n_streams) fftshifted, impairments applied."""

    t: float
    rx_id: str
    tx_id: str
    tx_mac: str
    csi: np.ndarray
    rssi_dbm: int
    seq: int
    chan: int               # centre channel
    bw_mhz: int
    chanspec: int
    phy_status: bytes | None = None


@dataclass(frozen=True)
class GroundTruth:
    """True geometry of one (receiver, transmitter) link at time t. Angles per :mod:`wiros.convention`."""

    t: float
    rx_pose: np.ndarray          # array pose x, y, yaw_rad
    tx_pose: np.ndarray
    aoa_rad: float               # LoS AoA in the rx array frame
    aod_rad: float               # LoS AoD in the tx array frame
    distance_m: float
    paths: PathArrays = field(repr=False)
    los_blocked_db: float = 0.0  # crossing loss of the direct path


@dataclass(frozen=True)
class ScanResult:
    """One BSS in a receiver's scan (for the virtual router's ``wl scanresults``)."""

    ssid: str
    bssid: str
    rssi_dbm: int
    noise_dbm: int
    channel: int
    bw_mhz: int

    @property
    def snr_db(self) -> int:
        return self.rssi_dbm - self.noise_dbm



__all__ = ["GroundTruth", "ScanResult", "SimFrame", "Tuning", "cached_centre_channel", "cached_chanspec",
           "cached_subcarrier_frequencies_hz", "nfft_half"]
