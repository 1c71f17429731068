"""``fft``: 2-D matched filter (beamformer) over AoA x relative path length on the newest frame, summed over
transmit streams; the direct path is the earliest strong range peak."""

from __future__ import annotations

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, register


@register
class FftEstimator(BearingEstimator):
    name = "fft"
    uses_window = False

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        power = self.profile_2d(p.csi.transpose(2, 0, 1), p)
        return self.finish_2d(power, frames, with_profile)
