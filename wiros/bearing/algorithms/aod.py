"""``aod``: angle of departure from the transmit dimension of MIMO CSI (e.g. 4x4 between two RT-AC86Us).

The direct path is found on the receive side first (2-D matched filter, earliest strong path at (θ̂, d̂)); each
frame's channel is then beamformed onto it, ``g[n] = Σ_km conj(a_rx(θ̂)_m t(d̂)_k) h[k, m, n]``, which leaves the
transmit array response of the direct path; AoD = argmax of the transmit beamscan ``Σ_frames |b(φ)ᴴ g|²``.
Transmit-side chain offsets are not calibrated here (they bias AoD exactly as receive offsets bias AoA).
Batched (:meth:`AodEstimator.estimate_windows`): the receive side as the batched ``fft``, AoD per window.
"""

from __future__ import annotations

import numpy as np

from wiros.arrays import ArrayGeometry, rtac86u_ula
from wiros.bearing.algorithms.base import BearingEstimator, Estimate, register
from wiros.bearing.algorithms.fft import fft_vectors
from wiros.bearing.algorithms.sigma import SigmaParams, aoa_sigma
from wiros.bearing.algorithms.spectrum import Grid, angle_steering, delay_steering, interp_grid, refine_peak_1d
from wiros.bearing.errors import BearingError
from wiros.bearing.preprocess import Prepared
from wiros.convention import fold_to_front, wrap_angle


def estimate_aod(frames, theta_rad: float, range_m: float, rx_positions: np.ndarray, tx_array: ArrayGeometry,
                 grid: Grid | None = None) -> tuple[float, float, np.ndarray, np.ndarray] | None:
    """(aod_rad, sigma_rad, power, phi_grid) of the direct path at (θ̂, d̂), or None with fewer than 2 streams."""
    p = frames[-1]
    tx_pos = tx_array.positions_m[p.tx_chains[p.tx_chains < tx_array.n_antennas]]
    if tx_pos.shape[0] < 2 or len(p.tx_chains) != tx_pos.shape[0]:
        return None
    centre = float(np.mean(p.freqs_hz))
    grid = grid or Grid.for_array(tx_array)
    a = angle_steering(rx_positions, np.array([theta_rad]), centre)[0]                 # (M,)
    t = delay_steering(p.baseband_hz, np.array([range_m]))[:, 0]                        # (K,)
    g = np.stack([np.einsum("kmn,m,k->n", f.csi, a.conj(), t.conj()) for f in frames
                  if f.csi.shape[2] == tx_pos.shape[0]])                                 # (F, N)
    b = angle_steering(tx_pos, grid.theta_rad, centre)                                  # (n_phi, N)
    power = np.sum(np.abs(g @ b.conj().T) ** 2, axis=0)
    i = int(np.argmax(power))
    phi = interp_grid(grid.theta_rad, refine_peak_1d(power, i, grid.periodic))
    phi = float(fold_to_front(phi)) if tx_array.is_y_axis_linear else float(wrap_angle(phi))
    # SNR of the beamformed stream vector: fit of the best steering vs the residual
    best = b[i] / np.linalg.norm(b[i])
    fit = np.sum(np.abs(g @ best.conj()) ** 2)
    total = np.sum(np.abs(g) ** 2)
    n = tx_pos.shape[0]
    snr = fit / max(total - fit, 1e-12 * total) / n
    sigma = aoa_sigma(tx_pos, phi, centre, snr, g.shape[0])
    return phi, sigma, power, grid.theta_rad


@register
class AodEstimator(BearingEstimator):
    name = "aod"
    sigma_params = SigmaParams(kappa=0.02, floor_rad=float(np.deg2rad(0.02)))

    def __init__(self, array: ArrayGeometry, tx_array: ArrayGeometry | None = None, **kwargs) -> None:
        super().__init__(array, **kwargs)
        self.tx_array = tx_array or rtac86u_ula()

    def estimate_window(self, frames, with_profile) -> Estimate:
        p = frames[-1]
        power = self.profile_2d(p.csi.transpose(2, 0, 1), p)
        k, m = p.csi.shape[:2]
        est = self.finish_2d(power, frames, with_profile, energy=k * m * float(np.vdot(p.csi, p.csi).real))
        assert est.range_m is not None, "a 2-D estimate has a range"
        out = estimate_aod(frames, est.aoa_rad, est.range_m, self.positions(p), self.tx_array)
        if out is not None:
            est.aod_rad, est.sigma_aod_rad = out[0], out[1]
        return est

    def estimate_windows(self, windows: list[list[Prepared]], with_profile: bool) -> list[Estimate | BearingError]:
        """The receive-side direct path of all windows vectorised (as ``fft``), then each window's AoD."""
        out: list[Estimate | BearingError] = []
        for frames, est in zip(windows, self.batch_2d(windows, with_profile, fft_vectors)):
            if isinstance(est, Estimate):
                assert est.range_m is not None, "a 2-D estimate has a range"
                try:
                    aod = estimate_aod(frames, est.aoa_rad, est.range_m, self.positions(frames[-1]), self.tx_array)
                except BearingError as exc:
                    est = exc
                else:
                    if aod is not None:
                        est.aod_rad, est.sigma_aod_rad = aod[0], aod[1]
            out.append(est)
        return out
