"""Channel model and the end-to-end convention test: noiseless LoS -> encode -> decode -> frame -> beamscan."""

import numpy as np
import pytest

from wiros.arrays import preset
from wiros.convention import fold_to_front, steering_vector, wrap_angle
from wiros.csi.channels import correct_subband_rotation, subcarrier_frequencies_hz, subcarrier_layout
from wiros.csi.frames import assemble
from wiros.csi.nexmon import decode_datagram
from wiros.sim import ImpairmentConfig, PropagationPath, Scene, Simulator, csi_from_paths
from wiros.sim.channel import PathBatch, channel_chains, channel_matrices


def test_csi_from_paths_matches_per_path_sum():
    rng = np.random.default_rng(3)
    paths = [PropagationPath(complex(*rng.normal(size=2)), rng.uniform(5e-9, 3e-7), rng.uniform(-np.pi, np.pi),
                             rng.uniform(-np.pi, np.pi), 1) for _ in range(9)]
    rx, tx = preset("rtac86u_ula"), preset("square_0019")
    for chan, bw in ((42, 80), (38, 40), (6, 20)):
        h = csi_from_paths(paths, rx, tx, chan, bw)
        f = subcarrier_frequencies_hz(chan, bw)
        ref = sum(p.gain * np.exp(-2j * np.pi * f * p.delay_s)[:, None, None]
                  * steering_vector(rx.positions_m, p.aoa_rad, f)[:, :, None]
                  * steering_vector(tx.positions_m, p.aod_rad, f)[:, None, :] for p in paths)
        assert h.shape == (len(f), 4, 4)
        assert np.max(np.abs(h - ref)) < 1e-8 * np.max(np.abs(ref))


def _beamscan(h_k_m: np.ndarray, positions: np.ndarray, freqs: np.ndarray, grid: np.ndarray) -> float:
    a = steering_vector(positions, grid, freqs)                   # (G, K, M)
    power = np.sum(np.abs(np.einsum("gkm,km->gk", a.conj(), h_k_m)) ** 2, axis=1)
    return float(grid[int(np.argmax(power))])


def _link_scene(rx_array: str, rx_yaw_deg: float, tx_xy, tx_yaw_deg: float, tx_array: str) -> Scene:
    return Scene.from_dict({
        "name": "link",
        "aps": [{"id": "rx", "position": [0.0, 0.0], "yaw_deg": rx_yaw_deg, "array": rx_array, "rate_hz": 0},
                {"id": "tx", "position": list(tx_xy), "yaw_deg": tx_yaw_deg, "array": tx_array, "rate_hz": 10}],
    })


def _decoded_frame(sim: Simulator, receiver: str, n_streams: int = 4):
    payloads = sim.datagrams(receiver, 0.0, 0.1)
    dgs = [decode_datagram(p, t=t, src="127.0.1.1") for t, p in payloads]
    frames = list(assemble(dgs))
    assert len(frames) == 1
    assert frames[0].valid[:, :n_streams].all() and not frames[0].valid[:, n_streams:].any()
    return frames[0]


GRID = np.radians(np.arange(-180.0, 180.0, 0.05))


@pytest.mark.parametrize("bearing_deg", [30.0, 120.0, -150.0, -60.0, 0.0, 90.0, 179.0])
def test_square_array_los_aoa_and_aod_every_quadrant(bearing_deg):
    b = np.radians(bearing_deg)
    rx_yaw, tx_yaw = 20.0, -75.0
    tx_xy = 4.0 * np.array([np.cos(b + np.radians(rx_yaw)), np.sin(b + np.radians(rx_yaw))])
    sim = Simulator(_link_scene("square_0019", rx_yaw, tx_xy, tx_yaw, "square_0019"), config=ImpairmentConfig.none())
    truth = sim.ground_truth("rx", "tx", 0.0)
    assert truth.aoa_rad == pytest.approx(b, abs=1e-9) or abs(wrap_angle(truth.aoa_rad - b)) < 1e-9
    frame = _decoded_frame(sim, "rx")
    layout = subcarrier_layout(80)
    idx = layout.data_index
    f = subcarrier_frequencies_hz(frame.chan, 80)[idx]
    h = frame.csi[idx]
    pos = preset("square_0019").positions_m
    aoa = _beamscan(h[:, :, 0], pos, f, GRID)
    aod = _beamscan(h[:, 0, :], pos, f, GRID)    # reciprocity: the tx side obeys the same model
    assert abs(wrap_angle(aoa - truth.aoa_rad)) < np.radians(0.1)
    assert abs(wrap_angle(aod - truth.aod_rad)) < np.radians(0.1)


