"""``aoa_only``: covariance beamscan (Bartlett) over the window: ``P(θ) = a(θ)ᴴ R a(θ)`` with
``R = Σ_frames Σ_k Σ_tx h hᴴ`` (receive chains x receive chains). 1-D; no range, so no direct-path selection.
Batched (:meth:`AoaOnlyEstimator.estimate_windows`): stacked covariances, one real GEMM for every window's scan."""

from __future__ import annotations

import numpy as np

from wiros.bearing.algorithms.base import BearingEstimator, Estimate, register
from wiros.bearing.algorithms.batch import AnglePlan, chunk_frames, chunks, group_indices, refine_peak_batch
from wiros.bearing.algorithms.sigma import SigmaParams, estimate_snr
from wiros.bearing.algorithms.sigma_batch import calibrated_sigma_batch, csi_power_and_snr
from wiros.bearing.algorithms.spectrum import angle_steering, interp_grid, refine_peak_1d
from wiros.bearing.errors import BearingError
from wiros.bearing.preprocess import Prepared
from wiros.bearing.types import Profile


def spatial_covariance(frames) -> np.ndarray:
    r: np.ndarray | int = 0
    for f in frames:
        x = f.csi.transpose(1, 0, 2).reshape(f.csi.shape[1], -1)
        r = r + x @ x.conj().T
    assert isinstance(r, np.ndarray), "a window has at least one frame"
    return r


def frame_covariances(csi: np.ndarray) -> np.ndarray:
    """:func:`spatial_covariance` of each frame of ``csi`` (F, K, M, T): (F, M, M). One stacked real Gram of the
    float view (no transposed copy of the CSI), whose (m, n) blocks hold the sums over subcarriers and streams."""
    n_f, k, m, t = csi.shape
    v = np.ascontiguousarray(csi).view(np.float64).reshape(n_f, k, 2 * m * t)
    g = np.matmul(v.transpose(0, 2, 1), v).reshape(n_f, m, t, 2, m, t, 2)
    re = np.einsum("fmtanta->fmn", g)
    im = np.einsum("fmtnt->fmn", g[:, :, :, 1, :, :, 0]) - np.einsum("fmtnt->fmn", g[:, :, :, 0, :, :, 1])
    return re + 1j * im


def stack_chains_last(frames: list[Prepared]) -> np.ndarray:
    """The CSI of frames of one shape stacked as (F, K, T, M), receive chains innermost (one pass; numpy's own
    transposing copy of the stacked (F, K, M, T) is ~20x slower for these 4 x 4 inner blocks)."""
    k, m, t = frames[0].csi.shape
    out = np.empty((len(frames), k, t, m), frames[0].csi.dtype)
    return np.stack([f.csi.transpose(0, 2, 1) for f in frames], out=out, casting="same_kind")


def chains_last_covariances(csi_t: np.ndarray) -> np.ndarray:
    """:func:`spatial_covariance` of each frame of ``csi_t`` (F, K, T, M): (F, M, M), one real Gram of the float
    view per frame over the K·T snapshots (2M x 2M: a quarter of :func:`frame_covariances`' products when T = M)."""
    n_f, k, t, m = csi_t.shape
    v = np.ascontiguousarray(csi_t).view(np.float64).reshape(n_f, k * t, 2 * m)
    g = np.matmul(v.transpose(0, 2, 1), v).reshape(n_f, m, 2, m, 2)
    return (g[:, :, 0, :, 0] + g[:, :, 1, :, 1]) + 1j * (g[:, :, 1, :, 0] - g[:, :, 0, :, 1])


