"""``fft``: 2-D matched filter (beamformer) over AoA x relative path length on the newest frame, summed over
transmit streams; the direct path is the earliest strong range peak. Batched: :meth:`FftEstimator.estimate_windows`."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, register
from wiros.bearing.algorithms.sigma import SigmaParams
from wiros.bearing.errors import BearingError
from wiros.bearing.preprocess import Prepared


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

    def estimate_windows(self, windows: list[list[Prepared]], with_profile: bool) -> list[Estimate | BearingError]:
        """Vectorised over frames: every stream of every newest frame through one delay GEMM and one angle GEMM."""
        return self.batch_2d(windows, with_profile, fft_vectors)


def fft_vectors(windows: list[list[Prepared]], csi: np.ndarray,
                csi_power: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The fft estimator's matched-filter inputs for :meth:`BearingEstimator.batch_2d`: the newest frames' streams
    as they are, energy ``K·M·‖H‖²``."""
    k, m = csi.shape[1:3]
    return csi, k * m * csi_power, np.ones(csi.shape[0], bool)
