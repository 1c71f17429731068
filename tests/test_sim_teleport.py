"""Simulator.teleport / set_trajectory: the truth jumps, the odometry does not, bad calls are typed errors."""

from __future__ import annotations

import numpy as np
import pytest

from wiros.errors import ParameterError
from wiros.sim import Scene, Simulator


@pytest.fixture
def sim():
    from wiros.demo.scenario import shipped_scene_path
    return Simulator(Scene.load(shipped_scene_path("slam")), seed=3)


def test_teleport_to_pose_keeps_relative_motion_and_odometry_smooth(sim):
    before = sim.trajectory("robot").pose_at(np.array([4.0, 5.0, 6.0]))
    odo_before = sim.odometry("robot").pose_at(np.array([4.99, 5.01]))
    sim.teleport("robot", 5.0, pose=(30.0, 40.0, np.pi / 2))
    after = sim.trajectory("robot").pose_at(np.array([4.0, 5.0, 6.0]))
    assert np.allclose(after[0], before[0])
    assert np.allclose(after[1], [30.0, 40.0, np.pi / 2], atol=1e-3)
    # one second later it moved as before (1 m along its heading: +x rotated to +y)
    assert np.allclose(after[2, :2], [30.0, 41.0], atol=0.05)
    odo = sim.odometry("robot").pose_at(np.array([4.99, 5.01]))
    assert np.hypot(*(odo[1, :2] - odo[0, :2])) < 0.1                       # no jump in the odometry
    assert np.hypot(*(odo_before[0, :2] - odo[0, :2])) < 0.1
    g = sim.ground_truth("ap1", "robot", 6.0)                                 # the channel follows the new truth
    assert np.allclose(g.tx_pose[:2], after[2, :2], atol=0.05)


def test_teleport_along_the_loop(sim):
    ref = sim.trajectory("robot").pose_at(np.array([70.0, 72.0]))
    sim.teleport("robot", 10.0, to_time_s=70.0)
    got = sim.trajectory("robot").pose_at(np.array([10.0, 12.0]))
    assert np.allclose(got, ref, atol=1e-3)


def test_teleport_bad_calls(sim):
    with pytest.raises(ParameterError):
        sim.teleport("robot", 5.0)
    with pytest.raises(ParameterError):
        sim.teleport("robot", 5.0, pose=(0, 0, 0), to_time_s=9.0)
    with pytest.raises(ParameterError):
        sim.teleport("ap1", 5.0, pose=(0, 0, 0))
