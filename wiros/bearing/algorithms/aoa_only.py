"""``aoa_only``: covariance beamscan (Bartlett) over the window: ``P(θ) = a(θ)ᴴ R a(θ)`` with
``R = Σ_frames Σ_k Σ_tx h hᴴ`` (receive chains x receive chains). 1-D; no range, so no direct-path selection."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import (BearingEstimator, Estimate, angle_steering, aoa_sigma, interp_grid,
                                           refine_peak_1d, register)
from wiros.bearing.types import Profile


def spatial_covariance(frames) -> np.ndarray:
    r = 0
    for f in frames:
        x = f.csi.transpose(1, 0, 2).reshape(f.csi.shape[1], -1)
        r = r + x @ x.conj().T
    return r


@register
class AoaOnlyEstimator(BearingEstimator):
    name = "aoa_only"
    profile_kind = "aoa"

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        r = spatial_covariance(frames)
        a = angle_steering(self.positions(p), self.grid.theta_rad, float(np.mean(p.freqs_hz)))
        power = np.einsum("tm,mn,tn->t", a.conj(), r, a).real
        i = int(np.argmax(power))
        theta = interp_grid(self.grid.theta_rad, refine_peak_1d(power, i, self.grid.periodic))
        w = np.linalg.eigvalsh(r)[::-1]
        m = w.size
        rest = max(float(w[1:].mean()), 1e-12 * float(w[0]) + 1e-300)
        snr = max(float(w[0] - rest) / (m * rest), 0.0)
        sigma = aoa_sigma(self.positions(p), theta, float(np.mean(p.freqs_hz)), snr, len(frames))
        prof = Profile(power, self.grid.theta_rad, None, "aoa") if with_profile else None
        return Estimate(theta, sigma, profile=prof)
