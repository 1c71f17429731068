"""wiros.ros.convert: every message <-> core conversion round-trips, and its edge cases are typed errors or documented
values (nanosecond carry, negative / NaN / too large times, yaw wrap, unknown RSSI, missing AoD)."""

from __future__ import annotations

import math
from array import array

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from builtin_interfaces.msg import Time  # noqa: E402
from geometry_msgs.msg import Quaternion  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rf_msgs.msg import Bearing as BearingMsg  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from wiros.bearing.types import Bearing  # noqa: E402
from wiros.convention import wrap_angle  # noqa: E402
from wiros.csi.frames import Frame  # noqa: E402
from wiros.csi.receiver import ReceiverStats  # noqa: E402
from wiros.csi.scanner import AccessPoint  # noqa: E402
from wiros.csi.switching import SwitchRecord  # noqa: E402
from wiros.csi.wifi_msg import StampError, stamp_from_time, time_from_stamp  # noqa: E402
from wiros.ros.convert import (BearingMessageError, access_points_msg, bearing_from_estimate_msg,  # noqa: E402
                               bearing_from_upstream_msg, bearing_to_estimate_msg, bearing_to_upstream_msg,
                               channel_switch_msg, clock_now_s, frame_from_wifi_msg, frame_to_wifi_msg, mac_from_msg,
                               mac_to_msg, quaternion_from_yaw, receiver_status_msg, rssi_msg, serialized_stamp_s,
                               set_yaw, time_from_msg, time_to_msg, yaw_from_quaternion)

MAC = "02:1a:2b:3c:4d:5e"


def _header(t: float, frame_id: str = "rx1") -> Header:
    return Header(stamp=time_to_msg(t), frame_id=frame_id)


def _frame(t: float = 12.25, rssi: int | None = -48) -> Frame:
    rng = np.random.default_rng(3)
    csi = np.zeros((64, 4, 4), complex)
    csi[:, :3, :2] = rng.normal(size=(64, 3, 2)) + 1j * rng.normal(size=(64, 3, 2))
    return Frame(csi=csi, valid=np.any(csi != 0, axis=0), txmac=MAC, seq=0x1230, chan=42, bw_mhz=80, rssi_dbm=rssi,
                 t=t, rx_id="rx1", fc=0x88, n_datagrams=6)


# --- stamps ----------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("t", [0.0, 1e-9, 1.5, 59.999999999, 1_700_000_000.123456, 2**31 - 1.0])
def test_time_round_trip_to_the_nanosecond(t):
    msg = time_to_msg(t)
    assert 0 <= msg.nanosec < 1_000_000_000
    assert abs(time_from_msg(msg) - t) <= 0.5e-9 + 2 * np.spacing(t)     # float64 spacing at 1.7e9 s: 2.4e-7 s
    assert (msg.sec, msg.nanosec) == stamp_from_time(t)


def test_nanosecond_rounding_carries_into_the_second():
    assert (time_to_msg(0.9999999995).sec, time_to_msg(0.9999999995).nanosec) == (1, 0)   # never nanosec == 1e9
    assert (time_to_msg(0.9999999996).sec, time_to_msg(0.9999999996).nanosec) == (1, 0)
    assert (time_to_msg(0.9999999994).sec, time_to_msg(0.9999999994).nanosec) == (0, 999_999_999)
    assert (time_to_msg(41.0000000004).sec, time_to_msg(41.0000000004).nanosec) == (41, 0)


@pytest.mark.parametrize("t", [-1e-9, -1.0, math.nan, math.inf, -math.inf, 2.0**31])
def test_a_time_no_stamp_can_carry_is_a_typed_error(t):
    with pytest.raises(StampError, match="ROS stamp"):
        time_to_msg(t)
    with pytest.raises(ValueError):          # StampError is a ValueError too (callers catching that keep working)
        stamp_from_time(t)


def test_time_from_msg_reads_any_stamp():
    assert time_from_msg(Time(sec=3, nanosec=250_000_000)) == 3.25
    assert time_from_stamp(7, 999_999_999) == pytest.approx(7.999999999, abs=1e-12)


def test_serialized_stamp_is_read_without_deserialising():
    wifi = frame_to_wifi_msg(_frame(t=1_700_000_123.5))
    assert serialized_stamp_s(serialize_message(wifi)) == 1_700_000_123.5
    assert serialized_stamp_s(serialize_message(BearingMsg(header=_header(8.75)))) == 8.75
    assert math.isnan(serialized_stamp_s(b"\x00\x01\x00\x00\x01"))


def test_clock_now_s():
    class _Now:
        nanoseconds = 12_500_000_000

    class _Clock:
        def now(self):
            return _Now()

    assert clock_now_s(_Clock()) == 12.5


