"""Engine rules: tuning, reproducibility, resets, window tiling, datagram counts, bad input."""

import numpy as np
import pytest

from wiros.errors import ParameterError
from wiros.sim import Scene, SceneError, Simulator, UnknownNode

SCENE = {
    "name": "t",
    "walls": [{"polygon": [[0, 0], [6, 0], [6, 6], [0, 6]]}],
    "aps": [{"id": "ap1", "position": [1, 1], "array": "square_0019", "channel": 36, "rate_hz": 20},
            {"id": "ap2", "position": [5, 1], "array": "square_0019", "channel": 149, "rate_hz": 20}],
    "robots": [{"id": "robot", "array": "rtac86u_ula", "channel": 36,
                "trajectory": {"type": "waypoints", "points": [[2, 2], [4, 4]], "speed_mps": 0.5}}],
    "devices": [{"id": "phone", "position": [3, 5], "channel": 36, "bw_mhz": 80, "rate_hz": 10}],
}


def test_other_channel_transmitters_are_unheard():
    sim = Simulator(Scene.from_dict(SCENE), seed=1)
    heard = {f.tx_id for f in sim.frames("robot", 0, 1)}
    assert heard == {"ap1", "phone"}
    sim.tune("robot", 149, 80)
    assert {f.tx_id for f in sim.frames("robot", 0, 1)} == {"ap2"}
    sim.tune("robot", 149, 20)
    assert sim.frames("robot", 0, 1) == []
    sim.tune("robot", 36, 80, mac_filter=("02:00:00:00:02:01",))   # first two bytes only, like the firmware
    assert {f.tx_id for f in sim.frames("robot", 0, 1)} == {"ap1", "phone"}
    sim.tune("robot", 36, 80, mac_filter=("aa:bb:00:00:00:00",))
    assert sim.frames("robot", 0, 1) == []


def test_reproducible_and_windows_tile():
    a = Simulator(Scene.from_dict(SCENE), seed=5)
    b = Simulator(Scene.from_dict(SCENE), seed=5)
    fa = a.frames("robot", 0, 1)
    fb = b.frames("robot", 0.5, 1) and b.frames("robot", 0, 0.5) + b.frames("robot", 0.5, 1)
    assert [(f.t, f.tx_id, f.seq) for f in fa] == [(f.t, f.tx_id, f.seq) for f in fb]
    assert all(np.array_equal(x.csi, y.csi) and x.rssi_dbm == y.rssi_dbm for x, y in zip(fa, fb))
    c = Simulator(Scene.from_dict(SCENE), seed=6).frames("robot", 0, 1)
    assert not np.allclose(c[0].csi, fa[0].csi)


def test_reset_redraws_chain_offsets():
    sim = Simulator(Scene.from_dict(SCENE), seed=2)
    before = sim.true_offsets("robot").phase_rad.copy()
    assert np.array_equal(before, sim.true_offsets("robot").phase_rad)
    sim.reset("robot")
    after = sim.true_offsets("robot").phase_rad
    assert not np.allclose(before, after)


def test_offsets_are_what_the_csi_carries():
    cfg = {"all": False, "chain_offsets": True}
    sim = Simulator(Scene.from_dict({**SCENE, "impairments": cfg}), seed=3)
    clean = Simulator(Scene.from_dict({**SCENE, "impairments": {"all": False}}), seed=3)
    f, g = sim.frames("robot", 0, 0.2)[0], clean.frames("robot", 0, 0.2)[0]
    from wiros.csi.channels import subcarrier_frequencies_hz
    fac = sim.true_offsets("robot").factor(subcarrier_frequencies_hz(f.chan, 80), f.t)
    tx = sim.true_offsets(f.tx_id, 36, 80).factor(subcarrier_frequencies_hz(f.chan, 80), f.t)
    expected = g.csi * fac[:, :, None] * tx[:, None, :]
    # both frames are AGC-normalised to the same RMS and offsets are unit-modulus, so they match exactly
    assert np.allclose(f.csi, expected, atol=1e-9 * np.abs(expected).max())


def test_datagrams_one_per_chain_and_masks():
    sim = Simulator(Scene.from_dict(SCENE), seed=1)
    frames = sim.frames("robot", 0, 0.5)
    n_streams = {"ap1": 4, "phone": 1}
    assert len(sim.datagrams("robot", 0, 0.5)) == sum(4 * n_streams[f.tx_id] for f in frames)
    sim.tune("robot", 36, 80, core_mask=0b0011, nss_mask=0b0001)
    assert len(sim.datagrams("robot", 0, 0.5)) == 2 * len(frames)


