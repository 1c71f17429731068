"""Broadcom d11ac chanspecs, WiFi channel frequencies and the OFDM subcarrier model.

Chanspec bits: 0-7 channel (the *centre* channel for 40/80 MHz), 8-10 control sideband, 11-13 bandwidth code
(2 = 20, 3 = 40, 4 = 80, 5 = 160 MHz), 14-15 band (0 = 2.4 GHz, 3 = 5 GHz).

Subcarrier index k runs from ``-nfft/2`` to ``nfft/2 - 1`` (fftshifted order, index ``k + nfft/2``); the spacing is
312.5 kHz and ``nfft = 3.2 · bw_MHz``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from wiros.csi.errors import BadChanspec
from wiros.errors import ParameterError

SUBCARRIER_SPACING_HZ = 312_500.0
BW_CODE_TO_MHZ = {2: 20, 3: 40, 4: 80, 5: 160}
BW_MHZ_TO_CODE = {v: k for k, v in BW_CODE_TO_MHZ.items()}
SUPPORTED_BW_MHZ = (20, 40, 80)
BAND_2G, BAND_5G = 0x0000, 0xC000

# Regulatory control channels (world-wide union; the router applies its own country code).
CHANNELS_2G_20 = tuple(range(1, 14))
CHANNELS_5G_20 = (36, 40, 44, 48, 52, 56, 60, 64, 100, 104, 108, 112, 116, 120, 124, 128, 132, 136, 140, 144,
                  149, 153, 157, 161, 165)
_CENTRES_5G_40 = (38, 46, 54, 62, 102, 110, 118, 126, 134, 142, 151, 159)
_CENTRES_5G_80 = (42, 58, 106, 122, 138, 155)


@dataclass(frozen=True)
class Chanspec:
    """A decoded chanspec: centre channel, bandwidth and band."""

    raw: int
    centre_channel: int
    bw_mhz: int
    band_ghz: float
    sideband: int

    @property
    def nfft(self) -> int:
        return nfft_for_bw(self.bw_mhz)

    @property
    def control_channel(self) -> int:
        """The primary 20 MHz channel recovered from the sideband index."""
        half = {20: 0, 40: 2, 80: 6}[self.bw_mhz]
        return self.centre_channel - half + 4 * self.sideband


def nfft_for_bw(bw_mhz: int) -> int:
    if bw_mhz not in SUPPORTED_BW_MHZ:
        raise ParameterError(f"unsupported bandwidth {bw_mhz} MHz; supported: {SUPPORTED_BW_MHZ}")
    return int(round(bw_mhz * 3.2))


@lru_cache(maxsize=1024)
def decode_chanspec(raw: int) -> Chanspec:
    """Decode a d11ac chanspec; raises :class:`BadChanspec` for unsupported bandwidths, bands or channels."""
    raw = int(raw)
    channel = raw & 0xFF
    sideband = (raw >> 8) & 0x7
    bw_code = (raw >> 11) & 0x7
    band_bits = raw & 0xC000
    bw = BW_CODE_TO_MHZ.get(bw_code)
    if bw not in SUPPORTED_BW_MHZ:
        raise BadChanspec(f"chanspec 0x{raw:04x}: bandwidth code {bw_code} not in 20/40/80 MHz")
    if band_bits == BAND_2G:
        band = 2.4
        if not 1 <= channel <= 14:
            raise BadChanspec(f"chanspec 0x{raw:04x}: channel {channel} not a 2.4 GHz channel")
    elif band_bits == BAND_5G:
        band = 5.0
        if not 32 <= channel <= 177:
            raise BadChanspec(f"chanspec 0x{raw:04x}: channel {channel} not a 5 GHz channel")
    else:
        raise BadChanspec(f"chanspec 0x{raw:04x}: unknown band bits 0x{band_bits:04x}")
    return Chanspec(raw, channel, bw, band, sideband)


def centre_channel(control_channel: int, bw_mhz: int) -> int:
    """Centre channel of a control channel at a bandwidth (for 2.4 GHz 40 MHz the upper-sideband partner)."""
    validate_channel(control_channel, bw_mhz)
    if bw_mhz == 20:
        return control_channel
    if control_channel <= 14:
        return control_channel + 2 if control_channel <= 7 else control_channel - 2
    centres = _CENTRES_5G_40 if bw_mhz == 40 else _CENTRES_5G_80
    half = 2 if bw_mhz == 40 else 6
    for c in centres:
        if c - half <= control_channel <= c + half:
            return c
    raise ParameterError(f"channel {control_channel} has no {bw_mhz} MHz block")


def encode_chanspec(control_channel: int, bw_mhz: int) -> int:
    """The chanspec a Broadcom radio reports when tuned to ``control_channel``/``bw_mhz``."""
    centre = centre_channel(control_channel, bw_mhz)
    half = {20: 0, 40: 2, 80: 6}[bw_mhz]
    sideband = (control_channel - (centre - half)) // 4
    band = BAND_2G if control_channel <= 14 else BAND_5G
    return band | (BW_MHZ_TO_CODE[bw_mhz] << 11) | (sideband << 8) | centre


def valid_control_channels(bw_mhz: int) -> tuple[int, ...]:
    """Control channels allowed at a bandwidth (2.4 GHz supports 20 and 40 MHz, 5 GHz 20/40/80 MHz)."""
    if bw_mhz == 20:
        return CHANNELS_2G_20 + CHANNELS_5G_20
    if bw_mhz == 40:
        two_g = tuple(range(1, 14))
        five = tuple(c for c in CHANNELS_5G_20 if any(m - 2 <= c <= m + 2 for m in _CENTRES_5G_40))
        return two_g + five
    if bw_mhz == 80:
        return tuple(c for c in CHANNELS_5G_20 if any(m - 6 <= c <= m + 6 for m in _CENTRES_5G_80))
    raise ParameterError(f"unsupported bandwidth {bw_mhz} MHz; supported: {SUPPORTED_BW_MHZ}")


def validate_channel(control_channel: int, bw_mhz: int) -> None:
    """Raise :class:`ParameterError` unless ``control_channel`` is a regulatory channel at ``bw_mhz``."""
    if not isinstance(control_channel, (int, np.integer)) or isinstance(control_channel, bool):
        raise ParameterError(f"channel must be an integer, got {control_channel!r}")
    if control_channel not in valid_control_channels(bw_mhz):
        raise ParameterError(f"channel {control_channel} is not a valid control channel at {bw_mhz} MHz")


def channel_frequency_hz(channel: int) -> float:
    """Centre frequency of a channel number: 2407 + 5·ch MHz (2484 for ch 14) at 2.4 GHz, 5000 + 5·ch at 5 GHz."""
    channel = int(channel)
    if channel == 14:
        return 2484e6
    if 1 <= channel <= 13:
        return (2407.0 + 5.0 * channel) * 1e6
    if 32 <= channel <= 177:
        return (5000.0 + 5.0 * channel) * 1e6
    raise ParameterError(f"channel {channel} is not a 2.4 or 5 GHz WiFi channel")


@dataclass(frozen=True)
class SubcarrierLayout:
    """Subcarrier sets of one bandwidth (802.11n/ac): indices k in fftshifted order."""

    bw_mhz: int
    nfft: int
    k: np.ndarray          # all subcarrier indices, -nfft/2 .. nfft/2-1
    data_k: np.ndarray     # data subcarriers
    pilot_k: np.ndarray
    null_k: np.ndarray     # guards and DC

    def index(self, k: np.ndarray) -> np.ndarray:
        """Array index (fftshifted order) of subcarrier indices ``k``."""
        return np.asarray(k) + self.nfft // 2

    @property
    def data_index(self) -> np.ndarray:
        return self.index(self.data_k)

    def baseband_hz(self, k: np.ndarray | None = None) -> np.ndarray:
        return (self.k if k is None else np.asarray(k)) * SUBCARRIER_SPACING_HZ


_LAYOUT_SPEC = {  # bw: (edge of occupied band, pilots, DC half-width)
    20: (28, (7, 21), 0),
    40: (58, (11, 25, 53), 1),
    80: (122, (11, 39, 75, 103), 1),
}


@lru_cache(maxsize=None)
def subcarrier_layout(bw_mhz: int) -> SubcarrierLayout:
    """The subcarrier layout at 20/40/80 MHz (52 / 108 / 234 data subcarriers)."""
    nfft = nfft_for_bw(bw_mhz)
    edge, pilots, dc = _LAYOUT_SPEC[bw_mhz]
    k = np.arange(-nfft // 2, nfft // 2)
    pilot_k = np.array(sorted([-p for p in pilots] + list(pilots)))
    occupied = (np.abs(k) <= edge) & (np.abs(k) > dc)
    data = occupied & ~np.isin(k, pilot_k)
    for arr in (k, pilot_k):
        arr.setflags(write=False)
    return SubcarrierLayout(bw_mhz, nfft, k, k[data], pilot_k, k[~occupied])


def subcarrier_frequencies_hz(channel: int, bw_mhz: int, k: np.ndarray | None = None) -> np.ndarray:
    """Absolute frequencies of subcarriers ``k`` (default: all) of a centre channel."""
    layout = subcarrier_layout(bw_mhz)
    return channel_frequency_hz(channel) + layout.baseband_hz(k)


def phy_status_k(bw_mhz: int) -> np.ndarray:
    """Subcarriers whose CSI words the firmware overwrites with PhyRxStatus (raw words 0-2, or 28-30 at 20 MHz)."""
    nfft = nfft_for_bw(bw_mhz)
    raw = np.arange(28, 31) if bw_mhz == 20 else np.arange(0, 3)
    return np.where(raw >= nfft // 2, raw - nfft, raw)


def subband_rotation(bw_mhz: int) -> np.ndarray:
    """Per-subcarrier factor (fftshifted order) that Broadcom radios apply to raw CSI.

    At 80 MHz the lowest 20 MHz sub-band (k = -128..-65) comes out multiplied by -1, at 40 MHz the lower half
    (k = -64..-1) by +j; 20 MHz is untouched. :func:`correct_subband_rotation` divides it out.
    """
    nfft = nfft_for_bw(bw_mhz)
    factor = np.ones(nfft, dtype=complex)
    if bw_mhz == 80:
        factor[:64] = -1.0
    elif bw_mhz == 40:
        factor[:64] = 1j
    return factor


def correct_subband_rotation(csi: np.ndarray, bw_mhz: int) -> np.ndarray:
    """Undo the Broadcom sub-band rotation on fftshifted CSI whose first axis is the subcarrier axis."""
    rot = subband_rotation(bw_mhz)
    shape = (rot.size,) + (1,) * (np.ndim(csi) - 1)
    return np.asarray(csi) * np.conj(rot).reshape(shape)
