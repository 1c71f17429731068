"""``aoa_only``: covariance beamscan (Bartlett) over the window: ``P(θ) = a(θ)ᴴ R a(θ)`` with
``R = Σ_frames Σ_k Σ_tx h hᴴ`` (receive chains x receive chains). 1-D; no range, so no direct-path selection."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import (BearingEstimator, Estimate, SigmaParams, angle_steering, estimate_snr,
                                           interp_grid, refine_peak_1d, register)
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
    sigma_params = SigmaParams(kappa=0.03, floor_rad=float(np.deg2rad(0.01)))
    profile_kind = "aoa"

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        r = spatial_covariance(frames)
        a = angle_steering(self.positions(p), self.grid.theta_rad, float(np.mean(p.freqs_hz)))
        power = np.sum((a.conj() @ r) * a, axis=1).real
        i = int(np.argmax(power))
        theta = interp_grid(self.grid.theta_rad, refine_peak_1d(power, i, self.grid.periodic))
        m = r.shape[0]
        snr = estimate_snr(p.csi, p.baseband_hz)
        n_snap = sum(f.csi.shape[2] for f in frames) / max(1, p.csi.shape[2])
        sigma = self.sigma_model(p, theta, snr, n_snap, power, i, float(power[i] / (m * np.trace(r).real)))
        prof = Profile(power, self.grid.theta_rad, None, "aoa") if with_profile else None
        return Estimate(theta, sigma, profile=prof)
