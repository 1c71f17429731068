"""Simulator scenes shared by the bearing/calibration tests and bench (built on wiros.sim), plus kit sanity checks."""

from __future__ import annotations

import numpy as np

from wiros.sim.engine import Simulator
from wiros.sim.scene import Scene

ROOM = [[-6, -6], [6, -6], [6, 6], [-6, 6]]


def calibration_scene(seed: int = 1, tx_array: str = "single", impairments: dict | None = None,
                      radius_m: float = 4.0, reflection: float = -0.3) -> Simulator:
    """A robot with an RT-AC86U ULA driving within ``radius_m`` of a beaconing transmitter in a reflecting room."""
    scene = Scene.from_dict({
        "name": "calib_test",
        "walls": [{"polygon": ROOM, "reflection": reflection}],
        "defaults": {"channel": 157, "bw_mhz": 80, "tx_power_dbm": 20, "noise_figure_db": 7},
        "aps": [{"id": "beacon", "position": [0.0, 0.0], "array": tx_array, "rate_hz": 20}],
        "robots": [{"id": "robot", "array": "rtac86u_ula",
                    "trajectory": {"type": "random", "centre": [0.0, 0.0], "radius_m": radius_m,
                                   "speed_mps": 0.6}}],
        "impairments": impairments or {},
    })
    return Simulator(scene, seed=seed, duration_s=120.0)


def robot_frames(sim: Simulator, t0: float, t1: float, min_rssi_dbm: float = -65.0):
    """(frames, true AoA) the robot hears from the beacon with RSSI above the threshold, as csi Frames."""
    from wiros.sim.frames import frame_from_sim

    frames = [f for f in sim.frames("robot", t0, t1) if f.tx_id == "beacon" and f.rssi_dbm >= min_rssi_dbm]
    truth = np.array([sim.ground_truth("robot", "beacon", f.t).aoa_rad for f in frames])
    return [frame_from_sim(f) for f in frames], truth


def test_kit_scene_has_multipath_and_strong_signal():
    sim = calibration_scene()
    frames, truth = robot_frames(sim, 0.0, 2.0)
    assert len(frames) >= 30
    assert len(sim.paths("beacon", "robot", 1.0)) > 1          # reflections exist
    assert np.all(np.abs(truth) <= np.pi)
