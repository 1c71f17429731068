"""The bandwidth-dependent multipath floor of the bearing pipeline's sigma (wiros.bearing.pipeline)."""

from __future__ import annotations

import numpy as np
import pytest

from wiros.arrays import preset
from wiros.sim.frames import frame_from_sim
from wiros.bearing.pipeline import MULTIPATH_FLOOR_DEG, BearingPipeline, multipath_floor_rad
from wiros.sim.engine import Simulator
from wiros.sim.scene import Scene


def _frames(bw_mhz: int, n: int = 20):
    scene = Scene.from_dict({
        "name": "floor_test", "walls": [{"polygon": [[-6, -6], [6, -6], [6, 6], [-6, 6]], "reflection": -0.3}],
        "defaults": {"channel": 36, "bw_mhz": bw_mhz, "tx_power_dbm": 20},
        "aps": [{"id": "beacon", "position": [0.0, 0.0], "array": "single", "rate_hz": 20}],
        "robots": [{"id": "robot", "array": "square_0019",
                    "trajectory": {"type": "random", "centre": [0.0, 0.0], "radius_m": 4.0, "speed_mps": 0.6}}],
        "impairments": {"chain_offsets": False}})
    sim = Simulator(scene, seed=1, duration_s=10.0)
    return [frame_from_sim(f) for f in sim.frames("robot", 0.0, 5.0) if f.tx_id == "beacon"][:n]


def test_floor_table_decreases_with_bandwidth():
    assert MULTIPATH_FLOOR_DEG[20] >= MULTIPATH_FLOOR_DEG[40] >= MULTIPATH_FLOOR_DEG[80] >= 0.0
    assert MULTIPATH_FLOOR_DEG[20] > 1.0                       # a few degrees at 20 MHz (bench/RESULTS.md)
    assert multipath_floor_rad(20) == pytest.approx(np.deg2rad(MULTIPATH_FLOOR_DEG[20]))
    assert multipath_floor_rad(160) == pytest.approx(np.deg2rad(MULTIPATH_FLOOR_DEG[160]))


@pytest.mark.parametrize("bw", [20, 80])
def test_floor_is_added_in_quadrature(bw):
    frames = _frames(bw)
    kw = dict(rssi_threshold_dbm=-95.0, window=1)
    raw = BearingPipeline(preset("square_0019"), "rx_svd", multipath_floor=False, **kw).run(frames)
    floored = BearingPipeline(preset("square_0019"), "rx_svd", **kw).run(frames)
    assert len(raw) == len(floored) > 5
    s0 = np.array([b.sigma_aoa_rad for b in raw])
    s1 = np.array([b.sigma_aoa_rad for b in floored])
    assert np.allclose([b.aoa_rad for b in raw], [b.aoa_rad for b in floored])      # angles untouched
    assert np.allclose(s1, np.minimum(np.pi, np.hypot(s0, multipath_floor_rad(bw))))
    if MULTIPATH_FLOOR_DEG[bw] > 0:
        assert np.all(s1 >= multipath_floor_rad(bw)) and np.all(s1 > s0)
