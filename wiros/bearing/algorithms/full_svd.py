"""``full_svd``: principal component of the window's stacked channel vectors ``vec(H_tx)`` (all frames, all
streams), then the 2-D matched filter on it. The principal vector comes from the eigendecomposition of the small
C x C Gram matrix (C = columns), not from a K·M x K·M SVD."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, SigmaParams, register


def stacked_columns(frames) -> np.ndarray:
    """(K·M, C) matrix of all frames' per-stream channel vectors, subcarrier-major inside a column."""
    cols = [f.csi.reshape(-1, f.csi.shape[2]) for f in frames]
    return np.concatenate(cols, axis=1)


def principal_subspace(y: np.ndarray, n: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Left singular vectors (columns, descending) and eigenvalues of ``y yᴴ`` via the Gram ``yᴴ y``."""
    g = y.conj().T @ y
    w, v = np.linalg.eigh(g)
    order = np.argsort(w)[::-1]
    w, v = np.maximum(w[order], 0.0), v[:, order]
    n = w.size if n is None else n
    keep = w[:n] > 1e-12 * max(w[0], 1e-300)
    u = (y @ v[:, :n][:, keep]) / np.sqrt(w[:n][keep])
    return u, w


@register
class FullSvdEstimator(BearingEstimator):
    name = "full_svd"
    sigma_params = SigmaParams(kappa=0.02, floor_rad=float(np.deg2rad(0.02)))

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        u, _ = principal_subspace(stacked_columns(frames), 1)
        power = self.profile_2d(u[:, :1].T.reshape(1, *p.csi.shape[:2]), p)
        return self.finish_2d(power, frames, with_profile, energy=float(p.csi.shape[0] * p.csi.shape[1]))
