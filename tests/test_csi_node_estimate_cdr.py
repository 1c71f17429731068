"""The CSI node's in-process bearings publish ``bearing_estimate`` as bytes serialized by
:func:`wiros.ros.convert.bearing_estimate_cdr`: they must be what rclpy serializes from the message
:func:`~wiros.ros.convert.bearing_to_estimate_msg` builds (every field, every alignment of the strings), and a field
out of range must still fail."""

from __future__ import annotations

import math
import random

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from rf_msgs.msg import BearingEstimate  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from wiros.bearing.types import Bearing  # noqa: E402
from wiros.csi.wifi_msg import stamp_from_time  # noqa: E402
from wiros.ros.convert import bearing_estimate_cdr, bearing_to_estimate_msg, time_to_msg  # noqa: E402


def _fields(m: BearingEstimate) -> tuple:
    """Every field of a BearingEstimate; floats by repr so that NaN equals NaN."""
    return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, m.rx_id, bytes(m.txmac), m.chan, m.bw,
            m.rssi, m.seq, repr(m.aoa_rad), repr(m.aod_rad), m.has_aod, repr(m.sigma_aoa_rad), repr(m.sigma_aod_rad),
            m.algorithm, m.calibrated)


def _random_bearing(rng: random.Random) -> tuple[Bearing, str]:
    def text() -> str:       # 0..12 characters, some of two UTF-8 bytes: every alignment after each string
        return "".join(rng.choice("ab.1é") for _ in range(rng.randrange(13)))
    b = Bearing(t=rng.uniform(0, 2e9), rx_id=text(), txmac=":".join(f"{rng.randrange(256):02x}" for _ in range(6)),
                chan=rng.randrange(256), bw_mhz=rng.choice([20, 40, 80, 160]),
                rssi_dbm=rng.choice([math.nan, -40.0, -93.7, 0.0]), aoa_rad=rng.uniform(-math.pi, math.pi),
                aod_rad=rng.choice([None, 0.3, math.nan, -1.2]), sigma_aoa_rad=rng.uniform(0.0, 1.0),
                sigma_aod_rad=rng.choice([None, 0.1, math.inf]), algorithm=text(), calibrated=rng.random() < 0.5,
                seq=rng.randrange(2**32))
    return b, text()


def test_bytes_are_what_rclpy_serializes_from_the_message():
    rng = random.Random(7)
    for _ in range(600):
        b, frame_id = _random_bearing(rng)
        msg = bearing_to_estimate_msg(b, Header(stamp=time_to_msg(b.t), frame_id=frame_id))
        ref = serialize_message(msg)
        got = bearing_estimate_cdr(b, stamp_from_time(b.t), frame_id)
        assert len(got) == len(ref)
        # rmw_fastrtps leaves its alignment padding uninitialised: those bytes may differ, ours are zero
        assert all(got[i] == 0 for i in range(len(got)) if got[i] != ref[i])
        assert sum(got[i] != ref[i] for i in range(len(got))) <= 4 * 7
        assert _fields(deserialize_message(got, BearingEstimate)) == _fields(msg)


def test_a_fixed_message_byte_for_byte():
    b = Bearing(t=1.5, rx_id="rx", txmac="02:00:00:00:01:0a", chan=42, bw_mhz=80, rssi_dbm=-40.0, aoa_rad=0.5,
                sigma_aoa_rad=0.25, algorithm="fft", calibrated=True, seq=7)
    got = bearing_estimate_cdr(b, (1, 500_000_000), "f")
    nan = bytes.fromhex("000000000000f87f")
    assert got == (bytes.fromhex("00010000") + bytes.fromhex("01000000 0065cd1d") + bytes.fromhex("02000000") + b"f\0"
                   + b"\0\0" + bytes.fromhex("03000000") + b"rx\0" + b"\0" + bytes.fromhex("06000000 02000000010a")
                   + bytes([42, 80]) + bytes.fromhex("d8ffffff 07000000") + bytes(4)
                   + bytes.fromhex("000000000000e03f") + nan + b"\0" + bytes(7) + bytes.fromhex("000000000000d03f")
                   + nan + bytes.fromhex("04000000") + b"fft\0" + b"\x01")


@pytest.mark.parametrize("change", [dict(chan=256), dict(bw_mhz=300), dict(seq=2**32 + 5), dict(rssi_dbm=2.0**31)])
def test_an_integer_past_its_field_wraps_as_in_rclpy(change):
    b = Bearing(t=1.0, rx_id="rx", aoa_rad=0.5,
                **{**dict(txmac="02:00:00:00:01:01", chan=42, bw_mhz=80, rssi_dbm=-40.0), **change})
    msg = bearing_to_estimate_msg(b, Header(stamp=time_to_msg(b.t), frame_id="rx"))
    ref = deserialize_message(serialize_message(msg), BearingEstimate)
    got = deserialize_message(bearing_estimate_cdr(b, stamp_from_time(b.t), "rx"), BearingEstimate)
    assert _fields(got) == _fields(ref)
    assert (got.chan, got.bw, got.seq, got.rssi) != (42, 80, 0, -40)     # something did wrap


@pytest.mark.parametrize("change", [dict(chan=-1), dict(seq=-1), dict(txmac="02:00:00:00:01"), dict(txmac="zz")])
def test_what_rclpy_cannot_publish_raises(change):
    b = Bearing(t=1.0, rx_id="rx", aoa_rad=0.5,
                **{**dict(txmac="02:00:00:00:01:01", chan=42, bw_mhz=80, rssi_dbm=-40.0), **change})
    with pytest.raises(Exception):   # noqa: B017 - rclpy raises SystemError / ValueError, whatever its conversion hits
        serialize_message(bearing_to_estimate_msg(b, Header(stamp=time_to_msg(b.t), frame_id="rx")))
    with pytest.raises(ValueError):
        bearing_estimate_cdr(b, stamp_from_time(b.t), "rx")