# --- orientation -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("yaw", np.linspace(-math.pi + 1e-6, math.pi - 1e-6, 13))
def test_yaw_round_trip(yaw):
    q = quaternion_from_yaw(float(yaw))
    assert (q.x, q.y) == (0.0, 0.0) and math.isclose(q.z ** 2 + q.w ** 2, 1.0)
    assert yaw_from_quaternion(q) == pytest.approx(yaw, abs=1e-12)


@pytest.mark.parametrize("yaw", [1.5 * math.pi, -1.5 * math.pi, 2 * math.pi + 0.3, -7.0, 20.0])
def test_yaw_out_of_range_comes_back_wrapped(yaw):
    got = yaw_from_quaternion(quaternion_from_yaw(yaw))
    assert -math.pi <= got <= math.pi
    assert got == pytest.approx(float(wrap_angle(yaw)), abs=1e-12)


def test_set_yaw_overwrites_a_message_field_in_place():
    q = Quaternion(x=0.5, y=0.5, z=0.5, w=0.5)
    set_yaw(q, 0.0)
    assert (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)
    set_yaw(q, math.pi / 2)
    assert yaw_from_quaternion(q) == pytest.approx(math.pi / 2)


def test_yaw_of_a_general_quaternion_is_its_heading():
    # 90 deg yaw then a 30 deg roll: the heading is still 90 deg
    cy, sy, cr, sr = math.cos(math.pi / 4), math.sin(math.pi / 4), math.cos(math.pi / 12), math.sin(math.pi / 12)
    q = Quaternion(x=cy * sr, y=sy * sr, z=sy * cr, w=cy * cr)
    assert yaw_from_quaternion(q) == pytest.approx(math.pi / 2)


# --- MACs ------------------------------------------------------------------------------------------------------
def test_mac_round_trip_and_field_types():
    assert mac_to_msg("AA:bb:0C:dd:ee:01") == [0xAA, 0xBB, 0x0C, 0xDD, 0xEE, 0x01]
    assert mac_from_msg(mac_to_msg(MAC)) == MAC
    assert mac_from_msg(array("B", [0xAA, 0xBB, 0x0C, 0xDD, 0xEE, 0x01])) == "aa:bb:0c:dd:ee:01"
    assert mac_from_msg(bytes(6)) == "00:00:00:00:00:00"
    assert mac_from_msg([]) == ""
    with pytest.raises(ValueError):
        mac_to_msg("aa:bb:cc")


# --- Wifi ------------------------------------------------------------------------------------------------------
def test_wifi_round_trip():
    f = _frame()
    g = frame_from_wifi_msg(frame_to_wifi_msg(f))
    assert np.array_equal(g.csi, f.csi) and np.array_equal(g.valid, f.valid)
    assert (g.t, g.txmac, g.seq, g.chan, g.bw_mhz, g.rssi_dbm, g.rx_id, g.fc) == \
        (f.t, f.txmac, f.seq, f.chan, f.bw_mhz, f.rssi_dbm, f.rx_id, f.fc)
    with pytest.raises(StampError):
        frame_to_wifi_msg(_frame(t=-0.5))


# --- bearings --------------------------------------------------------------------------------------------------
def _bearing(**kw) -> Bearing:
    values = dict(t=100.125, rx_id="192.168.1.2", txmac=MAC, chan=42, bw_mhz=80, rssi_dbm=-51.0, aoa_rad=0.4,
                  aod_rad=-0.2, sigma_aoa_rad=0.05, sigma_aod_rad=0.1, algorithm="music", calibrated=True, seq=0x4560)
    values.update(kw)
    return Bearing(**values)


def test_bearing_estimate_round_trip():
    b = _bearing()
    m = bearing_to_estimate_msg(b, _header(b.t))
    assert m.has_aod and m.header.frame_id == "rx1" and list(m.txmac) == mac_to_msg(MAC) and m.rssi == -51
    assert bearing_from_estimate_msg(m) == b


def test_bearing_estimate_without_aod_or_rssi():
    b = _bearing(aod_rad=None, sigma_aod_rad=None, rssi_dbm=math.nan, calibrated=False)
    m = bearing_to_estimate_msg(b, _header(b.t))
    assert not m.has_aod and math.isnan(m.aod_rad) and math.isnan(m.sigma_aod_rad) and m.rssi == 0
    back = bearing_from_estimate_msg(m)
    assert back.aod_rad is None and back.sigma_aod_rad is None and math.isnan(back.rssi_dbm)
    assert (back.t, back.txmac, back.aoa_rad, back.sigma_aoa_rad, back.seq, back.calibrated) == \
        (b.t, b.txmac, b.aoa_rad, b.sigma_aoa_rad, b.seq, False)


@pytest.mark.parametrize("aod,sigma", [(0.3, None), (0.3, math.nan), (math.inf, 0.1), (None, 0.1)])
def test_an_aod_without_a_finite_sigma_is_not_sent(aod, sigma):
    m = bearing_to_estimate_msg(_bearing(aod_rad=aod, sigma_aod_rad=sigma), _header(1.0))
    assert not m.has_aod and math.isnan(m.aod_rad)
    assert bearing_from_estimate_msg(m).aod_rad is None


