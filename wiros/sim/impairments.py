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
from dataclasses import dataclass, replace
from functools import lru_cache
from typing import Iterable

import numpy as np

from wiros.csi.channels import (SUBCARRIER_SPACING_HZ, phy_status_k, subband_rotation, subcarrier_frequencies_hz,
                                subcarrier_layout)
from wiros.csi.nexmon import unpack_words
from wiros.errors import ParameterError
from wiros.mapping import check_keys, field_names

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
        names = field_names(cls)
        check_keys(d, names | {"all"}, lambda unknown, _: ParameterError(
            f"unknown impairment settings {sorted(unknown)}; known: {sorted(names)}"))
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

    def factor(self, freqs_hz: np.ndarray, t: float | np.ndarray = 0.0) -> np.ndarray:
        """Unit-modulus factors (K, n_chains) at absolute frequencies ``freqs_hz``; (F, K, n_chains) for times
        ``t`` of shape (F,)."""
        f = np.asarray(freqs_hz, dtype=float)[:, None]
        tt = np.asarray(t, dtype=float)[..., None, None]                       # (F, 1, 1) or (1, 1)
        return np.exp(1j * (self.phase_rad + self.drift_rad_s * tt) - 2j * np.pi * f * self.delay_s[None, :])

    def to_dict(self) -> dict:
        return {"phase_rad": self.phase_rad.tolist(), "delay_s": self.delay_s.tolist(),
                "drift_rad_s": self.drift_rad_s.tolist()}


@dataclass
class FrameDraws:
    """The random numbers of F frames: sampling-time offset ``sto_s``, common phase ``phase_rad``, standard complex
    ``noise`` (F, nfft, n_rx, n_tx; real and imaginary parts unit-variance normals), AGC jitter and RSSI reporting
    normals ``agc_z``/``rssi_z``, and the 12 random ``phy_status`` bytes. Unused draws stay zero."""

    sto_s: np.ndarray
    phase_rad: np.ndarray
    noise: np.ndarray
    agc_z: np.ndarray
    rssi_z: np.ndarray
    phy_status: np.ndarray

    @classmethod
    def empty(cls, n: int, shape: tuple[int, ...]) -> "FrameDraws":
        return cls(np.zeros(n), np.zeros(n), np.zeros((n,) + tuple(shape), dtype=complex), np.zeros(n), np.zeros(n),
                   np.zeros((n, 12), dtype=np.uint8))


@lru_cache(maxsize=None)
def _layout_k(bw_mhz: int) -> np.ndarray:
    return subcarrier_layout(bw_mhz).k


@lru_cache(maxsize=None)
def _rotation(bw_mhz: int) -> np.ndarray:
    r = subband_rotation(bw_mhz)
    r.setflags(write=False)
    return r


