"""CRB of AoA against a Monte-Carlo run of the ML (subcarrier-averaged fine-grid beamscan) estimator."""

import numpy as np
import pytest

from wiros.arrays import preset
from wiros.convention import steering_vector
from wiros.csi.channels import subcarrier_frequencies_hz, subcarrier_layout
from wiros.sim.crb import aoa_crb_rad2, beamscan_ml


@pytest.mark.parametrize("array_name, aoa, grid_deg", [("square_0019", 2.0, (-180, 180)),
                                                       ("rtac86u_ula", 0.3, (-90, 90))])
def test_crb_matches_monte_carlo(array_name, aoa, grid_deg):
    arr = preset(array_name)
    f = subcarrier_frequencies_hz(42, 80, subcarrier_layout(80).data_k)
    snr_db, n_packets, trials = 10.0, 2, 300
    crb = aoa_crb_rad2(arr, aoa, f, snr_db, n_packets)
    rng = np.random.default_rng(11)
    a = steering_vector(arr.positions_m, aoa, f)
    sigma = 10 ** (-snr_db / 20)
    grid = np.radians(np.arange(grid_deg[0], grid_deg[1], 1.0))
    err = []
    for _ in range(trials):
        beta = np.exp(1j * rng.uniform(-np.pi, np.pi, (n_packets, f.size, 1)))
        noise = rng.standard_normal((n_packets, f.size, arr.n_antennas, 2)) @ np.array([1, 1j]) / np.sqrt(2)
        y = beta * a[None] + sigma * noise
        err.append(beamscan_ml(y, arr, f, grid, refine_step_rad=np.sqrt(crb) / 10, refine_halfwidth_rad=0.02) - aoa)
    ratio = np.mean(np.square(err)) / crb
    assert 0.8 <= ratio <= 1.5, ratio


def test_crb_scales_with_snr_and_packets():
    arr = preset("square_0019")
    f = subcarrier_frequencies_hz(42, 80, subcarrier_layout(80).data_k)
    base = aoa_crb_rad2(arr, 0.5, f, 10.0, 1)
    assert aoa_crb_rad2(arr, 0.5, f, 20.0, 1) == pytest.approx(base / 10)
    assert aoa_crb_rad2(arr, 0.5, f, 10.0, 4) == pytest.approx(base / 4)
    # a ULA on the y axis cannot see angles along its axis: the bound blows up at endfire
    assert aoa_crb_rad2(preset("rtac86u_ula"), np.pi / 2, f, 10.0) > 1e6 * aoa_crb_rad2(preset("rtac86u_ula"), 0.0, f, 10.0)
