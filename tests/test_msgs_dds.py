"""Every rf_msgs type over real DDS between two processes on loopback.

A peer process (this module run via :func:`peer_main`) publishes one sample of each message type on
``/wiros_test/<Type>`` and serves ``ConfigureCSI``; the test process subscribes / calls and checks every field
against the same sample built locally. Wifi's sample is built through :func:`wiros.ros.convert.frame_to_wifi_msg`,
so the conversion is exercised across the wire too.
"""

from __future__ import annotations

import math
import sys
from array import array
from typing import Any

import numpy as np
import pytest

try:
    import rclpy  # noqa: F401
    import rf_msgs.msg as rf_msg
    import rf_msgs.srv as rf_srv
except ImportError as exc:  # not built: make setup builds msgs/rf_msgs into the venv
    if __name__ == "__main__":
        raise
    pytest.skip(f"rf_msgs not importable ({exc}); run 'make setup' to build msgs/rf_msgs", allow_module_level=True)

from ros_helpers import TESTS_DIR, ros_test_node, spawn_ros_process, spin_until, stop_process, wait_for_line

from wiros.csi.frames import Frame
from wiros.csi.wifi_msg import frame_from_wifi_fields

pytestmark = pytest.mark.ros

TOPIC_PREFIX = "/wiros_test/"
SERVICE = "/wiros_test/configure_csi"
MESSAGE_TYPES = ("Wifi", "Bearing", "Station", "AccessPoints", "BearingEstimate", "Profile", "CsiStatus", "Rssi",
                 "ChannelSwitch")
STAMP = (1_700_000_123, 456_789_012)


def sample_frame() -> Frame:
    """A deterministic 80 MHz frame with three valid receive chains and two streams."""
    rng = np.random.default_rng(1234)
    csi = np.zeros((256, 4, 4), dtype=complex)
    valid = np.zeros((4, 4), dtype=bool)
    valid[:3, :2] = True
    csi[:, valid] = rng.normal(size=(256, 6)) + 1j * rng.normal(size=(256, 6))
    return Frame(csi=csi, valid=valid, txmac="02:1a:2b:3c:4d:5e", seq=0xABC3, chan=155, bw_mhz=80, rssi_dbm=-57,
                 t=STAMP[0] + STAMP[1] * 1e-9, rx_id="192.168.43.1", fc=0x88, n_datagrams=6)


def _header(msg: Any, frame_id: str = "wiros_array") -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = STAMP
    msg.header.frame_id = frame_id


def _station(mac_last: int, channel: int, rssi: int) -> Any:
    st = rf_msg.Station()
    _header(st, f"ap{mac_last}")
    st.mac = [0x02, 0x11, 0x22, 0x33, 0x44, mac_last]
    st.channel, st.rssi = channel, rssi
    return st


def build_sample(name: str) -> Any:
    """The sample message of type ``name``: every field set to a non-default value."""
    mac = [0x02, 0x1a, 0x2b, 0x3c, 0x4d, 0x5e]
    if name == "Wifi":
        from wiros.ros.convert import frame_to_wifi_msg

        msg = frame_to_wifi_msg(sample_frame())
        msg.ap_id, msg.mcs, msg.msg_id = 3, 7, 424242
        return msg
    if name == "Bearing":
        return rf_msg.Bearing(ap_id=2, txmac=mac, n_tx=3, n_rx=4, seq=1234, rssi=[-40, -41, -50, -60],
                              aoa=[0.5, -1.25, 3.0])
    if name == "Station":
        return _station(0x66, 36, -70)
    if name == "AccessPoints":
        return rf_msg.AccessPoints(aps=[_station(1, 1, -30), _station(2, 149, -81)])
    if name == "BearingEstimate":
        return rf_msg.BearingEstimate(rx_id="192.168.43.1", txmac=mac, chan=42, bw=80, rssi=-63, seq=0x1230,
                                      aoa_rad=0.4321, aod_rad=-0.7, has_aod=True, sigma_aoa_rad=0.031,
                                      sigma_aod_rad=0.052, algorithm="full_svd", calibrated=True)
    if name == "Profile":
        return rf_msg.Profile(rx_id="192.168.43.2", txmac=mac, algorithm="music", kind="aoa_tof",
                              theta_min_rad=-math.pi / 2, theta_max_rad=math.pi / 2, n_theta=181,
                              range_min_m=-5.0, range_max_m=25.5, n_range=101)
    if name == "CsiStatus":
        return rf_msg.CsiStatus(rx_id="192.168.43.3", datagrams_received=2**40 + 7, frames_published=2**33 + 1,
                                drop_reasons=["truncated", "bad_magic", "length_mismatch"],
                                drop_counts=[5, 2**35, 0], frame_rate_hz=87.5, chan=42, control_channel=36, bw=80,
                                state="reconnecting", message="ssh: connection reset", calibration_loaded=True,
                                calibration_state="loaded")
    if name == "Rssi":
        return rf_msg.Rssi(rx_id="192.168.43.4", txmac=mac, chan=11, rssi=-91)
    if name == "ChannelSwitch":
        return rf_msg.ChannelSwitch(rx_id="192.168.43.5", from_channel=6, to_channel=157, target_mac=mac,
                                    downtime_s=0.375, reason="follow_target")
    raise KeyError(name)


def _sample_with_header(name: str) -> Any:
    msg = build_sample(name)
    if name != "Wifi":  # Wifi's header comes from the frame
        _header(msg)
    return msg


