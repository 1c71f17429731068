"""The bearing node in a subprocess (loopback DDS), fed simulated Wifi messages from the test: Bearing and
BearingEstimate carry the original stamp and the right AoA of a line-of-sight channel, images have sane dims, a key
without calibration raises a warning, bad input is counted and never published as NaN; the params file matches."""

from __future__ import annotations

import copy
import math
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from ros_helpers import ros_test_node, spawn_ros_process, spin_until, stop_process
from wiros.arrays import rtac86u_ula
from wiros.bearing.calibration import Calibration, save_calibration
from wiros.bearing.preprocess import subcarrier_plan
from wiros.convention import fold_to_front, wrap_angle
from wiros.csi.channels import channel_frequency_hz
from wiros.csi.frames import Frame
from wiros.sim.engine import Simulator
from wiros.sim.scene import Scene

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg")

RX = "127.0.0.2"
OTHER_RX = "127.0.0.9"          # a receiver without calibration
TRUE_AOA_DEG = 30.0
CONFIG = Path(__file__).resolve().parents[1] / "wiros" / "config" / "bearing_node.yaml"


def _los_sim() -> Simulator:
    """No walls: one line-of-sight path from a beacon at 3 m, 30° off the robot array's +x axis."""
    r = 3.0
    pos = [r * math.cos(math.radians(TRUE_AOA_DEG)), r * math.sin(math.radians(TRUE_AOA_DEG))]
    scene = Scene.from_dict({
        "name": "los_node_test",
        "defaults": {"channel": 157, "bw_mhz": 80, "tx_power_dbm": 20, "noise_figure_db": 7},
        "aps": [{"id": "beacon", "position": pos, "array": "single", "rate_hz": 20}],
        "robots": [{"id": "robot", "array": "rtac86u_ula", "rx_id": RX,
                    "trajectory": {"type": "static", "pose": [0.0, 0.0, 0.0]}}],
    })
    return Simulator(scene, seed=4, duration_s=10.0)


def _frame(sf, rx_id: str, t: float) -> Frame:
    csi = np.asarray(sf.csi)
    valid = np.any(csi != 0, axis=0)
    return Frame(csi=csi, valid=valid, txmac=sf.tx_mac, seq=sf.seq, chan=sf.chan, bw_mhz=sf.bw_mhz,
                 rssi_dbm=sf.rssi_dbm, t=t, rx_id=rx_id)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    sim = _los_sim()
    frames = [f for f in sim.frames("robot", 1.0, 2.0) if f.tx_id == "beacon"][:6]
    assert len(frames) >= 4
    chan, bw = frames[0].chan, frames[0].bw_mhz
    freqs = channel_frequency_hz(chan) + subcarrier_plan(bw).baseband_hz
    f = sim.true_offsets("robot").factor(freqs)
    corr = np.conj(f * np.conj(f[:, :1]))                 # exact correction, chain 0 as reference
    corr = corr / np.abs(corr)
    cal_dir = tmp_path_factory.mktemp("cal")
    save_calibration(Calibration(RX, chan, bw, corr, rtac86u_ula(), "test/exact"), cal_dir)
    truth = float(fold_to_front(sim.ground_truth("robot", "beacon", frames[0].t).aoa_rad))
    assert abs(math.degrees(truth) - TRUE_AOA_DEG) < 0.5
    return frames, cal_dir, truth


