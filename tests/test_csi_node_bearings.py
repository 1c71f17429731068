"""csi_node with ``bearings: true`` (separate processes, loopback DDS), fed by a virtual router: its in-process
``bearing_estimate`` equals what a separate bearing node computes from the node's ``csi`` messages (AoA within
0.01 deg), ``bearing_status`` counts every assembled frame once (frames in = bearings + drops by reason), and the
``csi`` topic, not built while nobody subscribes, reaches a subscriber that appears later. Plus the parameter
handling: the ``bearing.*`` table is bearing_node's, its problems are named and exit 2."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from ros_helpers import ros_processes, ros_test_node, spin_until, stop_process, wait_for_line  # noqa: E402,F401
from sshd_fixture import start_router, stop_router  # noqa: E402

from wiros.csi.channels import encode_chanspec  # noqa: E402
from wiros.csi.nexmon import encode_datagram_4366c0  # noqa: E402
from wiros.csi.router_commands import configure_command  # noqa: E402
from wiros.errors import ParameterError  # noqa: E402
from wiros.ros import bearing_params, csi_bearings  # noqa: E402
from wiros.ros.convert import time_from_msg  # noqa: E402
from wiros.sim.control import ControlClient  # noqa: E402

ROUTER = "127.0.0.2"
SCENE = f"""\
name: csi-node-bearings-test
walls:
  - {{polygon: [[0, 0], [8, 0], [8, 6], [0, 6]], reflection: -0.3}}
aps:
  - {{id: ap, mac: "02:00:00:00:01:01", position: [4, 4], array: square_0019, channel: 36, bw_mhz: 80, rate_hz: 40,
     ssid: t}}
robots:
  - {{id: r1, mac: "02:00:00:00:00:01", array: rtac86u_ula, rx_id: {ROUTER},
     trajectory: {{type: static, pose: [2.0, 1.0, 90]}}}}
