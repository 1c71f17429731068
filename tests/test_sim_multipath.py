"""Image-source geometry: mirror paths, visibility, obstacles, second order."""

import numpy as np
import pytest

from wiros.convention import SPEED_OF_LIGHT_M_S
from wiros.sim.multipath import Segments, to_path_arrays, to_path_batch, trace, trace_batch


def segs(*walls, refl=-0.5, att=0.0):
    p = np.array(walls, dtype=float)
    return Segments(p[:, 0], p[:, 1], np.full(len(p), refl), np.full(len(p), att))


def test_single_wall_gives_mirror_image_path():
    tx, rx = np.array([0.0, 0.0]), np.array([4.0, 0.0])
    s = segs([[-10, 2], [10, 2]])
    paths = trace(tx, rx, s)
    assert [p.order for p in paths] == [0, 1]
    refl = paths[1]
    image = np.array([0.0, 4.0])                   # tx mirrored across y = 2
    assert refl.length_m == pytest.approx(np.linalg.norm(rx - image))
    assert np.allclose(refl.vertices[1], [2.0, 2.0])
    pa = to_path_arrays(paths, tx_yaw_rad=0.0, rx_yaw_rad=np.pi / 2, carrier_hz=5.21e9)
    assert pa.delay_s[1] == pytest.approx(np.sqrt(32.0) / SPEED_OF_LIGHT_M_S)
    assert pa.aod_rad[1] == pytest.approx(np.pi / 4)                 # toward the bounce point, tx frame
    assert pa.aoa_rad[1] == pytest.approx(3 * np.pi / 4 - np.pi / 2)  # toward the bounce point, rx frame
    assert pa.aoa_rad[0] == pytest.approx(np.pi / 2)                 # LoS toward tx (at -x) in a frame yawed 90°
    wl = SPEED_OF_LIGHT_M_S / 5.21e9
    assert abs(pa.gain[1]) == pytest.approx(0.5 * wl / (4 * np.pi * np.sqrt(32.0)))
    assert pa.gain[1].real < 0


def test_reflection_point_outside_segment_gives_no_path():
    tx, rx = np.array([0.0, 0.0]), np.array([4.0, 0.0])
    assert [p.order for p in trace(tx, rx, segs([[3, 2], [10, 2]]))] == [0]   # bounce would be at x = 2
    assert [p.order for p in trace(tx, rx, segs([[2.5, 2], [3, 2]]))] == [0]


def test_wall_behind_link_side_gives_no_path():
    # tx and rx on opposite sides of the wall line: no specular reflection
    assert [p.order for p in trace([0, 0], [0, 4], segs([[-5, 2], [5, 2]]))] == [0]


def test_obstacle_attenuates_crossing_legs_only():
    s = Segments(np.array([[2.0, -1.0]]), np.array([[2.0, 1.0]]), np.zeros(1), np.array([20.0]))
    paths = trace([0, 0], [4, 0], s)
    assert len(paths) == 1 and paths[0].amplitude == pytest.approx(0.1)
    assert trace([0, 0], [4, 3], s)[0].amplitude == pytest.approx(1.0)    # passes beside it


def test_second_order_in_a_corner():
    s = segs([[-10, 2], [10, 2]], [[5, -10], [5, 10]])
    paths = trace([0, 0], [4, 0], s)
    second = [p for p in paths if p.order == 2]
    # ceiling-then-side-wall is valid; side-wall-then-ceiling would need its second bounce at x = 7 > 5: invalid
    assert [p.walls for p in second] == [(0, 1)]
    for p in second:
        # unfolded length = distance from rx to the double image of tx
        w1, w2 = p.walls
        img = np.array([0.0, 0.0])
        for w in (w1, w2):
            img = np.array([10 - img[0], img[1]]) if w == 1 else np.array([img[0], 4 - img[1]])
        assert p.length_m == pytest.approx(np.linalg.norm(np.array([4.0, 0.0]) - img))
        assert p.amplitude == pytest.approx(0.25)


def _room_with_partition() -> Segments:
    # a 6 x 4 room (reflecting, lossy outer walls) with a lossy reflecting partition and a pillar
    p0 = np.array([[0, 0], [6, 0], [6, 4], [0, 4], [3, 1], [4.5, 2.5]], dtype=float)
    p1 = np.array([[6, 0], [6, 4], [0, 4], [0, 0], [3, 3], [4.5, 3.2]], dtype=float)
    return Segments(p0, p1, np.array([-0.6, -0.5, -0.4, -0.7, -0.3, 0.0]), np.array([10, 10, 10, 10, 6, 12.0]))


def test_reflecting_lossy_wall_does_not_attenuate_its_own_bounce():
    s = _room_with_partition()
    paths = trace([1, 2], [2, 2.5], s, max_order=1)
    by_walls = {p.walls: p for p in paths}
    # bounce off the partition (wall 4): only its reflection coefficient, no 6 dB for touching it
    assert by_walls[(4,)].amplitude == pytest.approx(-0.3)
    # a link through the partition loses its 6 dB
    assert trace([1, 2], [5, 2], s, max_order=0)[0].amplitude == pytest.approx(10 ** (-6 / 20))


def test_batch_trace_equals_tracing_each_pose():
    s = _room_with_partition()
    rng = np.random.default_rng(4)
    tx = rng.uniform([0.2, 0.2], [5.8, 3.8], (40, 2))
    rx = np.broadcast_to(np.array([5.0, 1.0]), (40, 2))
    tx[7] = rx[7]                                    # coincident ends: no LoS for that pose only
    tx_yaw, rx_yaw = rng.uniform(-3, 3, 40), 0.4
    batch = trace_batch(tx, rx, s)
    pb = to_path_batch(batch, tx_yaw, rx_yaw, 5.21e9)
    assert not batch.valid[7, list(batch.order).index(0)] and batch.valid[:7, 0].all()
    for i in range(40):
        single = trace(tx[i], rx[i], s)
        assert [p.walls for p in batch.paths(i)] == [p.walls for p in single]
        for a, b in zip(batch.paths(i), single):
            assert np.array_equal(a.vertices, b.vertices) and a.amplitude == b.amplitude
        ref, got = to_path_arrays(single, tx_yaw[i], rx_yaw, 5.21e9), pb.frame(i)
        for name in ("gain", "delay_s", "aoa_rad", "aod_rad", "order"):
            assert np.array_equal(getattr(ref, name), getattr(got, name)), name
    # invalid entries carry nothing into a channel
    assert np.all(pb.gain[~pb.valid] == 0)
