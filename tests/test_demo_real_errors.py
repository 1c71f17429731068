"""Issue #15 item 4: the demo run replayed offline under the real WiROS bearing-error model
(wiros.demo.real_errors), ROS-free parts: the redrawn bearings and the replay of the three app solvers."""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import yaml

from wiros.demo.real_errors import RealErrorReplay, model_bearings, replay_real_errors
from wiros.sim.bearing_errors import BearingErrorModel
from wiros.sim.engine import Simulator
from wiros.sim.scene import Scene

ROBOT = "robot"


def _records(sim: Simulator, epoch: float, duration_s: float, links: list[tuple[str, str]], rate_hz: float = 5.0):
    """Recorder-style bearing records (t stamp, rx, tx, aoa, sigma, rssi, chan) at the TRUE AoA."""
    out = []
    for rx, tx in links:
        for t in np.arange(0.0, duration_s, 1.0 / rate_hz):
            out.append((epoch + t, rx, tx, sim.ground_truth(rx, tx, float(t)).aoa_rad, 0.1, -50.0, 36))
    return out


def test_model_bearings_keep_time_and_link_and_draw_the_model_errors():
    sc = Scene.load("kidnapped")
    sim = Simulator(sc, seed=3)
    robot = sc.robots[0]
    links = [(robot.rx_id, ap.mac) for ap in sc.aps] + [(ap.rx_id or ap.id, robot.mac) for ap in sc.aps]
    epoch = 1.0e9
    recs = _records(sim, epoch, 60.0, links) + [(epoch + 1.0, robot.rx_id, "02:00:00:00:99:99", 0.0, 0.1, -50, 36)]
    model = BearingErrorModel.resolve("wiros_real")
    bearings, err = model_bearings(sim, recs, epoch, robot.id, model, seed=7)
    assert len(bearings) == len(recs) - 1 == len(err)                 # the foreign transmitter is left out
    assert [b.t for b in bearings] == sorted(r[0] for r in recs[:-1])
    assert {(b.rx_id, b.txmac) for b in bearings} == {(rx, tx.lower()) for rx, tx in links}
    assert all(math.isclose(b.sigma_aoa_rad, math.radians(model.sigma_deg("robust"))) for b in bearings)
    # the records held the true AoA: the error is the model's, at its real-data level (median ~7-9 deg)
    med = math.degrees(float(np.median(err)))
    assert 3.0 < med < 15.0, med
    again, err2 = model_bearings(sim, recs, epoch, robot.id, model, seed=7)
    assert [b.aoa_rad for b in again] == [b.aoa_rad for b in bearings]     # seeded per link
    other, _ = model_bearings(sim, recs, epoch, robot.id, model, seed=8)
    assert [b.aoa_rad for b in other] != [b.aoa_rad for b in bearings]
    # per-link bias: a link's errors share a sign far more often than independent draws would
    by_link: dict[tuple[str, str], list[float]] = {}
    truth = {(r[0], r[1], r[2].lower()): r[3] for r in recs[:-1]}
    for b in bearings:
        by_link.setdefault((b.rx_id, b.txmac), []).append(math.remainder(b.aoa_rad - truth[(b.t, b.rx_id, b.txmac)],
                                                                         2 * math.pi))
    link_means = [abs(np.mean(v)) for v in by_link.values()]
    assert max(link_means) > math.radians(2.0)


def test_replay_runs_the_three_solvers_and_says_what_is_missing(tmp_path):
    # a small run of the kidnapped scene: SLAM (APs unknown), the localizer (APs known) and no IoT devices
    sc = Scene.load("kidnapped")
    sim = Simulator(sc, seed=2)
    robot = sc.robots[0]
    epoch = 2.0e9
    duration = 80.0
    links = [(robot.rx_id, ap.mac) for ap in sc.aps] + [(ap.rx_id or ap.id, robot.mac) for ap in sc.aps]
    recs = _records(sim, epoch, duration, links, rate_hz=4.0)
    traj = sim.trajectory(robot.id)
    t_odom = np.arange(0.0, duration, 0.05)
    odom = [(epoch + t, *traj.pose_at(t)) for t in t_odom]                  # perfect odometry: gain ~1
    aps_doc = {"aps": [{"id": ap.id, "rx_id": ap.rx_id or ap.id, "mac": ap.mac, "array": ap.array.name,
                        "position": [float(ap.pose[0]), float(ap.pose[1])], "yaw_deg": float(ap.pose[2])}
                       for ap in sc.aps]}
    run = tmp_path / "run"
    run.mkdir()
    (run / "aps_known.yaml").write_text(yaml.safe_dump(aps_doc))
    unknown = {"aps": [{k: v for k, v in e.items() if k not in ("position", "yaw_deg")} for e in aps_doc["aps"]]}
    (run / "aps_unknown.yaml").write_text(yaml.safe_dump(unknown))
    cfg = SimpleNamespace(seed=2, slam_params={"slam.bearing_sigma_scale": 2.0}, localizer_params={},
                          iot_params={})
    plan = SimpleNamespace(robot=SimpleNamespace(radio=robot.id, address=robot.rx_id, mac=robot.mac), kidnap=None,
                           nodes={"slam": True, "localizer": True, "iot": True})
    a = SimpleNamespace(cfg=cfg, plan=plan, scene=sc, sim=sim, epoch=epoch)
    rec = SimpleNamespace(bearings={"/all": recs}, odom={"/odom": odom})
    r = replay_real_errors(a, rec, run)
    assert isinstance(r, RealErrorReplay) and r.bearings == len(recs)
    assert 3.0 < r.bearing_median_err_deg < 15.0
    # the localizer knows the APs: sub-metre-ish in a 5 x 10 m room, its 2-sigma ellipses mostly hold the truth
    assert r.localizer_error_pre_kidnap_m < 1.5, r
    assert 0.5 <= r.localizer_coverage_2sigma <= 1.0, r
    assert math.isfinite(r.odometry_ate_pre_kidnap_m) and r.odometry_ate_pre_kidnap_m < 1e-6
    assert r.aps_mapped.endswith("/4")
    assert r.missing.get("devices") == "scene kidnapped has no IoT devices"
    s = r.summary()
    assert s["real_model_bearings"] == len(recs) and s["real_model_devices_missing"] == r.missing["devices"]
    # nothing recorded: a reason, no exception
    empty = replay_real_errors(a, SimpleNamespace(bearings={}, odom={}), run)
    assert empty.missing == {"all": "no bearing was recorded"} and empty.bearings == 0
    assert Path(run / "aps_known.yaml").exists()