def _run_node(params: dict[str, str]):
    args = ["python", "-m", "wiros.ros.bearing_node", "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return spawn_ros_process(args)


def test_node_end_to_end(setup):
    from rf_msgs.msg import Bearing, BearingEstimate, CsiStatus, Profile, Wifi
    from sensor_msgs.msg import Image
    from visualization_msgs.msg import Marker

    from wiros.ros.convert import frame_to_wifi_msg

    frames, cal_dir, truth = setup
    proc = _run_node({"array": "rtac86u_ula", "calibration": str(cal_dir), "window": "1",
                      "profile_period_s": "0.0", "rssi_threshold_dbm": "-100.0", "status_period_s": "0.3"})
    got: dict[str, list] = {k: [] for k in ("bearing", "estimate", "profile", "pinfo", "channel", "cinfo",
                                            "marker", "status")}
    try:
        with ros_test_node("bearing_node_test") as node:
            pub = node.create_publisher(Wifi, "csi", 50)
            for name, typ, topic in (("bearing", Bearing, "bearing"), ("estimate", BearingEstimate,
                                     "bearing_estimate"), ("profile", Image, "profile/image"),
                                     ("pinfo", Profile, "profile/info"), ("channel", Image, "channel/image"),
                                     ("cinfo", Profile, "channel/info"), ("marker", Marker, "bearing_marker"),
                                     ("status", CsiStatus, "status")):
                node.create_subscription(typ, topic, lambda m, n=name: got[n].append(m), 50)
            assert spin_until(node, lambda: pub.get_subscription_count() > 0
                              and node.count_publishers("bearing_estimate") > 0, 30.0), \
                f"node did not come up: {stop_process(proc)}"
            time.sleep(0.5)                                  # let discovery of our subscribers settle
            good = [_frame(sf, RX, 1000.0 + 0.25 * i) for i, sf in enumerate(frames[:4])]
            stamps = [(frame_to_wifi_msg(f).header.stamp.sec, frame_to_wifi_msg(f).header.stamp.nanosec)
                      for f in good]
            uncal = _frame(frames[4], OTHER_RX, 1002.0)
            nan = copy.copy(good[0])
            nan.csi = np.array(nan.csi)
            nan.csi[100, 1, 0] = np.nan
            nan.t = 1003.0
            wide = frame_to_wifi_msg(good[1])
            wide.bw = 160                                     # wrong bandwidth for the CSI it carries
            for f in good:
                pub.publish(frame_to_wifi_msg(f))
                spin_until(node, lambda: False, 0.1)
            for m in (frame_to_wifi_msg(uncal), frame_to_wifi_msg(nan), wide):
                pub.publish(m)
                spin_until(node, lambda: False, 0.1)
            assert spin_until(node, lambda: len(got["estimate"]) >= 5 and len(got["bearing"]) >= 5, 20.0), \
                f"bearings: {len(got['bearing'])}, estimates: {len(got['estimate'])}"

            def drops_seen() -> bool:
                reasons = {}
                for s in got["status"]:
                    reasons.update(dict(zip(s.drop_reasons, s.drop_counts)))
                return reasons.get("nan_csi", 0) >= 1 and reasons.get("unknown_bw", 0) >= 1

            assert spin_until(node, drops_seen, 10.0), [(s.rx_id, list(s.drop_reasons)) for s in got["status"]]
            assert spin_until(node, lambda: any(s.rx_id == OTHER_RX and s.message for s in got["status"]), 5.0)
    finally:
        out, err = stop_process(proc)

    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in got["estimate"]}
    for st in stamps:                                          # the original stamps, not the node's clock
        assert st in by_stamp, (st, list(by_stamp))
        e = by_stamp[st]
        assert e.calibrated and e.rx_id == RX and not e.has_aod and math.isnan(e.aod_rad)
        assert abs(math.degrees(wrap_angle(e.aoa_rad - truth))) < 2.0
        assert 0 < e.sigma_aoa_rad < math.radians(5)
    bearing_stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in got["bearing"]}
    assert set(stamps) <= bearing_stamps
    for m in got["bearing"] + got["estimate"]:                 # never NaN, never the NaN frame's stamp
        aoa = m.aoa[0] if hasattr(m, "aoa") else m.aoa_rad
        assert math.isfinite(aoa)
        assert (m.header.stamp.sec, m.header.stamp.nanosec) != (1003, 0)
    b = [m for m in got["bearing"] if (m.header.stamp.sec, m.header.stamp.nanosec) == stamps[0]][0]
    assert len(b.aoa) == 1 and b.n_rx == 4 and list(b.txmac) == list(frame_to_wifi_msg(good[0]).txmac)
    uncal_est = [e for e in got["estimate"] if e.rx_id == OTHER_RX]
    assert uncal_est and not uncal_est[0].calibrated
    # images: profile rows = range bins, columns = angle bins, rgb8; channel: subcarrier columns
    assert got["profile"] and got["pinfo"] and got["channel"] and got["cinfo"]
    img, info = got["profile"][0], got["pinfo"][0]
    assert img.encoding == "rgb8" and (img.height, img.width) == (info.n_range, info.n_theta) == (100, 181)
    assert len(img.data) == img.height * img.step and img.step == 3 * img.width
    assert info.kind == "aoa_tof" and info.theta_min_rad < info.theta_max_rad
    ch, cinfo = got["channel"][0], got["cinfo"][0]
    assert ch.width == 234 and ch.height > 0 and cinfo.kind == "mag_phase"
    # the image is not blank: the profile peak column is near the true AoA
    pix = np.frombuffer(bytes(img.data), np.uint8).reshape(img.height, img.width, 3).astype(int).sum(axis=2)
    col = int(np.argmax(pix.max(axis=0)))
    theta = np.linspace(info.theta_min_rad, info.theta_max_rad, info.n_theta)
    assert abs(math.degrees(theta[col] - truth)) < 3.0
    assert got["marker"] and got["marker"][0].type == Marker.ARROW
    # status: missing-calibration warning for the uncalibrated key, loaded for the calibrated one
    st_other = [s for s in got["status"] if s.rx_id == OTHER_RX][-1]
    assert not st_other.calibration_loaded and "no calibration" in st_other.message
    st_rx = [s for s in got["status"] if s.rx_id == RX and s.bw == 80][-1]
    assert st_rx.calibration_loaded and st_rx.frames_published >= 4
    assert "no calibration" in err and OTHER_RX in err


def test_invalid_parameters_exit_2():
    proc = _run_node({"algorithm": "nonsense", "window": "0"})
    try:
        rc = proc.wait(timeout=30)
    finally:
        out, err = stop_process(proc)
    assert rc == 2
    assert "algorithm" in err and "window" in err


def test_params_file_lists_every_parameter_with_its_default():
    from wiros.ros.bearing_node import PARAMETERS

    data = yaml.safe_load(CONFIG.read_text())
    params = data["/**"]["ros__parameters"]
    assert set(params) == set(PARAMETERS)
    for name, (default, _) in PARAMETERS.items():
        assert params[name] == default and type(params[name]) is type(default), name