def configure_response(request: Any) -> tuple[str, bool]:
    """What the peer answers to a ConfigureCSI request (depends on every request field)."""
    return f"chan={request.chan} bw={request.bw} mac_filter={request.mac_filter}", request.chan > 0


def assert_msg_equal(got: Any, want: Any, path: str = "msg") -> None:
    """Field-by-field equality of two rclpy messages (NaN equals NaN), naming the first differing field."""
    if hasattr(want, "get_fields_and_field_types"):
        assert type(got).__name__ == type(want).__name__, f"{path}: type {type(got)} != {type(want)}"
        for field in want.get_fields_and_field_types():
            assert_msg_equal(getattr(got, field), getattr(want, field), f"{path}.{field}")
    elif isinstance(want, (list, tuple, array, np.ndarray)):
        assert len(got) == len(want), f"{path}: length {len(got)} != {len(want)}"
        if len(want) and not hasattr(want[0], "get_fields_and_field_types"):
            a, b = np.asarray(got), np.asarray(want)
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), f"{path}: {a[:8]}... != {b[:8]}..."
        else:
            for i, (g, w) in enumerate(zip(got, want)):
                assert_msg_equal(g, w, f"{path}[{i}]")
    elif isinstance(want, float):
        assert got == want or (math.isnan(got) and math.isnan(want)), f"{path}: {got!r} != {want!r}"
    else:
        assert got == want, f"{path}: {got!r} != {want!r}"


def peer_main() -> None:
    """Child process: publish every sample at 10 Hz and serve ConfigureCSI until SIGINT."""
    from rclpy.executors import ExternalShutdownException

    rclpy.init()
    node = rclpy.create_node("wiros_dds_peer")
    samples = {name: _sample_with_header(name) for name in MESSAGE_TYPES}
    pubs = {name: node.create_publisher(getattr(rf_msg, name), TOPIC_PREFIX + name, 10) for name in MESSAGE_TYPES}

    def serve(request: Any, response: Any) -> Any:
        response.result, response.success = configure_response(request)
        return response

    node.create_service(rf_srv.ConfigureCSI, SERVICE, serve)
    node.create_timer(0.1, lambda: [pubs[n].publish(samples[n]) for n in MESSAGE_TYPES])
    print("READY", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


@pytest.fixture(scope="module")
def peer():
    code = f"import sys; sys.path.insert(0, {str(TESTS_DIR)!r}); import test_msgs_dds; test_msgs_dds.peer_main()"
    proc = spawn_ros_process(["python", "-c", code])
    try:
        wait_for_line(proc, "READY", timeout_s=30.0)
        yield proc
    finally:
        stop_process(proc)


@pytest.fixture(scope="module")
def node(peer):
    with ros_test_node("wiros_dds_test") as n:
        yield n


def _fail_with_peer(peer, what: str) -> None:
    rc = peer.poll()
    detail = ""
    if rc is not None:
        out, err = stop_process(peer)
        detail = f"; peer exited rc={rc}, stderr: {err[-3000:]!r}"
    pytest.fail(f"{what} within the timeout{detail}")


@pytest.mark.parametrize("name", MESSAGE_TYPES)
def test_message_crosses_processes(name: str, peer, node) -> None:
    received: list[Any] = []
    sub = node.create_subscription(getattr(rf_msg, name), TOPIC_PREFIX + name, received.append, 10)
    try:
        if not spin_until(node, lambda: bool(received), timeout_s=30.0):
            _fail_with_peer(peer, f"no {name} received from the peer process")
    finally:
        node.destroy_subscription(sub)
    assert_msg_equal(received[0], _sample_with_header(name), name)


def test_wifi_frame_survives_dds(peer, node) -> None:
    received: list[Any] = []
    sub = node.create_subscription(rf_msg.Wifi, TOPIC_PREFIX + "Wifi", received.append, 10)
    try:
        if not spin_until(node, lambda: bool(received), timeout_s=30.0):
            _fail_with_peer(peer, "no Wifi received")
    finally:
        node.destroy_subscription(sub)
    want, got = sample_frame(), frame_from_wifi_fields(received[0])
    assert np.array_equal(got.csi, want.csi)
    assert np.array_equal(got.valid, want.valid)
    assert (got.txmac, got.seq, got.chan, got.bw_mhz, got.rssi_dbm, got.rx_id, got.fc) == \
        (want.txmac, want.seq, want.chan, want.bw_mhz, want.rssi_dbm, want.rx_id, want.fc)
    assert got.t == pytest.approx(want.t, abs=1e-6)


@pytest.mark.parametrize("chan,bw,mac_filter", [(149, 80, "aa:bb:cc:dd:ee:ff"), (-1, -1, "")])
def test_configure_csi_service(chan: int, bw: int, mac_filter: str, peer, node) -> None:
    client = node.create_client(rf_srv.ConfigureCSI, SERVICE)
    try:
        if not client.wait_for_service(timeout_sec=30.0):
            _fail_with_peer(peer, "ConfigureCSI service not available")
        request = rf_srv.ConfigureCSI.Request(chan=chan, bw=bw, mac_filter=mac_filter)
        future = client.call_async(request)
        if not spin_until(node, future.done, timeout_s=30.0):
            _fail_with_peer(peer, "no ConfigureCSI response")
        response = future.result()
    finally:
        node.destroy_client(client)
    assert (response.result, response.success) == configure_response(request)


if __name__ == "__main__":
    sys.exit(peer_main())