"""
N_BAD = 5                     # single-chain frames sent from the router's address: counted missing_chains drops


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stamp(m) -> tuple[int, int, bytes]:
    return m.header.stamp.sec, m.header.stamp.nanosec, bytes(m.txmac)


def _send_single_chain_frames(port: int) -> None:
    chanspec = encode_chanspec(36, 80)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((ROUTER, 0))
        for n in range(1, N_BAD + 1):
            d = encode_datagram_4366c0([1000.0 + 10j * k for k in range(256)], mac="aa:bb:cc:dd:ee:01", seq=16 * n,
                                       core=0, nss=0, chanspec=chanspec)
            s.sendto(d, ("127.0.0.1", port))
            time.sleep(0.1)                      # > frame_timeout_s: each is emitted as its own frame


@pytest.mark.ros
@pytest.mark.slow
@pytest.mark.timeout(180)
def test_in_process_bearings_equal_bearing_node_and_every_frame_counted(ros_processes, tmp_path):
    from rf_msgs.msg import BearingEstimate, CsiStatus, Wifi

    scene = tmp_path / "scene.yaml"
    scene.write_text(SCENE)
    port = _free_udp_port()
    router = start_router("r1", ROUTER, ("127.0.0.1", port), tmp_path / "router", scene=scene, ssh="none",
                          registry=tmp_path / "registry")
    try:
        params = tmp_path / "csi.yaml"
        params.write_text(yaml.safe_dump({"/**": {"ros__parameters": {
            "configure_router": False, "router_address": ROUTER, "udp_bind_address": "127.0.0.1", "udp_port": port,
            "channel": 36, "bw": 80, "status_period_s": 0.5, "publish_depth": 100, "bearings": True,
            "bearing.window": 1, "bearing.rssi_threshold_dbm": -100.0}}}))
        csi = ros_processes(["python", "-m", "wiros.ros.csi_node", "--ros-args", "-r", "__ns:=/a", "--params-file",
                             str(params)], {"RCUTILS_LOGGING_USE_STDOUT": "1"})
        wait_for_line(csi, "in-process bearings", timeout_s=30)
        got: dict[str, list] = {"a": [], "b": [], "wifi": [], "bstatus": [], "status": []}
        with ros_test_node("csi_bearings_test") as node:
            node.create_subscription(BearingEstimate, "/a/bearing_estimate", got["a"].append, 500)
            node.create_subscription(BearingEstimate, "/b/bearing_estimate", got["b"].append, 500)
            node.create_subscription(CsiStatus, "/a/bearing_status", got["bstatus"].append, 50)
            node.create_subscription(CsiStatus, "/a/status", got["status"].append, 50)
            assert spin_until(node, lambda: node.count_publishers("/a/bearing_estimate") > 0
                              and len(got["bstatus"]) > 0, 30), "csi node did not come up"
            time.sleep(0.5)                                   # let the node match our subscriptions
            with ControlClient(router.control) as ctl:        # start the stream
                assert ctl.exec(command=configure_command(36, 80))["rc"] == 0
            # 1. nobody subscribes to csi: bearings flow anyway
            assert spin_until(node, lambda: len(got["a"]) >= 20, 30), len(got["a"])
            assert node.count_subscribers("/a/csi") == 0
            # 2. a bearing node and a test subscriber appear on csi later: both start getting it
            bearing = ros_processes(["python", "-m", "wiros.ros.bearing_node", "--ros-args", "-r", "__ns:=/b",
                                     "-r", "csi:=/a/csi", "-p", "window:=1", "-p", "rssi_threshold_dbm:=-100.0",
                                     "-p", "publish_profile:=false", "-p", "publish_channel:=false",
                                     "-p", "publish_marker:=false", "-p", "queue_depth:=100"])
            node.create_subscription(Wifi, "/a/csi", got["wifi"].append, 100)
            assert spin_until(node, lambda: len(got["b"]) >= 40 and len(got["wifi"]) >= 20, 60), \
                (len(got["b"]), len(got["wifi"]), bearing.poll())
            _send_single_chain_frames(port)
            spin_until(node, lambda: False, 0.5)
            stop_router(router)
            t_stop = time.time()

            def settled() -> bool:     # a receiver status and a bearing status taken after everything was handled
                if not got["status"] or not got["bstatus"]:
                    return False
                st, bst = got["status"][-1], got["bstatus"][-1]
                fresh = min(time_from_msg(st.header.stamp), time_from_msg(bst.header.stamp)) > t_stop + 1.0
                return fresh and bst.datagrams_received == st.frames_published
            assert spin_until(node, settled, 20), (got["status"][-1:], got["bstatus"][-1:])
            spin_until(node, lambda: False, 0.5)
        assert csi.poll() is None and bearing.poll() is None
    finally:
        stop_router(router)

    # every frame counted once: frames assembled = frames in = bearings + drops by reason
    st, bst = got["status"][-1], got["bstatus"][-1]
    drops = dict(zip(bst.drop_reasons, bst.drop_counts))
    assert bst.rx_id == ROUTER and bst.bw == 80 and bst.state in ("streaming", "stopped")
    assert bst.datagrams_received == st.frames_published == bst.frames_published + sum(drops.values())
    assert drops.get("missing_chains", 0) >= N_BAD, drops
    assert bst.frames_published == len(got["a"]) and len(got["a"]) >= 60
    # the same bearings as the bearing node's from the csi messages it got (AoA within 0.01 deg, sigma 1 %)
    a = {_stamp(m): m for m in got["a"]}
    b = {_stamp(m): m for m in got["b"]}
    common = set(a) & set(b)
    assert len(common) >= 40 and len(common) >= 0.95 * len(b), (len(common), len(b))
    for k in common:
        ma, mb = a[k], b[k]
        assert abs(math.degrees(ma.aoa_rad - mb.aoa_rad)) < 0.01, (ma.aoa_rad, mb.aoa_rad)
        assert abs(ma.sigma_aoa_rad - mb.sigma_aoa_rad) <= 0.01 * mb.sigma_aoa_rad
        assert (ma.rx_id, ma.seq, ma.chan, ma.bw, ma.algorithm, ma.calibrated, ma.header.frame_id) == \
            (mb.rx_id, mb.seq, mb.chan, mb.bw, mb.algorithm, mb.calibrated, mb.header.frame_id)
        assert math.isfinite(ma.aoa_rad) and 0 < ma.sigma_aoa_rad < math.pi
    # the late csi subscriber got the frames behind the bearings it saw
    wifi = {(m.header.stamp.sec, m.header.stamp.nanosec, bytes(m.txmac)) for m in got["wifi"]}
    assert len(wifi & set(a)) >= 0.9 * len(got["wifi"]) - N_BAD
    assert all(m.n_sub == 256 and len(m.csi_real) == 256 * 16 for m in got["wifi"])


@pytest.mark.ros
@pytest.mark.timeout(60)
def test_bad_bearing_parameters_exit_2_only_with_bearings(ros_processes):
    base = ["python", "-m", "wiros.ros.csi_node", "--ros-args", "-r", "__ns:=/p", "-p", "configure_router:=false",
            "-p", f"router_address:={ROUTER}", "-p", "udp_bind_address:=127.0.0.1", "-p", f"udp_port:={_free_udp_port()}",
            "-p", "bearing.algorithm:=nonsense", "-p", "bearing.window:=0"]
    bad = ros_processes(base + ["-p", "bearings:=true"])
    rc = bad.wait(timeout=30)
    _, err = stop_process(bad)
    assert rc == 2 and "bearing.*" in err and "algorithm 'nonsense' unknown" in err and "window" in err
    ignored = ros_processes(base, {"RCUTILS_LOGGING_USE_STDOUT": "1"})   # bearings off: bearing.* unused
    wait_for_line(ignored, "listening on UDP", timeout_s=30)
    assert ignored.poll() is None


def test_stage_parameters_are_bearing_nodes_prefixed():
    assert set(csi_bearings.PARAMETERS) == {"bearing." + n for n in bearing_params.STAGE_PARAMETERS}
    for name in bearing_params.STAGE_PARAMETERS:
        assert csi_bearings.PARAMETERS["bearing." + name] == bearing_params.PARAMETERS[name]
    cfg = csi_bearings.validate_stage_config({"bearing.window": 3, "bearing.algorithm": "fft", "channel": 36})
    assert (cfg.window, cfg.algorithm, cfg.n_theta) == (3, "fft", 181)
    pipeline = bearing_params.make_pipeline(cfg)
    assert pipeline.window == 3 and pipeline.algorithm == "fft" and pipeline.monitor is not None
    with pytest.raises(ParameterError, match=r"bearing\.\*: .*n_theta must be in 3\.\.4096"):
        csi_bearings.validate_stage_config({"bearing.n_theta": 1})


def test_stage_counters_count_every_frame_once():
    c = csi_bearings.StageCounters()
    key = (ROUTER, 42, 80)
    for i in range(5):
        c.record([(key, None)], now_s=100.0 + i, lag_s=0.01 * i)
    c.record([(key, "low_rssi"), (key, "missing_chains"), (key, "missing_chains")], now_s=104.0)
    rows, lag = c.snapshot(now_s=104.0)
    ((k, frames_in, bearings_out, drops, rate_hz),) = rows
    assert (k, frames_in, bearings_out, drops) == (key, 8, 5, {"low_rssi": 1, "missing_chains": 2})
    assert rate_hz == pytest.approx(5 / csi_bearings.RATE_WINDOW_S) and lag == pytest.approx(0.04)
    assert c.snapshot(now_s=104.0)[1] == 0.0                 # the lag restarts after each status
    assert np.isclose(c.snapshot(now_s=200.0)[0][0][4], 0.0)  # old bearings leave the rate window


def test_batch_is_due_batch_s_after_its_oldest_frame_arrived():
    """Frames the receive loop drains late (stamped 80 ms ago) wait only the rest of ``bearings_batch_s``; frames
    older than the batch are due at once; a fresh frame waits the whole batch."""
    from wiros.csi.frames import Frame

    def frame(t: float) -> Frame:
        return Frame(csi=np.ones((234, 4, 4), complex), valid=np.ones((4, 4), bool), txmac="02:00:00:00:01:01",
                     seq=16, chan=42, bw_mhz=80, rssi_dbm=-50, t=t, rx_id=ROUTER)

    now = [1000.0]
    cfg = csi_bearings.validate_stage_config({"channel": 36})
    with ros_test_node("csi_bearings_batch_due") as node:
        stage = csi_bearings.InProcessBearings(node, cfg, now_s=lambda: now[0], log=node.get_logger(), batch_s=0.1)
        assert stage.wait_s() is None
        stage.add([frame(now[0] - 0.08), frame(now[0] - 0.01)])
        assert 0.0 < stage.wait_s() <= 0.021
        stage.flush()
        stage.add([frame(now[0] - 5.0)])
        assert stage.wait_s() == 0.0
        stage.flush()
        stage.add([frame(now[0])])
        assert 0.09 < stage.wait_s() <= 0.1
        stage.flush()