@lru_cache(maxsize=None)
def _freqs(centre_channel: int, bw_mhz: int) -> np.ndarray:
    f = subcarrier_frequencies_hz(centre_channel, bw_mhz)
    f.setflags(write=False)
    return f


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
        self.generation = 0          # bumped by every reset (lets callers know cached frames went stale)
        self._offsets: dict[tuple, ChainOffsets] = {}
        self._nulls: dict[int, np.ndarray] = {}
        self._factors: dict[tuple, tuple[ChainOffsets, np.ndarray]] = {}

    # per-chain offsets -----------------------------------------------------------------------------------------
    def reset(self, radio_id: str) -> None:
        """Simulate a reboot of ``radio_id``: its per-chain offsets are re-drawn on every channel."""
        self._resets[radio_id] = self._resets.get(radio_id, 0) + 1
        self._offsets = {k: v for k, v in self._offsets.items() if k[0] != radio_id}
        self.generation += 1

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
        return np.random.Generator(np.random.PCG64(_seed(self.seed, "frame", *key)))   # == default_rng(seed)

    def phy_status_bytes(self, rng: np.random.Generator, rssi_dbm: int) -> bytes:
        """12 plausible PhyRxStatus bytes (frame type, RSSI and gain fields; the rest random)."""
        raw = bytearray(rng.integers(0, 256, 12, dtype=np.uint8).tobytes())
        raw[0] = 0x02
        raw[6] = int(rssi_dbm) & 0xFF
        return bytes(raw)

    def rssi_dbm(self, rx_power_mw: float, rng: np.random.Generator) -> int:
        """Reported RSSI: received power in dBm (+ reporting noise), rounded and clipped to int8."""
        z = rng.standard_normal() if self.config.rssi_sigma_db > 0 else 0.0
        return int(self.rssi_from_draws(np.array([rx_power_mw]), np.array([z]))[0])

    def rssi_from_draws(self, rx_power_mw: np.ndarray, rssi_z: np.ndarray) -> np.ndarray:
        """:meth:`rssi_dbm` of many frames from their standard-normal reporting draws (int64 array)."""
        p = 10 * np.log10(np.maximum(rx_power_mw, 1e-30))
        if self.config.rssi_sigma_db > 0:
            p = p + self.config.rssi_sigma_db * rssi_z
        return np.clip(np.round(p), -127, 0).astype(np.int64)

    def draw_frames(self, rngs: Iterable[np.random.Generator], shape: tuple[int, int, int]) -> FrameDraws:
        """Every random number of a batch of frames, one generator per frame (see :func:`FrameDraws`).

        Each generator is consumed in the order of the single-frame calls (:meth:`apply`, then :meth:`rssi_dbm`,
        then :meth:`phy_status_bytes`), so a frame's draws do not depend on the batch it is generated in."""
        rngs = list(rngs)
        n, c = len(rngs), self.config
        draws = FrameDraws.empty(n, shape)
        noise = draws.noise.view(np.float64).reshape((n,) + shape + (2,)) if c.noise else None
        for i, rng in enumerate(rngs):
            self._draw_apply(rng, draws, i, noise)
            if c.rssi_sigma_db > 0:
                draws.rssi_z[i] = rng.standard_normal()
            if c.phy_status:
                draws.phy_status[i] = rng.integers(0, 256, 12, dtype=np.uint8)
        return draws

    def _draw_apply(self, rng: np.random.Generator, draws: FrameDraws, i: int, noise: np.ndarray | None) -> None:
        c = self.config
        if c.sto or c.common_phase:
            draws.sto_s[i] = rng.uniform(0.0, c.sto_max_s) if c.sto else 0.0
            draws.phase_rad[i] = rng.uniform(-np.pi, np.pi) if c.common_phase else 0.0
        if noise is not None:
            rng.standard_normal(out=noise[i])
        if c.agc and c.agc_jitter_db > 0:
            draws.agc_z[i] = rng.standard_normal()

    def apply(self, h_clean: np.ndarray, *, tx_power_dbm: float, noise_figure_db: float, rx_offsets: ChainOffsets,
              tx_offsets: ChainOffsets | None, centre_channel: int, bw_mhz: int, t: float,
              rng: np.random.Generator) -> tuple[np.ndarray, float]:
        """Impaired CSI and the received signal power in mW, for a clean ``h_clean`` (nfft, n_rx, n_tx)."""
        draws = FrameDraws.empty(1, h_clean.shape)
        noise = draws.noise.view(np.float64).reshape((1,) + h_clean.shape + (2,)) if self.config.noise else None
        self._draw_apply(rng, draws, 0, noise)
        h, p = self.apply_batch(np.transpose(h_clean, (1, 2, 0))[None], tx_power_dbm=tx_power_dbm,
                                noise_figure_db=noise_figure_db, rx_offsets=rx_offsets, tx_offsets=tx_offsets,
                                centre_channel=centre_channel, bw_mhz=bw_mhz, t=np.array([t]), draws=draws)
        return np.ascontiguousarray(h[0].transpose(2, 0, 1)), float(p[0])

    def apply_batch(self, h_clean: np.ndarray, *, tx_power_dbm: float, noise_figure_db: float,
                    rx_offsets: ChainOffsets, tx_offsets: ChainOffsets | None, centre_channel: int, bw_mhz: int,
                    t: np.ndarray, draws: FrameDraws) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`apply` for F frames of one link at times ``t`` (F,), in chain-major layout: ``h_clean`` is
        (F, n_rx, n_tx, nfft), or (1, ...) when all frames share one clean channel; returns the impaired CSI
        (F, n_rx, n_tx, nfft) and the received powers (F,). Consumes ``draws`` (its noise is scaled in place)."""
        c = self.config
        n = len(t)
        _, n_rx, n_tx, nfft = h_clean.shape
        amp = math.sqrt(10 ** (tx_power_dbm / 10))
        sq = np.ascontiguousarray(h_clean).view(np.float64).reshape(h_clean.shape[0], -1)
        rx_power_mw = np.broadcast_to(amp * amp * np.einsum("ij,ij->i", sq, sq) / (nfft * n_rx * n_tx), (n,))
        factor: float | np.ndarray = amp               # transmit amplitude and per-chain offsets, (.., M, N, K)
        if c.chain_offsets:
            rx_f = self._chain_factor(rx_offsets, centre_channel, bw_mhz, t)[..., :n_rx, :]
            factor = factor * rx_f[..., :, None, :]
            if tx_offsets is not None:
                tx_f = self._chain_factor(tx_offsets, centre_channel, bw_mhz, t)[..., :n_tx, :]
                factor = factor * tx_f[..., None, :, :]
        h = h_clean * factor                                                       # a new array
        if c.sto or c.common_phase:
            k = _layout_k(bw_mhz)
            sto = np.exp(1j * draws.phase_rad[:, None] - 2j * np.pi * SUBCARRIER_SPACING_HZ * draws.sto_s[:, None] * k)
            h = np.multiply(h, sto[:, None, None, :], out=h if h.shape[0] == n else None)
        elif h.shape[0] != n:
            h = np.repeat(h, n, axis=0)
        if c.zero_nulls:
            h[..., self._null_index(bw_mhz)] = 0.0
        if c.noise:
            sigma2 = noise_power_mw(bw_mhz, noise_figure_db, c.noise_temperature_k)
            w = draws.noise                                                    # (F, K, M, N): draw order
            w *= math.sqrt(sigma2 / 2)
            h += w.transpose(0, 2, 3, 1)
        sq = h.view(np.float64).reshape(n, -1)
        rms = np.sqrt(np.einsum("ij,ij->i", sq, sq) / (nfft * n_rx * n_tx))
        gain = np.where(rms > 0, c.agc_target / np.where(rms > 0, rms, 1.0), 1.0)
        if c.agc and c.agc_jitter_db > 0:
            gain = gain * 10 ** (c.agc_jitter_db * draws.agc_z / 20)
        post = gain[:, None] * (_rotation(bw_mhz)[None, :] if c.subband_rotation else 1.0)
        h *= np.broadcast_to(post, (n, nfft))[:, None, None, :]
        return h, rx_power_mw

    def _chain_factor(self, offsets: ChainOffsets, centre_channel: int, bw_mhz: int, t: np.ndarray) -> np.ndarray:
        """``offsets.factor`` in chain-major layout: (n, K), or (F, n, K) when the offsets drift; the static ones
        are cached (per offsets object, so a reset, which draws new objects, misses the cache)."""
        freqs = _freqs(centre_channel, bw_mhz)
        if np.any(offsets.drift_rad_s):
            return np.swapaxes(offsets.factor(freqs, np.asarray(t, dtype=float)), -1, -2)
        key = (id(offsets), centre_channel, bw_mhz)
        got = self._factors.get(key)
        if got is None or got[0] is not offsets:
            if len(self._factors) >= 256:
                self._factors.clear()
            got = self._factors[key] = (offsets, np.ascontiguousarray(offsets.factor(freqs, 0.0).T))
        return got[1]

    @staticmethod
    def phy_status_from_draws(raw: np.ndarray, rssi_dbm: np.ndarray) -> np.ndarray:
        """:meth:`phy_status_bytes` of many frames (F, 12) uint8 from their random bytes (F, 12)."""
        out = np.array(raw, dtype=np.uint8)
        out[:, 0] = 0x02
        out[:, 6] = np.asarray(rssi_dbm).astype(np.int64) & 0xFF
        return out

    @staticmethod
    def overwrite_phy_status_batch(h: np.ndarray, bw_mhz: int, status: np.ndarray) -> np.ndarray:
        """:meth:`overwrite_phy_status` of F chain-major frames (F, n_rx, n_tx, nfft) with their status bytes
        (F, 12), in place."""
        words = np.ascontiguousarray(status, dtype=np.uint8).view("<u4")               # (F, 3)
        h[..., phy_status_k(bw_mhz) + h.shape[-1] // 2] = unpack_words(words, "4366c0")[:, None, None, :]
        return h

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


__all__ = ["ChainOffsets", "FrameDraws", "ImpairmentConfig", "Impairments", "noise_power_mw"]
