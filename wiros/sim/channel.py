"""Propagation paths and the wideband MIMO channel they produce.

The model (the plane-wave model of :mod:`wiros.convention`, applied at both ends of the link)::

    H[k, m, n] = Σ_p g_p · exp(−j 2π f_k τ_p) · a_rx(θ_p, f_k)[m] · a_tx(φ_p, f_k)[n]

with ``f_k`` the *absolute* frequency of subcarrier k, ``θ_p`` the AoA in the receive array frame and ``φ_p`` the AoD
in the transmit array frame (both counter-clockwise from the array's +x axis toward the other end of the path, i.e.
toward the last bounce point / first bounce point). ``H`` is in fftshifted subcarrier order (index 0 = subcarrier
``-nfft/2``) and covers **all** nfft bins: the guards and DC carry the same model (the physical channel exists there;
the engine decides what the firmware reports on them, see :mod:`wiros.sim.impairments`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.convention import SPEED_OF_LIGHT_M_S, unit_vector
from wiros.csi.channels import subcarrier_frequencies_hz
from wiros.errors import ParameterError


@dataclass(frozen=True)
class PropagationPath:
    """One specular path from a transmitter to a receiver.

    gain: complex amplitude (linear, relative to a 1 V transmit amplitude; includes spreading loss, reflection
    coefficients and obstacle losses). delay_s: propagation delay. aoa_rad: angle of arrival in the receive array
    frame. aod_rad: angle of departure in the transmit array frame. order: 0 line of sight, 1 or 2 reflections.
    """

    gain: complex
    delay_s: float
    aoa_rad: float
    aod_rad: float
    order: int = 0

    @property
    def length_m(self) -> float:
        return self.delay_s * SPEED_OF_LIGHT_M_S


@dataclass(frozen=True)
class PathArrays:
    """A set of paths as parallel arrays (the fast form the engine uses); all of shape (P,)."""

    gain: np.ndarray
    delay_s: np.ndarray
    aoa_rad: np.ndarray
    aod_rad: np.ndarray
    order: np.ndarray

    @classmethod
    def from_paths(cls, paths: Sequence[PropagationPath]) -> "PathArrays":
        return cls(np.array([p.gain for p in paths], dtype=complex),
                   np.array([p.delay_s for p in paths], dtype=float),
                   np.array([p.aoa_rad for p in paths], dtype=float),
                   np.array([p.aod_rad for p in paths], dtype=float),
                   np.array([p.order for p in paths], dtype=int))

    def to_paths(self) -> list[PropagationPath]:
        return [PropagationPath(complex(g), float(d), float(a), float(b), int(o))
                for g, d, a, b, o in zip(self.gain, self.delay_s, self.aoa_rad, self.aod_rad, self.order)]

    def __len__(self) -> int:
        return int(self.gain.shape[0])


@dataclass(frozen=True)
class PathBatch:
    """The paths of F frames of one link, stacked: ``gain``, ``delay_s``, ``aoa_rad``, ``aod_rad`` (F, P),
    ``order`` (P,), ``valid`` (F, P). Invalid entries have zero gain (and zero delay/angles), so they add nothing
    to a channel; the valid entries of row i, in column order, are frame i's paths. F may be 1 for a static link
    whose paths every frame shares."""

    gain: np.ndarray
    delay_s: np.ndarray
    aoa_rad: np.ndarray
    aod_rad: np.ndarray
    order: np.ndarray
    valid: np.ndarray

    @classmethod
    def from_arrays(cls, paths: PathArrays) -> "PathBatch":
        """A one-frame batch."""
        return cls(paths.gain[None], paths.delay_s[None], paths.aoa_rad[None], paths.aod_rad[None], paths.order,
                   np.ones((1, len(paths)), dtype=bool))

    def frame(self, i: int) -> PathArrays:
        """The paths of frame i (only its valid ones)."""
        v = self.valid[i]
        return PathArrays(self.gain[i, v], self.delay_s[i, v], self.aoa_rad[i, v], self.aod_rad[i, v], self.order[v])

    @property
    def n_frames(self) -> int:
        return int(self.gain.shape[0])

    def __len__(self) -> int:
        return int(self.gain.shape[1])


def _powers(z: np.ndarray, n: int) -> np.ndarray:
    """``z**0 .. z**(n-1)`` stacked on a new *leading* axis, by doubling: rows ``[m, 2m)`` are rows ``[0, m)`` times
    ``z**m`` (contiguous block products; rounding error ~log2(n) ulp for |z| = 1)."""
    out = np.empty((n,) + z.shape, dtype=complex)
    out[0] = 1.0
    m, zm = 1, z
    while m < n:
        w = min(m, n - m)
        np.multiply(out[:w], zm, out=out[m:m + w])
        m, zm = m + w, zm * zm       # a partial block only happens last
    return out


def _is_uniform(f: np.ndarray) -> bool:
    if f.size < 32:
        return False
    step = np.diff(f)
    return bool(np.all(np.abs(step - step[0]) <= 1e-9 * abs(step[0])) and step[0] != 0)


CHUNK_FRAMES = 32   # frames per synthesis pass: keeps the (F, MN, P, 16) temporaries in cache


def channel_chains(paths: PathBatch, rx_positions_m: np.ndarray, tx_positions_m: np.ndarray,
                   freqs_hz: np.ndarray) -> np.ndarray:
    """The channel of every frame of a :class:`PathBatch` in chain-major layout ``H[f, m, n, k]`` (F, M, N, K),
    each (rx chain, stream) column contiguous (the layout the impairments and the encoder work in).

    Every term is ``g_p · exp(j w_k d_pmn)`` with ``w = 2π f / c`` and the excess length
    ``d_pmn = r_m·u(θ_p) + t_n·u(φ_p) − c τ_p``. On a uniform grid (all WiFi layouts) ``exp(j w_k d)`` is a geometric
    sequence in k; splitting ``k = K1·l + j`` turns the sum over paths into one small batched matmul per (f, m, n)
    and needs only O(P·M·N·(K1 + K/K1)) complex exponentials per frame instead of O(P·K·(M + N)).
    """
    f = np.asarray(freqs_hz, dtype=float).ravel()
    rx = np.asarray(rx_positions_m, dtype=float)
    tx = np.asarray(tx_positions_m, dtype=float)
    n_rx, n_tx, n_f, n_frames, n_paths = len(rx), len(tx), f.size, paths.n_frames, len(paths)
    out = np.zeros((n_frames, n_rx * n_tx, n_f), dtype=complex)
    if n_paths and n_frames:
        wavenumber = 2.0 * np.pi * f / SPEED_OF_LIGHT_M_S
        uniform = _is_uniform(f)
        k1 = 16 if uniform and n_f % 16 == 0 else 1
        k2 = n_f // k1
        dw = wavenumber[1] - wavenumber[0] if uniform else 0.0
        for s in range(0, n_frames, CHUNK_FRAMES):
            sl = slice(s, min(s + CHUNK_FRAMES, n_frames))
            gain = paths.gain[sl]
            n = len(gain)
            proj_rx = unit_vector(paths.aoa_rad[sl]) @ rx.T                                # (F, P, M)
            proj_tx = unit_vector(paths.aod_rad[sl]) @ tx.T                                # (F, P, N)
            excess = (proj_rx[:, :, :, None] + proj_tx[:, :, None, :]
                      - (paths.delay_s[sl] * SPEED_OF_LIGHT_M_S)[:, :, None, None])        # (F, P, M, N)
            excess_t = excess.reshape(n, n_paths, n_rx * n_tx).transpose(0, 2, 1)          # (F, MN, P)
            if not uniform:
                terms = np.exp(1j * wavenumber[None, None, None, :] * excess_t[..., None])  # (F, MN, P, K)
                out[sl] = np.einsum("fp,fcpk->fck", gain, terms)
                continue
            # right[j, f, c, p] = g_p exp(j w_0 d) exp(j dw d)^j ; left[l, f, c, p] = exp(j k1 dw d)^l
            right = _powers(np.exp(1j * dw * excess_t), k1)                                # (k1, F, MN, P)
            right *= (gain[:, None, :] * np.exp(1j * wavenumber[0] * excess_t))[None]
            left = _powers(np.exp(1j * k1 * dw * excess_t), k2)                           # (k2, F, MN, P)
            np.matmul(left.transpose(1, 2, 0, 3), right.transpose(1, 2, 3, 0),
                      out=out[sl].reshape(n, n_rx * n_tx, k2, k1))
    return out.reshape(n_frames, n_rx, n_tx, n_f)


def channel_matrices(paths: PathBatch, rx_positions_m: np.ndarray, tx_positions_m: np.ndarray,
                     freqs_hz: np.ndarray) -> np.ndarray:
    """``H[f, k, m, n]`` (F, K, M, N) of the model above for every frame f of a :class:`PathBatch` (contiguous;
    :func:`channel_chains` in subcarrier-major layout)."""
    return np.ascontiguousarray(channel_chains(paths, rx_positions_m, tx_positions_m, freqs_hz).transpose(0, 3, 1, 2))


def channel_matrix(paths: PathArrays, rx_positions_m: np.ndarray, tx_positions_m: np.ndarray,
                   freqs_hz: np.ndarray) -> np.ndarray:
    """``H[k, m, n]`` of the model above at frequencies ``freqs_hz`` (K,), for explicit antenna positions (one
    frame of :func:`channel_matrices`)."""
    return channel_matrices(PathBatch.from_arrays(paths), rx_positions_m, tx_positions_m, freqs_hz)[0]


def csi_from_paths(paths: Sequence[PropagationPath] | PathArrays, rx_array: ArrayGeometry, tx_array: ArrayGeometry,
                   channel: int, bw_mhz: int) -> np.ndarray:
    """Complex ``H[k, rx, tx]`` of shape (nfft, n_rx, n_tx), fftshifted, on all nfft subcarriers.

    ``channel`` is the *centre* channel (as in chanspecs and ``Frame.chan``: 42 for 36/80 MHz); use
    :func:`wiros.csi.channels.centre_channel` to convert a control channel.
    """
    if not isinstance(paths, PathArrays):
        paths = PathArrays.from_paths(list(paths))
    try:
        freqs = subcarrier_frequencies_hz(channel, bw_mhz)
    except ParameterError:
        raise
    return channel_matrix(paths, rx_array.positions_m, tx_array.positions_m, freqs)


__all__ = ["CHUNK_FRAMES", "PathArrays", "PathBatch", "PropagationPath", "channel_chains", "channel_matrices",
           "channel_matrix", "csi_from_paths"]
