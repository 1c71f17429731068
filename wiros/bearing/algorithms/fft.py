"""``fft``: 2-D matched filter (beamformer) over AoA x relative path length on the newest frame, summed over
transmit streams; the direct path is the earliest strong range peak."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, SigmaParams, register


@register
class FftEstimator(BearingEstimator):
    name = "fft"
    sigma_params = SigmaParams(kappa=0.02, floor_rad=float(np.deg2rad(0.02)))        # fitted: bench/bench_bearing.py
    uses_window = False

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        power = self.profile_2d(p.csi.transpose(2, 0, 1), p)
        k, m = p.csi.shape[:2]
        return self.finish_2d(power, frames, with_profile, energy=k * m * float(np.vdot(p.csi, p.csi).real))
