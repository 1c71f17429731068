"""``full_svd``: principal component of the window's stacked channel vectors ``vec(H_tx)`` (all frames, all
streams), then the 2-D matched filter on it. The principal vector comes from the eigendecomposition of the small
C x C Gram matrix (C = columns), not from a K·M x K·M SVD. Batched (:meth:`FullSvdEstimator.estimate_windows`):
stacked Gram matrices and eigendecompositions over the frame axis."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, register
from wiros.bearing.algorithms.sigma import SigmaParams
from wiros.bearing.errors import BearingError
from wiros.bearing.preprocess import Prepared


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

    def estimate_windows(self, windows: list[list[Prepared]], with_profile: bool) -> list[Estimate | BearingError]:
        """Vectorised over frames: stacked Grams, one batched ``eigh``, then the batched 2-D matched filter."""
        return self.batch_2d(windows, with_profile, principal_vectors)


def principal_vectors(windows: list[list[Prepared]], csi: np.ndarray,
                      csi_power: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched :func:`principal_subspace` (first vector) of windows of one shape: (vectors (F, K, M, 1), energy
    ``K·M``, ok); a window whose Gram has no positive eigenvalue is not ok (left to the per-window path)."""
    n_f, k, m = csi.shape[:3]
    single = all(len(w) == 1 for w in windows)
    if single and csi.shape[3] == 1:            # one column: eigh of the 1 x 1 Gram is (|y|², 1), |y|² = Σ|h|²
        ok = csi_power > 0
        return csi / np.sqrt(np.where(ok, csi_power, 1.0))[:, None, None, None], np.full(n_f, float(k * m)), ok
    if single:
        y = csi.reshape(n_f, k * m, -1)
    else:
        y = np.stack([stacked_columns(w) for w in windows])                                  # (F, K·M, C)
    if y.shape[2] == 1:             # one column: eigh of the 1 x 1 Gram is (|y|², 1)
        top = np.maximum(gram(y)[:, 0, 0].real, 0.0)
        ok = top > 0
        u = y[..., 0] / np.sqrt(np.where(ok, top, 1.0))[:, None]
    else:
        w, v = np.linalg.eigh(gram(y))
        top = np.maximum(w[:, -1], 0.0)
        ok = top > 0
        u = np.matmul(y, v[:, :, -1:] / np.sqrt(np.where(ok, top, 1.0))[:, None, None])[..., 0]   # scale C, not K·M
    return u.reshape(n_f, k, m, 1), np.full(n_f, float(k * m)), ok


def gram(y: np.ndarray) -> np.ndarray:
    """``yᴴ y`` of each of the stacked matrices ``y`` (F, R, C): one real stacked product of the float view
    (``Re = Σ re·re + im·im``, ``Im = Σ re·im − im·re`` of the column pairs), no conjugated copy."""
    v = np.ascontiguousarray(y).view(np.float64)                                             # (F, R, 2C)
    g = np.matmul(v.transpose(0, 2, 1), v)
    return (g[:, 0::2, 0::2] + g[:, 1::2, 1::2]) + 1j * (g[:, 0::2, 1::2] - g[:, 1::2, 0::2])