def test_a_received_estimate_with_has_aod_but_nan_reads_as_no_aod():
    m = bearing_to_estimate_msg(_bearing(), _header(1.0))
    m.aod_rad = math.nan
    b = bearing_from_estimate_msg(m)
    assert b.aod_rad is None and b.sigma_aod_rad == pytest.approx(0.1)


def test_upstream_bearing_round_trip():
    b = _bearing()
    m = bearing_to_upstream_msg(b, _header(b.t), ap_id=3, n_tx=1, n_rx=4)
    assert (m.ap_id, m.n_tx, m.n_rx, m.seq, list(m.rssi), list(m.aoa)) == (3, 1, 4, b.seq, [-51], [0.4])
    back = bearing_from_upstream_msg(m, sigma_aoa_rad=0.12, rx_id="ap3")
    assert (back.t, back.rx_id, back.txmac, back.aoa_rad, back.sigma_aoa_rad, back.seq, back.rssi_dbm) == \
        (b.t, "ap3", MAC, 0.4, 0.12, b.seq, -51.0)
    assert bearing_to_upstream_msg(_bearing(rssi_dbm=math.nan), _header(1.0)).rssi.tolist() == [0]


def test_upstream_bearing_without_aoa_is_a_typed_error():
    m = bearing_to_upstream_msg(_bearing(), _header(1.0))
    m.aoa = []
    with pytest.raises(BearingMessageError, match="aoa"):
        bearing_from_upstream_msg(m, 0.1)
    m.aoa, m.rssi = [0.1], []
    assert math.isnan(bearing_from_upstream_msg(m, 0.1).rssi_dbm)


# --- the CSI node's messages -----------------------------------------------------------------------------------
def test_rssi_msg():
    m = rssi_msg(_frame(t=5.5), "rx7")
    assert (time_from_msg(m.header.stamp), m.header.frame_id, m.rx_id, mac_from_msg(m.txmac), m.chan, m.rssi) == \
        (5.5, "rx7", "rx7", MAC, 42, -48)
    assert rssi_msg(_frame(rssi=None), "rx7").rssi == 0


def test_access_points_msg():
    aps = [AccessPoint("aa:bb:cc:00:00:01", 36, 80, -40), AccessPoint("aa:bb:cc:00:00:02", 6, 20, -70)]
    m = access_points_msg(aps, 9.25, "rx1")
    assert time_from_msg(m.header.stamp) == 9.25 and m.header.frame_id == "rx1"
    assert [(mac_from_msg(s.mac), s.channel, s.rssi) for s in m.aps] == [(a.mac, a.channel, a.rssi_dbm) for a in aps]
    assert all(s.header == m.header for s in m.aps)


def test_channel_switch_msg():
    done = SwitchRecord(36, 149, "aa:bb:cc:00:00:01", "follow_target", 10.0, 10.1, 10.4, 0.3)
    m = channel_switch_msg(done, 10.4, "rx1")
    assert (m.from_channel, m.to_channel, mac_from_msg(m.target_mac), m.downtime_s, m.reason) == \
        (36, 149, "aa:bb:cc:00:00:01", 0.3, "follow_target")
    failed = SwitchRecord(None, 149, "", "service", 10.0, None, None, None)
    m = channel_switch_msg(failed, 20.0, "rx1")
    assert (m.from_channel, list(m.target_mac), m.downtime_s) == (-1, [], -1.0)
    assert m.reason == "service (no frames on the new channel)" and time_from_msg(m.header.stamp) == 20.0


def test_receiver_status_msg():
    s = ReceiverStats(datagrams_received=120, frames_emitted=30, drops={"bad_magic": 2, "foreign_source": 5},
                      frame_rate_hz=14.5, kernel_drops=7)
    m = receiver_status_msg(s, t_s=3.0, rx_id="rx1", control_channel=36, bw_mhz=80, state="streaming", message="ok")
    assert (m.datagrams_received, m.frames_published, m.frame_rate_hz, m.state, m.message) == \
        (120, 30, 14.5, "streaming", "ok")
    assert dict(zip(m.drop_reasons, m.drop_counts)) == {"bad_magic": 2, "foreign_source": 5, "kernel_buffer_full": 7}
    assert list(m.drop_reasons) == sorted(m.drop_reasons)
    assert (m.control_channel, m.bw, m.chan) == (36, 80, 42)          # 80 MHz from 36: centre channel 42
    assert not m.calibration_loaded and m.calibration_state == "none"
    quiet = receiver_status_msg(ReceiverStats(0, 0), t_s=0.0, rx_id="", control_channel=6, bw_mhz=20,
                                state="starting", message="")
    assert list(quiet.drop_reasons) == [] and quiet.chan == 6
