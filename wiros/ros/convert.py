"""Every conversion between rclpy messages and core types, in one place (needs the built rf_msgs package).

- stamps: ``builtin_interfaces/Time`` <-> float seconds (:func:`time_to_msg`, :func:`time_from_msg`);
- yaw <-> ``geometry_msgs/Quaternion`` (a rotation about +z): :func:`yaw_from_quaternion`, :func:`set_yaw`;
- MAC addresses: ``uint8[]`` <-> ``"aa:bb:cc:dd:ee:ff"`` (:func:`mac_from_msg`, :func:`mac_to_msg`);
- ``rf_msgs/Wifi`` <-> :class:`~wiros.csi.frames.Frame`;
- ``rf_msgs/BearingEstimate`` and upstream ``rf_msgs/Bearing`` <-> :class:`~wiros.bearing.types.Bearing`; a
  BearingEstimate also straight to its serialized (CDR) bytes, :func:`bearing_estimate_cdr`;
- the CSI node's ``rf_msgs/Rssi``, ``AccessPoints``, ``ChannelSwitch`` and ``CsiStatus``.

The ROS-free halves live in the core and are reused here: the Wifi field mapping and the stamp arithmetic in
:mod:`wiros.csi.wifi_msg`, the MAC text form in :mod:`wiros.csi.nexmon`.
"""

from __future__ import annotations

import math
import struct
from array import array
from collections.abc import Iterable
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Quaternion
from rf_msgs.msg import AccessPoints, BearingEstimate, ChannelSwitch, CsiStatus, Rssi, Station, Wifi
from rf_msgs.msg import Bearing as BearingMsg

from wiros.bearing.types import Bearing
from wiros.csi.channels import centre_channel
from wiros.csi.frames import Frame
from wiros.csi.nexmon import mac_to_bytes, mac_to_str
from wiros.csi.receiver import ReceiverStats
from wiros.csi.scanner import AccessPoint
from wiros.csi.switching import SwitchRecord
from wiros.csi.wifi_msg import frame_from_wifi_fields, frame_to_wifi_fields, stamp_from_time, time_from_stamp
from wiros.errors import WirosError


class BearingMessageError(WirosError, ValueError):
    """A bearing message carries no usable bearing (an upstream ``rf_msgs/Bearing`` with an empty ``aoa``)."""


# --- stamps ----------------------------------------------------------------------------------------------------
def time_to_msg(t_s: float) -> Time:
    """The ``builtin_interfaces/Time`` of a time in seconds, to the nearest nanosecond; a negative, NaN or infinite
    time raises :class:`~wiros.csi.wifi_msg.StampError`."""
    sec, nanosec = stamp_from_time(t_s)
    return Time(sec=sec, nanosec=nanosec)


def time_from_msg(stamp: Any) -> float:
    """Seconds of a ``builtin_interfaces/Time`` (or anything with ``sec`` and ``nanosec``)."""
    return time_from_stamp(stamp.sec, stamp.nanosec)


def clock_now_s(clock: Any) -> float:
    """The time of an rclpy clock now, s (simulated time under ``use_sim_time``)."""
    return clock.now().nanoseconds * 1e-9


def serialized_stamp_s(data: bytes) -> float:
    """The header stamp, s, of a CDR-serialized (little-endian) message whose first field is a ``std_msgs/Header``,
    read without deserialising it; NaN when ``data`` is too short to hold one."""
    if len(data) < 12:
        return math.nan
    sec, nanosec = struct.unpack_from("<iI", data, 4)     # after the 4-byte CDR encapsulation header
    return time_from_stamp(sec, nanosec)


