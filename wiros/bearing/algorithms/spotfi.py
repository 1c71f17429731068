"""``spotfi``: SpotFi (Kotaru et al. 2015): spatial + frequency smoothing of the CSI, then 2-D MUSIC.

- Antennas are taken in *spatial* order along the array axis (the RT-AC86U's chains sit in port order [0, 2, 1, 3]);
  the array must be a uniform linear array.
- Subcarriers: the real set is not uniform (pilots and DC are missing), which breaks the shift invariance smoothing
  needs. The CSI is therefore interpolated (complex linear) onto a uniform grid spanning the band with a step of
  ``s`` subcarriers (≈60 points), and the steering uses exactly those frequencies.
- Smoothing: sub-arrays of ``M − 1`` antennas (2 shifts for 4 antennas) x sub-bands of half the grid; the smoothed
  covariance is summed over transmit streams and the window. Model order by MDL.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, register
from wiros.bearing.algorithms.sigma import SigmaParams
from wiros.bearing.algorithms.spectrum import angle_steering, delay_steering, mdl_order
from wiros.bearing.errors import BadCsi
from wiros.csi.channels import SUBCARRIER_SPACING_HZ
from wiros.errors import ParameterError

MAX_PATHS = 6
TARGET_POINTS = 60


@lru_cache(maxsize=16)
def _uniform_plan(k_bytes: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    k = np.frombuffer(k_bytes, dtype=np.int64)
    step = max(1, int(round((k[-1] - k[0]) / TARGET_POINTS)))
    ku = np.arange(k[0], k[-1] + 1, step)
    hi = np.clip(np.searchsorted(k, ku), 1, k.size - 1)
    lo = hi - 1
    w = (ku - k[lo]) / (k[hi] - k[lo])
    return ku, lo, hi, w


def spatial_order(positions_m: np.ndarray) -> np.ndarray:
    """Chain indices sorted along the array axis; raises unless the antennas form a uniform linear array."""
    centred = positions_m - positions_m.mean(axis=0)
    _, _, vt = np.linalg.svd(centred)
    proj = centred @ vt[0]
    if np.linalg.matrix_rank(centred, tol=1e-9) > 1:
        raise ParameterError("spotfi needs a linear array")
    order = np.argsort(proj)
    gaps = np.diff(proj[order])
    if gaps.size == 0 or np.ptp(gaps) > 1e-6:
        raise ParameterError("spotfi needs a uniform linear array")
    return order


@register
class SpotFiEstimator(BearingEstimator):
    name = "spotfi"
    sigma_params = SigmaParams(kappa=0.05, floor_rad=float(np.deg2rad(0.02)))

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        pos = self.positions(p)
        if pos.shape[0] < 3:
            raise BadCsi("spotfi needs at least 3 receive chains", "missing_chains")
        order = spatial_order(pos)
        m = order.size
        n_ant = m - 1
        ku, lo, hi, w = _uniform_plan(np.asarray(np.round(p.baseband_hz / SUBCARRIER_SPACING_HZ), np.int64).tobytes())
        n_u = ku.size
        n_len = n_u // 2
        r = 0
        n_cols = 0
        for f in frames:
            h = f.csi[:, order, :]
            hu = (1 - w)[:, None, None] * h[lo] + w[:, None, None] * h[hi]            # (n_u, M, T)
            win = sliding_window_view(hu, (n_len, n_ant), axis=(0, 1))              # (n_u-L+1, 2, T, L, A)
            x = win.transpose(4, 3, 0, 1, 2).reshape(n_ant * n_len, -1)              # rows a·L + l
            r = r + x @ x.conj().T
            n_cols += x.shape[1]
        lam, vec = np.linalg.eigh(r)
        lam, vec = lam[::-1].real, vec[:, ::-1]
        n_paths = mdl_order(lam, max(n_cols, 1), MAX_PATHS)
        us = vec[:, :n_paths]                                                        # (A·L, r)
        sub_pos = pos[order][:n_ant]
        a = angle_steering(sub_pos, self.grid.theta_rad, float(np.mean(p.freqs_hz)))
        tau = delay_steering(ku[:n_len] * SUBCARRIER_SPACING_HZ, self.grid.range_m)
        u3 = us.T.reshape(n_paths, n_ant, n_len)
        y = np.matmul(u3, tau.conj())                                               # (r, A, n_range)
        z = np.matmul(a.conj(), y)                                                  # (r, θ, n_range)
        each = z.real ** 2 + z.imag ** 2
        captured = each.sum(axis=0) / (n_ant * n_len)
        power = 1.0 / np.maximum(1.0 - captured, 1e-6)
        strength = np.tensordot(np.maximum(lam[:n_paths], 0.0), each, axes=1)
        return self.finish_2d(power, frames, with_profile, n_paths=n_paths,
                              strength=strength, energy=float(n_ant * n_len * np.maximum(lam, 0).sum()))