@pytest.mark.parametrize("bearing_deg", [40.0, -70.0, 140.0, -120.0])
def test_ula_los_aoa_both_half_planes_folded(bearing_deg):
    b = np.radians(bearing_deg)
    tx_xy = 3.0 * np.array([np.cos(b), np.sin(b)])
    sim = Simulator(_link_scene("rtac86u_ula", 0.0, tx_xy, 0.0, "single"), config=ImpairmentConfig.none())
    frame = _decoded_frame(sim, "rx", n_streams=1)
    idx = subcarrier_layout(80).data_index
    f = subcarrier_frequencies_hz(frame.chan, 80)[idx]
    front = np.radians(np.arange(-90.0, 90.0, 0.05))
    aoa = _beamscan(frame.csi[idx, :, 0], preset("rtac86u_ula").positions_m, f, front)
    assert abs(aoa - fold_to_front(b)) < np.radians(0.1)


def test_subband_rotation_is_applied_and_undone():
    sim_on = Simulator(_link_scene("square_0019", 0, (3, 1), 0, "square_0019"),
                       config=ImpairmentConfig.from_dict({"all": False, "subband_rotation": True}))
    sim_off = Simulator(_link_scene("square_0019", 0, (3, 1), 0, "square_0019"), config=ImpairmentConfig.none())
    h_on = sim_on.frames("rx", 0, 0.1)[0].csi
    h_off = sim_off.frames("rx", 0, 0.1)[0].csi
    assert np.allclose(h_on[:64], -h_off[:64]) and np.allclose(h_on[64:], h_off[64:])
    assert np.allclose(correct_subband_rotation(h_on, 80), h_off)


@pytest.mark.parametrize("n_freqs", [256, 20])        # geometric-series path and the direct (non-uniform) path
def test_batched_channels_match_per_path_sum_per_frame(n_freqs):
    rng = np.random.default_rng(8)
    n_frames, n_paths = 37, 6                          # not a multiple of the synthesis chunk
    valid = rng.uniform(size=(n_frames, n_paths)) < 0.7
    gain = np.where(valid, rng.normal(size=(n_frames, n_paths)) + 1j * rng.normal(size=(n_frames, n_paths)), 0)
    delay = np.where(valid, rng.uniform(5e-9, 2e-7, (n_frames, n_paths)), 0)
    aoa = np.where(valid, rng.uniform(-np.pi, np.pi, (n_frames, n_paths)), 0)
    aod = np.where(valid, rng.uniform(-np.pi, np.pi, (n_frames, n_paths)), 0)
    batch = PathBatch(gain, delay, aoa, aod, np.ones(n_paths, int), valid)
    rx, tx = preset("square_0019"), preset("rtac86u_ula")
    f = subcarrier_frequencies_hz(42, 80)[:n_freqs] if n_freqs == 256 else np.sort(rng.uniform(5.1e9, 5.3e9, n_freqs))
    h = channel_matrices(batch, rx.positions_m, tx.positions_m[:3], f)
    chains = channel_chains(batch, rx.positions_m, tx.positions_m[:3], f)
    assert h.shape == (n_frames, len(f), 4, 3) and np.array_equal(h, chains.transpose(0, 3, 1, 2))
    for i in range(n_frames):
        paths = batch.frame(i)
        ref = sum((g * np.exp(-2j * np.pi * f * d)[:, None, None] * steering_vector(rx.positions_m, a, f)[:, :, None]
                   * steering_vector(tx.positions_m[:3], b, f)[:, None, :]
                   for g, d, a, b in zip(paths.gain, paths.delay_s, paths.aoa_rad, paths.aod_rad)),
                  np.zeros((len(f), 4, 3), complex))
        assert np.max(np.abs(h[i] - ref)) <= 1e-8 * max(np.max(np.abs(ref)), 1e-30)
