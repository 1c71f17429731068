"""``rx_svd``: per-subcarrier principal receive vector over the window (batched small eigendecompositions), then
the 2-D matched filter. Unlike the original, each subcarrier's vector is phase-aligned to the newest frame so the
delay ramp (and therefore the range axis and direct-path selection) survives."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, SigmaParams, register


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