def test_rssi_falls_with_distance():
    sc = {"name": "d", "aps": [{"id": "rx", "position": [0, 0], "rate_hz": 0},
                               {"id": "near", "position": [1, 0], "rate_hz": 10},
                               {"id": "far", "position": [30, 0], "rate_hz": 10}],
          "impairments": {"rssi_sigma_db": 0.0}}
    sim = Simulator(Scene.from_dict(sc), seed=0)
    rssi = {f.tx_id: f.rssi_dbm for f in sim.frames("rx", 0, 0.2)}
    assert rssi["near"] - rssi["far"] == pytest.approx(20 * np.log10(30), abs=1.0)


def test_bad_input_is_typed():
    sim = Simulator(Scene.from_dict(SCENE))
    with pytest.raises(UnknownNode):
        sim.frames("nobody", 0, 1)
    with pytest.raises(ParameterError):
        sim.tune("robot", 37, 80)
    with pytest.raises(ParameterError):
        sim.frames("robot", 1, 0)
    with pytest.raises(ParameterError):
        sim.tuning("phone")


@pytest.mark.parametrize("text, problem", [
    ("aps: [", "not valid YAML"),
    ("- 1\n- 2", "mapping"),
    ("aps: [{id: a}]", "position"),
    ("aps: [{id: a, position: [0, 0], channel: 37}]", "channel"),
    ("aps: [{id: a, position: [0, 0], mac: 'zz'}]", "MAC"),
    ("aps: [{id: a, position: [0, 0]}, {id: a, position: [1, 0]}]", "duplicate"),
    ("robots: [{id: r}]", "trajectory"),
    ("walls: [{from: [0, 0], to: [0, 0]}]", "zero-length"),
    ("aps: [{id: a, position: [0, 0], rx_id: 10.0.0.1}]", "loopback"),
    ("bogus: 1", "unknown top-level"),
])
def test_bad_scene_files(tmp_path, text, problem):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(SceneError) as exc:
        Scene.load(p)
    assert str(p) in str(exc.value) and problem in str(exc.value)


def test_missing_scene_file(tmp_path):
    with pytest.raises(SceneError, match="not found"):
        Scene.load(tmp_path / "none.yaml")


def test_window_batch_equals_frames_generated_one_by_one():
    sim = Simulator(Scene.from_dict(SCENE), seed=9)
    batch = sim.frames("robot", 0.0, 1.0)                    # moving receiver: traced per frame in one pass
    assert len(batch) > 10 and len({f.tx_id for f in batch}) == 2
    for f in batch:
        one = sim.frame("robot", f.tx_id, f.t, f.seq)
        assert (one.t, one.tx_id, one.rssi_dbm, one.phy_status) == (f.t, f.tx_id, f.rssi_dbm, f.phy_status)
        assert f.csi.shape == one.csi.shape and f.csi.flags.c_contiguous
        assert np.allclose(f.csi, one.csi, rtol=0, atol=1e-12 * np.abs(one.csi).max())


def test_streaming_windows_match_one_shot_windows(monkeypatch):
    """Short windows are served from a look-ahead batch; state changes between windows must invalidate it."""
    from wiros.sim import engine

    def run(lookahead_s: float) -> list:
        monkeypatch.setattr(engine, "LOOKAHEAD_S", lookahead_s)
        sim = Simulator(Scene.from_dict(SCENE), seed=3)
        sim.set_transmit("ap1", 200)
        t, out = 0.0, []
        changes = {10: lambda: sim.tune("robot", 36, 80, core_mask=0b0110), 18: lambda: sim.set_transmit("phone", 0),
                   26: lambda: sim.impairments.reset("ap1"),    # what the virtual router does for a rebooted beacon
                   34: lambda: sim.reset("robot"), 42: lambda: sim.set_transmit("phone", 50, nss=1)}
        for step in range(50):
            w = (0.02, 0.0, 0.013, 0.02, 0.031)[step % 5]      # every change lands inside a look-ahead batch
            out.append(sim.datagrams("robot", t, t + w))
            t += w
            changes.get(step, lambda: None)()
        return out

    streamed, one_shot = run(0.25), run(0.0)
    assert sum(map(len, one_shot)) > 1000
    assert streamed == one_shot
