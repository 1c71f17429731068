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


def _powers(z: np.ndarray, n: int) -> np.ndarray:
    """``z**0 .. z**(n-1)`` stacked on a new leading axis (cumulative product: exact to ~n ulp for |z| = 1)."""
    out = np.empty((n,) + z.shape, dtype=complex)
    out[0] = 1.0
    if n > 1:
        out[1:] = z
        np.cumprod(out, axis=0, out=out)
    return out


def _is_uniform(f: np.ndarray) -> bool:
    if f.size < 32:
        return False
    step = np.diff(f)
    return bool(np.all(np.abs(step - step[0]) <= 1e-9 * abs(step[0])) and step[0] != 0)


def channel_matrix(paths: PathArrays, rx_positions_m: np.ndarray, tx_positions_m: np.ndarray,
                   freqs_hz: np.ndarray) -> np.ndarray:
    """``H[k, m, n]`` of the model above at frequencies ``freqs_hz`` (K,), for explicit antenna positions.

    Every term is ``g_p · exp(j w_k d_pmn)`` with ``w = 2π f / c`` and the excess length
    ``d_pmn = r_m·u(θ_p) + t_n·u(φ_p) − c τ_p``. On a uniform grid (all WiFi layouts) ``exp(j w_k d)`` is a geometric
    sequence in k; splitting ``k = K1·l + j`` turns the sum over paths into one small batched matmul per (m, n) and
    needs only O(P·M·N·(K1 + K/K1)) complex exponentials instead of O(P·K·(M + N)).
    """
    f = np.asarray(freqs_hz, dtype=float).ravel()
    rx = np.asarray(rx_positions_m, dtype=float)
    tx = np.asarray(tx_positions_m, dtype=float)
    n_rx, n_tx, n_f = len(rx), len(tx), f.size
    if len(paths) == 0:
        return np.zeros((n_f, n_rx, n_tx), dtype=complex)
    proj_rx = unit_vector(paths.aoa_rad) @ rx.T                                      # (P, M)
    proj_tx = unit_vector(paths.aod_rad) @ tx.T                                      # (P, N)
    excess = (proj_rx[:, :, None] + proj_tx[:, None, :]
              - (paths.delay_s * SPEED_OF_LIGHT_M_S)[:, None, None]).reshape(len(paths), n_rx * n_tx)  # (P, MN)
    wavenumber = 2.0 * np.pi * f / SPEED_OF_LIGHT_M_S
    if not _is_uniform(f):
        terms = np.exp(1j * wavenumber[:, None, None] * excess[None, :, :])           # (K, P, MN)
        return np.einsum("p,kpc->kc", paths.gain, terms).reshape(n_f, n_rx, n_tx)
    k1 = 16 if n_f % 16 == 0 else 1
    k2 = n_f // k1
    dw = wavenumber[1] - wavenumber[0]
    excess_t = excess.T                                                                # (MN, P)
    # right[c, p, j] = g_p exp(j w_0 d) exp(j dw d)^j ; left[c, l, p] = exp(j k1 dw d)^l
    right = _powers(np.exp(1j * dw * excess_t), k1)                                    # (k1, MN, P)
    right *= (paths.gain[None, :] * np.exp(1j * wavenumber[0] * excess_t))[None]
    left = _powers(np.exp(1j * k1 * dw * excess_t), k2)                               # (k2, MN, P)
    out = np.matmul(left.transpose(1, 0, 2), right.transpose(1, 2, 0))               # (MN, k2, k1)
    return out.reshape(n_rx * n_tx, n_f).T.reshape(n_f, n_rx, n_tx)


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


__all__ = ["PathArrays", "PropagationPath", "channel_matrix", "csi_from_paths"]
