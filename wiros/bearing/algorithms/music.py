"""``music``: 2-D MUSIC over AoA x relative path length on the window's stacked channel vectors.

The signal subspace comes from the C x C Gram matrix (sorted eigenvalues); its dimension is estimated with MDL on
those eigenvalues (the K·M rows act as snapshots of C-dimensional vectors). The pseudo-spectrum uses
``‖E_nᴴ a‖² = ‖a‖² − Σ_i |u_iᴴ a|²`` so the huge noise subspace is never formed.
"""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, register
from wiros.bearing.algorithms.full_svd import principal_subspace, stacked_columns
from wiros.bearing.algorithms.sigma import SigmaParams
from wiros.bearing.algorithms.spectrum import mdl_order

MAX_PATHS = 6


@register
class MusicEstimator(BearingEstimator):
    name = "music"
    sigma_params = SigmaParams(kappa=0.05, floor_rad=float(np.deg2rad(0.02)))

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        y = stacked_columns(frames)
        u, w = principal_subspace(y)
        n_max = min(MAX_PATHS, max(1, w.size - 1), u.shape[1])
        r = min(mdl_order(w, y.shape[0], n_max), u.shape[1]) if w.size > 1 else 1
        k, m = p.csi.shape[:2]
        each = self.profile_2d_each(u.T.reshape(u.shape[1], k, m), p)             # (C, θ, d)
        captured = each[:r].sum(axis=0) / (k * m)
        power = 1.0 / np.maximum(1.0 - captured, 1e-6)
        lam = w[:u.shape[1]]
        strength = np.tensordot(lam, each, axes=1)                                 # = the beamformer power
        return self.finish_2d(power, frames, with_profile, n_paths=r, strength=strength,
                              energy=float(k * m * w.sum()))
