"""Hardware impairments of a Broadcom/nexmon CSI receiver, each switchable in :class:`ImpairmentConfig`.

Order applied to a clean channel ``H[k, m, n]`` (fftshifted, all nfft bins) by :meth:`Impairments.apply`:

1. scale by the transmit amplitude ``sqrt(P_tx_mW)`` (see Units below);
2. per-chain offsets (``chain_offsets``): receive chain m gets ``exp(j(φ_m + ω_m t) − j 2π f_k δ_m)`` (phase φ,
   thermal drift ω, cable delay δ) and transmit chain n of a MIMO transmitter gets its own. They are fixed per
   (radio, control channel, bandwidth) and re-drawn by :meth:`Impairments.reset` (a router reboot). These are the
   calibration target: :meth:`Impairments.chain_offsets` exposes the truth;
3. per-frame sampling-time offset ``exp(−j 2π Δf k τ_s)`` and common phase (``sto``), common to all chains;
4. thermal noise (``noise``): complex Gaussian of variance ``kTB·NF`` per (subcarrier, chain) at the receiver input;
5. AGC (``agc``): the frame is scaled so its RMS magnitude is ``agc_target`` (× a random gain jitter when on;
   exactly the target when off, an ideal AGC), which keeps the words in the firmware's float range;
6. guards and DC (``zero_nulls``): the firmware reports only the noise there;
7. Broadcom sub-band rotation (``subband_rotation``): multiply by :func:`wiros.csi.channels.subband_rotation`;
8. PHY-status words (``phy_status``): the first CSI words (raw 0-2; 28-30 at 20 MHz) carry 12 bytes of PhyRxStatus.
   :meth:`Impairments.phy_status_bytes` draws them (after :meth:`apply`, since they carry the RSSI); the encoder
   writes them and :meth:`Impairments.overwrite_phy_status` puts their decoded value into ``H``, so ``H`` is
   exactly what a decoder sees on those bins.

Units: gains are amplitudes such that the received power in mW of each (rx chain, stream) is ``P_tx_mW · |H|²``
averaged over subcarriers; the noise power in mW is ``k T B NF`` (``B`` = bw_mhz · 1e6) per (subcarrier, chain,
stream) element, so the per-element SNR equals the link-budget SNR.

Reproducible: every random draw comes from a numpy Generator seeded from (seed, purpose, radio, channel, bw, reset
count), so the per-chain offsets do not depend on the order in which frames are generated.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass, fields, replace

import numpy as np

from wiros.csi.channels import (SUBCARRIER_SPACING_HZ, phy_status_k, subband_rotation, subcarrier_frequencies_hz,
                                subcarrier_layout)
from wiros.csi.nexmon import unpack_words
from wiros.errors import ParameterError

BOLTZMANN_J_K = 1.380649e-23


@dataclass(frozen=True)
class ImpairmentConfig:
    """Switches and parameters of every impairment (see module docstring)."""

    chain_offsets: bool = True
    cable_delay_sigma_s: float = 0.3e-9
    drift_deg_per_hour: float = 0.0          # std of each chain's thermal phase drift rate
    sto: bool = True
    sto_max_s: float = 200e-9
    common_phase: bool = True
    noise: bool = True
    noise_temperature_k: float = 290.0
    agc: bool = True
    agc_target: float = 400.0
    agc_jitter_db: float = 1.0
    zero_nulls: bool = True
    subband_rotation: bool = True
    phy_status: bool = True
    rssi_sigma_db: float = 1.0

    @classmethod
    def from_dict(cls, d: dict) -> "ImpairmentConfig":
        names = {f.name for f in fields(cls)}
        unknown = set(d) - names - {"all"}
        if unknown:
            raise ParameterError(f"unknown impairment settings {sorted(unknown)}; known: {sorted(names)}")
        base = cls.none() if d.get("all") is False else cls()
        return replace(base, **{k: v for k, v in d.items() if k != "all"})

    @classmethod
    def none(cls) -> "ImpairmentConfig":
        """Every impairment off: noiseless, ideal AGC, no offsets, no rotation, no status words, exact RSSI."""
        return cls(chain_offsets=False, sto=False, common_phase=False, noise=False, agc=False, zero_nulls=False,
                   subband_rotation=False, phy_status=False, rssi_sigma_db=0.0)


@dataclass(frozen=True)
class ChainOffsets:
    """True per-chain hardware offsets of one radio on one (control channel, bw): at time t the chain factor is
    ``exp(j(phase_rad + drift_rad_s · t) − j 2π f δ)``."""

    phase_rad: np.ndarray
    delay_s: np.ndarray
    drift_rad_s: np.ndarray

    def factor(self, freqs_hz: np.ndarray, t: float = 0.0) -> np.ndarray:
        """Unit-modulus factors (K, n_chains) at absolute frequencies ``freqs_hz``."""
        f = np.asarray(freqs_hz, dtype=float)[:, None]
        return np.exp(1j * (self.phase_rad + self.drift_rad_s * t)[None, :] - 2j * np.pi * f * self.delay_s[None, :])

    def to_dict(self) -> dict:
        return {"phase_rad": self.phase_rad.tolist(), "delay_s": self.delay_s.tolist(),
                "drift_rad_s": self.drift_rad_s.tolist()}


def _seed(*parts: object) -> int:
    return zlib.crc32("|".join(str(p) for p in parts).encode())


def noise_power_mw(bw_mhz: int, noise_figure_db: float, temperature_k: float = 290.0) -> float:
    """Thermal noise power ``k T B · NF`` in mW over the channel bandwidth."""
    return BOLTZMANN_J_K * temperature_k * bw_mhz * 1e6 * 10 ** (noise_figure_db / 10) * 1e3


class Impairments:
    """Stateful impairment generator of one simulation (offset truth, reset counters, per-frame draws)."""

    def __init__(self, config: ImpairmentConfig | None = None, seed: int = 0) -> None:
        self.config = config or ImpairmentConfig()
        self.seed = int(seed)
        self._resets: dict[str, int] = {}
        self._offsets: dict[tuple, ChainOffsets] = {}
        self._nulls: dict[int, np.ndarray] = {}

    # per-chain offsets -----------------------------------------------------------------------------------------
    def reset(self, radio_id: str) -> None:
        """Simulate a reboot of ``radio_id``: its per-chain offsets are re-drawn on every channel."""
        self._resets[radio_id] = self._resets.get(radio_id, 0) + 1
        self._offsets = {k: v for k, v in self._offsets.items() if k[0] != radio_id}

    def reset_count(self, radio_id: str) -> int:
        return self._resets.get(radio_id, 0)

    def chain_offsets(self, radio_id: str, channel: int, bw_mhz: int, n_chains: int = 4) -> ChainOffsets:
        """The true offsets of ``radio_id`` on control ``channel``/``bw_mhz`` (zeros when chain offsets are off)."""
        key = (radio_id, int(channel), int(bw_mhz), int(n_chains))
        got = self._offsets.get(key)
        if got is None:
            c = self.config
            if not c.chain_offsets:
                z = np.zeros(n_chains)
                got = ChainOffsets(z, z.copy(), z.copy())
            else:
                rng = np.random.default_rng(_seed(self.seed, "chain", *key, self.reset_count(radio_id)))
                phase = rng.uniform(-np.pi, np.pi, n_chains)
                delay = rng.normal(0.0, c.cable_delay_sigma_s, n_chains)
                drift = rng.normal(0.0, math.radians(c.drift_deg_per_hour) / 3600.0, n_chains)
                got = ChainOffsets(phase, delay, drift)
            self._offsets[key] = got
        return got

    # per-frame -------------------------------------------------------------------------------------------------
    def frame_rng(self, *key: object) -> np.random.Generator:
        """The generator of one frame's random draws, keyed e.g. by (rx id, tx id, seq, t)."""
        return np.random.default_rng(_seed(self.seed, "frame", *key))

    def phy_status_bytes(self, rng: np.random.Generator, rssi_dbm: int) -> bytes:
        """12 plausible PhyRxStatus bytes (frame type, RSSI and gain fields; the rest random)."""
        raw = bytearray(rng.integers(0, 256, 12, dtype=np.uint8).tobytes())
        raw[0] = 0x02
        raw[6] = int(rssi_dbm) & 0xFF
        return bytes(raw)

    def rssi_dbm(self, rx_power_mw: float, rng: np.random.Generator) -> int:
        """Reported RSSI: received power in dBm (+ reporting noise), rounded and clipped to int8."""
        p = 10 * math.log10(max(rx_power_mw, 1e-30))
        if self.config.rssi_sigma_db > 0:
            p += self.config.rssi_sigma_db * rng.standard_normal()
        return int(np.clip(round(p), -127, 0))

    def apply(self, h_clean: np.ndarray, *, tx_power_dbm: float, noise_figure_db: float, rx_offsets: ChainOffsets,
              tx_offsets: ChainOffsets | None, centre_channel: int, bw_mhz: int, t: float,
              rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """Impaired CSI and the received signal power in mW, for a clean ``h_clean`` (nfft, n_rx, n_tx)."""
        c = self.config
        nfft, n_rx, n_tx = h_clean.shape
        h = h_clean * math.sqrt(10 ** (tx_power_dbm / 10))
        rx_power_mw = float(np.mean(np.abs(h) ** 2))   # per (subcarrier, rx chain, stream)
        freqs = subcarrier_frequencies_hz(centre_channel, bw_mhz)
        if c.chain_offsets:
            h = h * rx_offsets.factor(freqs, t)[:, :n_rx, None]
            if tx_offsets is not None:
                h = h * tx_offsets.factor(freqs, t)[:, None, :n_tx]
        if c.sto or c.common_phase:
            k = subcarrier_layout(bw_mhz).k
            tau = rng.uniform(0.0, c.sto_max_s) if c.sto else 0.0
            phi = rng.uniform(-np.pi, np.pi) if c.common_phase else 0.0
            h = h * np.exp(1j * phi - 2j * np.pi * SUBCARRIER_SPACING_HZ * tau * k)[:, None, None]
        if c.zero_nulls:
            h[self._null_index(bw_mhz)] = 0.0
        if c.noise:
            sigma2 = noise_power_mw(bw_mhz, noise_figure_db, c.noise_temperature_k)
            w = rng.standard_normal((nfft, n_rx, n_tx, 2)) @ np.array([1.0, 1j])
            h = h + math.sqrt(sigma2 / 2) * w
        rms = math.sqrt(float(np.mean(np.abs(h) ** 2)))
        gain = c.agc_target / rms if rms > 0 else 1.0
        if c.agc and c.agc_jitter_db > 0:
            gain *= 10 ** (c.agc_jitter_db * rng.standard_normal() / 20)
        h = h * gain
        if c.subband_rotation:
            h = h * subband_rotation(bw_mhz)[:, None, None]
        return h, rx_power_mw

    @staticmethod
    def overwrite_phy_status(h: np.ndarray, bw_mhz: int, status: bytes) -> np.ndarray:
        """Put the decoded value of the 12 status bytes into the status subcarriers of every chain (in place)."""
        words = np.frombuffer(status[:12].ljust(12, b"\0"), dtype="<u4")
        h[phy_status_k(bw_mhz) + h.shape[0] // 2] = unpack_words(words, "4366c0")[:, None, None]
        return h

    def _null_index(self, bw_mhz: int) -> np.ndarray:
        got = self._nulls.get(bw_mhz)
        if got is None:
            layout = subcarrier_layout(bw_mhz)
            got = self._nulls[bw_mhz] = layout.index(layout.null_k)
        return got


__all__ = ["ChainOffsets", "ImpairmentConfig", "Impairments", "noise_power_mw"]