def window_covariances(windows: list[list[Prepared]]) -> np.ndarray:
    """:func:`spatial_covariance` of every window (F, M, M); each distinct frame's covariance is computed once (in
    stacks of equal CSI shape) and the window sums are taken oldest first, as the per-window path adds them."""
    if all(len(w) == 1 for w in windows) and len({w[0].csi.shape for w in windows}) == 1:
        return frame_covariances(np.stack([w[0].csi for w in windows]))
    unique: dict[int, Prepared] = {}
    for w in windows:
        for f in w:
            unique.setdefault(id(f), f)
    cov: dict[int, np.ndarray] = {}
    frames = list(unique.values())
    for idx in group_indices(f.csi.shape for f in frames).values():
        for i, r in zip(idx, frame_covariances(np.stack([frames[i].csi for i in idx]))):
            cov[id(frames[i])] = r
    return np.stack([sum(cov[id(f)] for f in w) for w in windows])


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

    def estimate_windows(self, windows: list[list[Prepared]], with_profile: bool) -> list[Estimate | BearingError]:
        """Vectorised over windows: stacked covariances and SNRs (in cache-sized chunks), then for all windows of a
        group at once the Hermitian beamscan as one real GEMM (:class:`~wiros.bearing.algorithms.batch.AnglePlan`),
        batched peak refinement and sigma model."""
        out: list[Estimate | BearingError | None] = [None] * len(windows)
        grid = self.grid
        periodic = grid.periodic
        step = grid.theta_rad[1] - grid.theta_rad[0]
        prm = self.sigma_params
        keys = (self._scan_key(w[-1]) for w in windows)
        for idx in group_indices(keys).values():
            ws = [windows[i] for i in idx]
            p = ws[0][-1]
            covs, snrs = [], []
            for part in chunks(ws, chunk_frames(p.csi.nbytes)):
                csi = stack_chains_last([w[-1] for w in part])                             # (F, K, T, M)
                single = all(len(w) == 1 for w in part)
                covs.append(chains_last_covariances(csi) if single else window_covariances(list(part)))
                trace = np.einsum("fmm->f", covs[-1]).real if single else None             # = Σ|h|²
                _, snr = csi_power_and_snr(csi, p.baseband_hz, trace)
                snrs.append(np.array([estimate_snr(w[-1].csi, w[-1].baseband_hz) for w in part]) if snr is None
                            else snr)
            r = covs[0] if len(covs) == 1 else np.concatenate(covs)
            snr = snrs[0] if len(snrs) == 1 else np.concatenate(snrs)
            plan = self._scan_plan(p)
            power = (plan.basis @ plan.coefficients_cov(r)).T                              # (F, n_theta)
            np.maximum(power, 0.0, out=power)
            i = power.argmax(axis=1)
            theta = grid.theta_rad[0] + step * refine_peak_batch(power, i, periodic)
            n_tx = p.csi.shape[2]
            n_snap = np.array([1.0 if len(w) == 1 else sum(f.csi.shape[2] for f in w) / max(1, n_tx)
                               for w in ws]) * n_tx
            m = r.shape[1]
            with np.errstate(divide="ignore", invalid="ignore"):
                fit = power[np.arange(len(ws)), i] / (m * np.einsum("fmm->f", r).real)
            sigma = calibrated_sigma_batch(self.positions(p), theta, p.freqs_hz, snr, n_snap, grid.theta_rad,
                                           periodic, power, i, prm.kappa, prm.floor_rad, prm.ambiguity_rel_std, fit)
            for f, (k, t, s) in enumerate(zip(idx, theta.tolist(), sigma.tolist())):
                prof = Profile(power[f].copy(), grid.theta_rad, None, "aoa") if with_profile else None
                out[k] = Estimate(t, s, profile=prof)
        return out      # type: ignore[return-value]

    def _scan_key(self, p: Prepared) -> tuple:
        return p.chan, p.bw_mhz, p.rx_chains.tobytes(), p.csi.shape

    def _scan_plan(self, p: Prepared) -> AnglePlan:
        key = ("scan", p.chan, p.bw_mhz, p.rx_chains.tobytes())
        plan = self._batch_cache.get(key)
        if plan is None:
            plan = AnglePlan.build(self.positions(p), self.grid.theta_rad, float(np.mean(p.freqs_hz)))
            if len(self._batch_cache) > 32:
                self._batch_cache.clear()
            self._batch_cache[key] = plan
        return plan