# --- orientation -----------------------------------------------------------------------------------------------
def yaw_from_quaternion(q: Any) -> float:
    """The yaw (rotation about +z, rad, in [-pi, pi]) of a quaternion with fields ``x, y, z, w``."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def set_yaw(q: Any, yaw_rad: float) -> None:
    """Make the quaternion ``q`` (a message field, changed in place) a rotation of ``yaw_rad`` about +z."""
    q.x, q.y, q.z, q.w = 0.0, 0.0, math.sin(yaw_rad / 2.0), math.cos(yaw_rad / 2.0)


def quaternion_from_yaw(yaw_rad: float) -> Quaternion:
    """A new ``geometry_msgs/Quaternion`` for a rotation of ``yaw_rad`` about +z."""
    q = Quaternion()
    set_yaw(q, yaw_rad)
    return q


# --- MAC addresses ---------------------------------------------------------------------------------------------
def mac_from_msg(raw: Any) -> str:
    """``"aa:bb:cc:dd:ee:ff"`` of a ``uint8[]`` MAC field (bytes of any length are shown as they are)."""
    return mac_to_str(bytes(raw))


def mac_to_msg(mac: str) -> list[int]:
    """The ``uint8[]`` field value of a MAC address ``"aa:bb:cc:dd:ee:ff"`` (ValueError when malformed)."""
    return list(mac_to_bytes(mac))


def _rssi_field(rssi_dbm: float | None) -> int:
    """An ``int32 rssi`` field: 0 means unknown."""
    return 0 if rssi_dbm is None or not math.isfinite(rssi_dbm) else int(rssi_dbm)


# --- rf_msgs/Wifi ----------------------------------------------------------------------------------------------
def _array(typecode: str, values: np.ndarray) -> array:
    # rclpy stores sequences as array.array; building it from bytes avoids a per-element Python loop.
    out = array(typecode)
    out.frombytes(np.ascontiguousarray(values, dtype=np.dtype(typecode).newbyteorder("=")).tobytes())
    return out


def frame_to_wifi_msg(frame: Frame) -> Wifi:
    """An ``rf_msgs/msg/Wifi`` for a frame (upstream layout, see :mod:`wiros.csi.wifi_msg`)."""
    fields = frame_to_wifi_fields(frame)
    msg = Wifi()
    hdr = fields.pop("header")
    msg.header.stamp.sec = hdr["stamp"]["sec"]
    msg.header.stamp.nanosec = hdr["stamp"]["nanosec"]
    msg.header.frame_id = hdr["frame_id"]
    msg.txmac = _array("B", fields.pop("txmac"))
    msg.csi_real = _array("d", fields.pop("csi_real"))
    msg.csi_imag = _array("d", fields.pop("csi_imag"))
    for name, value in fields.items():
        setattr(msg, name, value)
    return msg


def frame_from_wifi_msg(msg: Wifi) -> Frame:
    """The frame carried by an rclpy ``rf_msgs/msg/Wifi`` (:class:`~wiros.csi.wifi_msg.WifiMessageError` when it is
    inconsistent)."""
    return frame_from_wifi_fields(msg)


# --- bearings --------------------------------------------------------------------------------------------------
def bearing_from_estimate_msg(msg: Any) -> Bearing:
    """The :class:`Bearing` of an ``rf_msgs/BearingEstimate``: ``rssi`` 0 reads as unknown (NaN); AoD and its sigma
    are None unless ``has_aod`` is set and they are finite."""
    aod = float(msg.aod_rad) if msg.has_aod and math.isfinite(msg.aod_rad) else None
    s_aod = float(msg.sigma_aod_rad) if msg.has_aod and math.isfinite(msg.sigma_aod_rad) else None
    return Bearing(t=time_from_msg(msg.header.stamp), rx_id=str(msg.rx_id), txmac=mac_from_msg(msg.txmac),
                   chan=int(msg.chan), bw_mhz=int(msg.bw), rssi_dbm=float(msg.rssi) if msg.rssi != 0 else math.nan,
                   aoa_rad=float(msg.aoa_rad), aod_rad=aod, sigma_aoa_rad=float(msg.sigma_aoa_rad),
                   sigma_aod_rad=s_aod, algorithm=str(msg.algorithm), calibrated=bool(msg.calibrated),
                   seq=int(msg.seq))


def bearing_to_estimate_msg(b: Bearing, header: Any) -> BearingEstimate:
    """An ``rf_msgs/BearingEstimate`` of a bearing with ``header`` (the source frame's): ``has_aod`` only when AoD
    and its sigma are both finite (else both NaN); unknown RSSI is 0."""
    out = BearingEstimate()
    out.header = header
    out.rx_id = b.rx_id
    out.txmac = mac_to_msg(b.txmac)
    out.chan = int(b.chan)
    out.bw = int(b.bw_mhz)
    out.rssi = _rssi_field(b.rssi_dbm)
    out.seq = int(b.seq)
    out.aoa_rad = float(b.aoa_rad)
    out.sigma_aoa_rad = float(b.sigma_aoa_rad)
    aod, s_aod = b.aod_rad, b.sigma_aod_rad
    if aod is not None and s_aod is not None and math.isfinite(aod) and math.isfinite(s_aod):
        out.has_aod, out.aod_rad, out.sigma_aod_rad = True, float(aod), float(s_aod)
    else:
        out.has_aod, out.aod_rad, out.sigma_aod_rad = False, math.nan, math.nan
    out.algorithm = b.algorithm
    out.calibrated = bool(b.calibrated)
    return out


_CDR_ENCAPSULATION = b"\x00\x01\x00\x00"      # plain CDR, little endian (what rmw_fastrtps writes)
_CDR_U32 = struct.Struct("<I")
_CDR_STAMP = struct.Struct("<iI")
_CDR_CHAN_BW = struct.Struct("<BB")
_CDR_RSSI_SEQ = struct.Struct("<iI")
_CDR_AOA_AOD = struct.Struct("<dd?")
_CDR_SIGMAS = struct.Struct("<dd")


def _cdr_align(out: bytearray, size: int) -> None:
    out += bytes(-(len(out) - len(_CDR_ENCAPSULATION)) % size)   # alignment counts from after the encapsulation


def _cdr_string(out: bytearray, text: str) -> None:
    data = text.encode("utf-8")
    _cdr_align(out, 4)
    out += _CDR_U32.pack(len(data) + 1)
    out += data
    out.append(0)


def _c_unsigned(value: int, bits: int) -> int:
    """An unsigned integer field as rclpy's C conversion stores it: wrapped modulo 2**bits; negative raises."""
    if value < 0:
        raise ValueError(f"{value} cannot be an unsigned field")
    return value & ((1 << bits) - 1)


def _c_int32(value: int) -> int:
    """An int32 field as rclpy's C conversion stores it (wrapped into the type's range)."""
    return (value + 2**31) % 2**32 - 2**31


def bearing_estimate_cdr(b: Bearing, stamp: tuple[int, int], frame_id: str) -> bytes:
    """The serialized ``rf_msgs/BearingEstimate`` of a bearing: what ``rclpy.serialization.serialize_message(
    bearing_to_estimate_msg(b, header))`` gives for a header of ``stamp`` (sec, nanosec) and ``frame_id`` (the same
    bytes but for the alignment padding, zero here), without building the message (a publisher takes the bytes as
    they are, at a fraction of the CPU). Integers out of their field's range wrap as in rclpy's conversion, negative
    ones in an unsigned field raise :class:`ValueError` (rclpy fails there too), and so does a malformed MAC."""
    aod, s_aod = b.aod_rad, b.sigma_aod_rad
    has_aod = aod is not None and s_aod is not None and math.isfinite(aod) and math.isfinite(s_aod)
    out = bytearray(_CDR_ENCAPSULATION)
    out += _CDR_STAMP.pack(*stamp)
    _cdr_string(out, frame_id)
    _cdr_string(out, b.rx_id)
    mac = mac_to_bytes(b.txmac)
    _cdr_align(out, 4)
    out += _CDR_U32.pack(len(mac))
    out += mac
    out += _CDR_CHAN_BW.pack(_c_unsigned(int(b.chan), 8), _c_unsigned(int(b.bw_mhz), 8))
    _cdr_align(out, 4)
    out += _CDR_RSSI_SEQ.pack(_c_int32(_rssi_field(b.rssi_dbm)), _c_unsigned(int(b.seq), 32))
    _cdr_align(out, 8)
    out += _CDR_AOA_AOD.pack(float(b.aoa_rad), float(aod) if has_aod else math.nan, has_aod)  # type: ignore[arg-type]
    _cdr_align(out, 8)
    out += _CDR_SIGMAS.pack(float(b.sigma_aoa_rad), float(s_aod) if has_aod else math.nan)  # type: ignore[arg-type]
    _cdr_string(out, b.algorithm)
    out.append(1 if b.calibrated else 0)
    return bytes(out)


def bearing_to_upstream_msg(b: Bearing, header: Any, *, ap_id: int = 0, n_tx: int = 0, n_rx: int = 0) -> BearingMsg:
    """An upstream-compatible ``rf_msgs/Bearing`` (``aoa = [aoa_rad]``, ``rssi = [rssi]``) of a bearing; ``ap_id``,
    ``n_tx`` and ``n_rx`` come from the source Wifi message and frame."""
    out = BearingMsg()
    out.header = header
    out.ap_id = int(ap_id)
    out.txmac = mac_to_msg(b.txmac)
    out.n_tx = int(n_tx)
    out.n_rx = int(n_rx)
    out.seq = int(b.seq)
    out.rssi = [_rssi_field(b.rssi_dbm)]
    out.aoa = [float(b.aoa_rad)]
    return out


def bearing_from_upstream_msg(msg: Any, sigma_aoa_rad: float, rx_id: str = "") -> Bearing:
    """The :class:`Bearing` of an upstream ``rf_msgs/Bearing`` (its first ``aoa`` and ``rssi``; upstream carries no
    sigma, channel or receiver name: ``sigma_aoa_rad`` and ``rx_id`` are the caller's, ``chan``/``bw_mhz`` 0).
    An empty ``aoa`` raises :class:`BearingMessageError`."""
    if len(msg.aoa) == 0:
        raise BearingMessageError("upstream rf_msgs/Bearing without an aoa")
    rssi = int(msg.rssi[0]) if len(msg.rssi) else 0
    return Bearing(t=time_from_msg(msg.header.stamp), rx_id=rx_id, txmac=mac_from_msg(msg.txmac), chan=0, bw_mhz=0,
                   rssi_dbm=float(rssi) if rssi != 0 else math.nan, aoa_rad=float(msg.aoa[0]),
                   sigma_aoa_rad=float(sigma_aoa_rad), seq=int(msg.seq))


# --- the CSI node's messages -----------------------------------------------------------------------------------
def rssi_msg(frame: Frame, rx_id: str) -> Rssi:
    """The ``rf_msgs/Rssi`` of a frame (unknown RSSI: 0)."""
    m = Rssi()
    m.header.stamp = time_to_msg(frame.t)
    m.header.frame_id = rx_id
    m.rx_id, m.txmac, m.chan, m.rssi = rx_id, mac_to_msg(frame.txmac), frame.chan, frame.rssi_dbm or 0
    return m


def access_points_msg(aps: Iterable[AccessPoint], t_s: float, rx_id: str) -> AccessPoints:
    """The ``rf_msgs/AccessPoints`` of one scan at ``t_s``: one Station per access point, all with its header."""
    msg = AccessPoints()
    msg.header.stamp = time_to_msg(t_s)
    msg.header.frame_id = rx_id
    for ap in aps:
        st = Station()
        st.header = msg.header
        st.mac, st.channel, st.rssi = mac_to_msg(ap.mac), ap.channel, ap.rssi_dbm
        msg.aps.append(st)
    return msg


def channel_switch_msg(rec: SwitchRecord, t_s: float, rx_id: str) -> ChannelSwitch:
    """The ``rf_msgs/ChannelSwitch`` of a measured switch stamped ``t_s``: ``from_channel`` -1 when unknown, and a
    switch with no frame on the new channel has ``downtime_s`` -1 and says so in ``reason``."""
    m = ChannelSwitch()
    m.header.stamp = time_to_msg(t_s)
    m.header.frame_id = rx_id
    m.rx_id = rx_id
    m.from_channel = rec.from_channel if rec.from_channel is not None else -1
    m.to_channel = rec.to_channel
    m.target_mac = mac_to_msg(rec.target_mac) if rec.target_mac else []
    m.downtime_s = rec.downtime_s if rec.downtime_s is not None else -1.0
    m.reason = rec.reason if rec.downtime_s is not None else f"{rec.reason} (no frames on the new channel)"
    return m


def receiver_status_msg(s: ReceiverStats, *, t_s: float, rx_id: str, control_channel: int, bw_mhz: int,
                        state: str, message: str) -> CsiStatus:
    """The CSI node's ``rf_msgs/CsiStatus``: the receiver counters (kernel buffer drops as reason
    ``kernel_buffer_full``), the capture's channel and the node state; no calibration at this stage."""
    m = CsiStatus()
    m.header.stamp = time_to_msg(t_s)
    m.header.frame_id = rx_id
    m.rx_id = rx_id
    m.datagrams_received, m.frames_published = s.datagrams_received, s.frames_emitted
    drops = dict(s.drops)
    if s.kernel_drops:
        drops["kernel_buffer_full"] = s.kernel_drops
    m.drop_reasons = sorted(drops)
    m.drop_counts = [int(drops[k]) for k in m.drop_reasons]
    m.frame_rate_hz = float(s.frame_rate_hz)
    m.control_channel, m.bw = control_channel, bw_mhz
    m.chan = centre_channel(control_channel, bw_mhz)
    m.state = state
    m.message = message
    m.calibration_loaded, m.calibration_state = False, "none"
    return m


__all__ = ["BearingMessageError", "access_points_msg", "bearing_from_estimate_msg", "bearing_from_upstream_msg",
           "bearing_to_estimate_msg", "bearing_to_upstream_msg", "channel_switch_msg", "clock_now_s",
           "frame_from_wifi_msg", "frame_to_wifi_msg", "mac_from_msg", "mac_to_msg", "quaternion_from_yaw",
           "receiver_status_msg", "rssi_msg", "serialized_stamp_s", "set_yaw", "time_from_msg", "time_to_msg",
           "yaw_from_quaternion"]
