"""Smoke test of every shipped scenario: short run, files present and consistent with the scene."""

import numpy as np
import pytest
import yaml

from wiros.arrays import ArrayGeometry
from wiros.cli import main
from wiros.csi.nexmon import decode_datagram
from wiros.csi.pcap import read_udp
from wiros.sim import Scene, available_scenes
from wiros.sim.motion import read_pose_csv


def test_all_scenarios_shipped():
    assert {"calibration", "kidnapped", "slam", "iot", "enterprise"} <= set(available_scenes())


@pytest.mark.parametrize("name", ["calibration", "kidnapped", "slam", "iot", "enterprise"])
def test_scenario_output_matches_scene(tmp_path, name):
    out = tmp_path / name
    assert main(["sim", name, "--out", str(out), "--duration", "1", "--seed", "3", "--no-progress"]) == 0
    scene = Scene.load(name)
    caps = yaml.safe_load((out / "captures.yaml").read_text())["captures"]
    assert [c["radio"] for c in caps] == scene.capture["receivers"]
    macs = {r.mac for r in scene.radios}
    for c in caps:
        rec = read_udp(out / c["file"])
        assert len(rec) == c["datagrams"] > 0
        assert set(rec.src) == {c["rx_id"]}
        d = decode_datagram(rec.payloads[0])
        assert d.mac in macs and d.chanspec.centre_channel == c["centre_channel"] and d.bw_mhz == c["bw_mhz"]
        truth = np.genfromtxt(out / f"truth_{c['rx_id']}.csv", delimiter=",", names=True, dtype=None,
                              encoding=None)
        assert np.atleast_1d(truth).size == c["frames"]
        geom = ArrayGeometry.from_yaml(out / f"array_{c['radio']}.yaml")
        assert np.allclose(geom.positions_m, scene.radio(c["radio"]).array.positions_m)
    aps = yaml.safe_load((out / "aps.yaml").read_text())["aps"]
    assert [(a["id"], a["rx_id"], a["mac"]) for a in aps] == [(a.id, a.rx_id, a.mac) for a in scene.aps]
    assert all(np.allclose(a["position"], s.pose[:2]) for a, s in zip(aps, scene.aps))
    truth = yaml.safe_load((out / "truth.yaml").read_text())
    assert {r["id"] for r in truth["radios"]} == {r.id for r in scene.radios}
    assert len(truth["offsets"]) == len(caps) and all(len(o["phase_rad"]) == 4 for o in truth["offsets"])
    t, poses = read_pose_csv(out / "poses.csv")
    t_o, odom = read_pose_csv(out / "odom.csv")
    assert t[0] == 0 and t[-1] >= 1.0 - 1e-6 and np.array_equal(t, t_o)
    assert np.allclose(poses[0], odom[0])
    assert np.all(np.abs(poses[:, 2]) <= np.pi + 1e-9)
