"""``rx_svd``: per-subcarrier principal receive vector over the window (batched small eigendecompositions), then
the 2-D matched filter. Unlike the original, each subcarrier's vector is phase-aligned to the newest frame so the
delay ramp (and therefore the range axis and direct-path selection) survives. Batched
(:meth:`RxSvdEstimator.estimate_windows`): one stacked ``eigh`` over frames x subcarriers."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, register
from wiros.bearing.algorithms.sigma import SigmaParams
from wiros.bearing.errors import BearingError
from wiros.bearing.preprocess import Prepared


@register
class RxSvdEstimator(BearingEstimator):
    name = "rx_svd"
    sigma_params = SigmaParams(kappa=0.02, floor_rad=float(np.deg2rad(0.02)))

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        r = sum(np.einsum("kmt,knt->kmn", f.csi, f.csi.conj()) for f in frames)   # (K, M, M)
        _, v = np.linalg.eigh(r)
        u = v[:, :, -1]                                                          # (K, M) principal
        ref = p.csi[:, :, int(np.argmax(np.sum(np.abs(p.csi) ** 2, axis=(0, 1))))]
        s = np.sum(u.conj() * ref, axis=1)
        u = u * np.exp(1j * np.angle(s))[:, None]
        power = self.profile_2d(u[None], p)
        k, m = u.shape
        return self.finish_2d(power, frames, with_profile, energy=float(k * m * k))

    def estimate_windows(self, windows: list[list[Prepared]], with_profile: bool) -> list[Estimate | BearingError]:
        """Vectorised over frames: per-subcarrier covariances of all windows, one stacked ``eigh``."""
        return self.batch_2d(windows, with_profile, aligned_receive_vectors)


def aligned_receive_vectors(windows: list[list[Prepared]], csi: np.ndarray,
                            csi_power: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched rx_svd vectors of windows of one shape: per-subcarrier principal receive vectors phase-aligned to
    the newest frame's strongest stream, (vectors (F, K, M, 1), energy ``K·M·K``, ok)."""
    n_f, k, m = csi.shape[:3]
    if csi.shape[3] == 1 and all(len(w) == 1 for w in windows):
        # one stream, one frame: each subcarrier's covariance h hᴴ has rank one, its principal vector is h / |h|
        # (exactly what the phase alignment below turns eigh's vector into); a zero subcarrier is left to eigh
        h = csi[..., 0]
        norm = np.sqrt(np.einsum("fkm,fkm->fk", h.real, h.real) + np.einsum("fkm,fkm->fk", h.imag, h.imag))
        ok = np.all(norm > 0, axis=1)
        u = h / np.where(norm > 0, norm, 1.0)[..., None]
        return u[..., None], np.full(n_f, float(k * m * k)), ok
    if all(len(w) == 1 for w in windows):
        r = np.einsum("fkmt,fknt->fkmn", csi, csi.conj())
    else:
        cov: dict[int, np.ndarray] = {}
        for w in windows:
            for f in w:
                if id(f) not in cov:
                    cov[id(f)] = np.einsum("kmt,knt->kmn", f.csi, f.csi.conj())
        r = np.stack([sum(cov[id(f)] for f in w) for w in windows])                          # (F, K, M, M)
    _, v = np.linalg.eigh(r)
    u = v[..., -1]                                                                           # (F, K, M)
    strongest = np.argmax(np.sum(np.abs(csi) ** 2, axis=(1, 2)), axis=1)                      # (F,)
    ref = csi[np.arange(n_f), :, :, strongest]                                               # (F, K, M)
    s = np.sum(u.conj() * ref, axis=2)
    u = u * np.exp(1j * np.angle(s))[..., None]
    return u[..., None], np.full(n_f, float(k * m * k)), np.ones(n_f, bool)
