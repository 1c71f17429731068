"""Message objects to plain records for the view, by field name: the same code reads rclpy messages (live) and
rosbags messages (a recorded bag), so it imports neither.

:mod:`wiros.ros.convert` is the project's converter module, but it imports the rclpy message packages at load time
(a bag plays without a ROS runtime, and the state's tests run without one); so this module reuses its ROS-free
halves (:func:`wiros.csi.wifi_msg.time_from_stamp`, :func:`wiros.csi.nexmon.mac_to_str`) and keeps its own
three-line yaw (the same formula as ``wiros.ros.convert.yaw_from_quaternion``). Every function raises
:class:`MessageError` (a reason for the view's drop counter) on a field that is missing, of the wrong shape or not
finite where it must be.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from wiros.csi.nexmon import mac_to_str
from wiros.csi.wifi_msg import time_from_stamp


class MessageError(ValueError):
    """A message the view cannot use; ``str(exc)`` is the drop reason."""


def stamp_s(stamp: Any) -> float:
    """``builtin_interfaces/Time`` as seconds."""
    return time_from_stamp(stamp.sec, stamp.nanosec)


def yaw_rad(q: Any) -> float:
    """Yaw (rotation about z) of a ``geometry_msgs/Quaternion``, rad in [-pi, pi]."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def mac_text(b: Any) -> str:
    """A MAC address (``uint8[]`` field: bytes, array('B'), a uint8 ndarray or a list) as ``aa:bb:cc:dd:ee:ff``."""
    return mac_to_str(bytes(bytearray(b)))


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _pose_xyyaw(pose: Any, what: str) -> tuple[float, float, float]:
    x, y, yaw = float(pose.position.x), float(pose.position.y), yaw_rad(pose.orientation)
    if not _finite(x, y, yaw):
        raise MessageError(f"{what}: non-finite pose")
    return x, y, yaw


@dataclass(frozen=True)
class PoseRecord:
    """A stamped planar pose; ``cov_xy`` = (sxx, sxy, syy) m^2 when the message carries a covariance."""

    t: float
    x: float
    y: float
    yaw: float
    cov_xy: tuple[float, float, float] | None = None


def odometry(msg: Any) -> PoseRecord:
    """``nav_msgs/Odometry``."""
    x, y, yaw = _pose_xyyaw(msg.pose.pose, "odometry")
    return PoseRecord(stamp_s(msg.header.stamp), x, y, yaw)


def pose_with_covariance(msg: Any) -> PoseRecord:
    """``geometry_msgs/PoseWithCovarianceStamped`` (row-major 6x6 covariance: x, y, z, roll, pitch, yaw)."""
    x, y, yaw = _pose_xyyaw(msg.pose.pose, "pose")
    c = np.asarray(msg.pose.covariance, float).reshape(-1)
    cov = None
    if c.size == 36 and np.isfinite(c[[0, 1, 7]]).all():
        cov = (float(c[0]), float(c[1]), float(c[7]))
    return PoseRecord(stamp_s(msg.header.stamp), x, y, yaw, cov)


def pose_stamped(msg: Any) -> PoseRecord:
    """``geometry_msgs/PoseStamped``."""
    x, y, yaw = _pose_xyyaw(msg.pose, "pose")
    return PoseRecord(stamp_s(msg.header.stamp), x, y, yaw)


def path_xy(msg: Any) -> np.ndarray:
    """``nav_msgs/Path`` as (N, 2) x, y; non-finite poses are left out (an empty path is a valid path)."""
    pts = np.array([(float(p.pose.position.x), float(p.pose.position.y)) for p in msg.poses], float).reshape(-1, 2)
    return pts[np.isfinite(pts).all(axis=1)]


@dataclass(frozen=True)
class MarkerRecord:
    """One ``visualization_msgs/Marker``, in the plane: what the view needs of it."""

    ns: str
    id: int
    type: int            # Marker.ARROW 0, SPHERE 2, LINE_STRIP 4, TEXT_VIEW_FACING 9, ...
    action: int          # ADD 0, DELETE 2, DELETEALL 3
    x: float
    y: float
    yaw: float
    scale_x: float
    text: str
    points: tuple[tuple[float, float], ...]


MARKER_ADD, MARKER_DELETE, MARKER_DELETEALL = 0, 2, 3
ARROW, SPHERE, LINE_STRIP, TEXT = 0, 2, 4, 9


def markers(msg: Any) -> list[MarkerRecord]:
    """``visualization_msgs/MarkerArray``; a marker with a non-finite position raises (the whole array drops)."""
    out = []
    for m in msg.markers:
        action = int(m.action)
        if action == MARKER_DELETEALL:
            out.append(MarkerRecord(str(m.ns), int(m.id), int(m.type), action, 0.0, 0.0, 0.0, 0.0, "", ()))
            continue
        x, y = float(m.pose.position.x), float(m.pose.position.y)
        yaw = yaw_rad(m.pose.orientation)
        if action == MARKER_ADD and not _finite(x, y, yaw):
            raise MessageError("markers: non-finite marker position")
        pts = tuple((float(p.x), float(p.y)) for p in m.points if _finite(float(p.x), float(p.y)))
        out.append(MarkerRecord(str(m.ns), int(m.id), int(m.type), action, x, y, yaw, float(m.scale.x),
                                str(m.text), pts))
    return out


@dataclass(frozen=True)
class BearingRecord:
    """One ``rf_msgs/BearingEstimate``: AoA (rad) in the receiver's array frame, toward ``txmac``."""

    t: float
    rx_id: str
    txmac: str
    aoa_rad: float
    sigma_aoa_rad: float
    rssi_dbm: float
    chan: int
    calibrated: bool


def bearing_estimate(msg: Any) -> BearingRecord:
    """``rf_msgs/BearingEstimate``; a non-finite AoA raises."""
    aoa = float(msg.aoa_rad)
    if not math.isfinite(aoa):
        raise MessageError("bearing: non-finite aoa_rad")
    sigma = float(msg.sigma_aoa_rad)
    return BearingRecord(stamp_s(msg.header.stamp), str(msg.rx_id), mac_text(msg.txmac), aoa,
                         sigma if math.isfinite(sigma) else math.nan, float(msg.rssi), int(msg.chan),
                         bool(msg.calibrated))


def csi_status(msg: Any) -> dict:
    """``rf_msgs/CsiStatus`` as a plain dict (counters, channel, state, calibration)."""
    reasons, counts = list(msg.drop_reasons), [int(c) for c in msg.drop_counts]
    if len(reasons) != len(counts):
        raise MessageError("status: drop_reasons and drop_counts differ in length")
    return {"t": stamp_s(msg.header.stamp), "rx_id": str(msg.rx_id),
            "datagrams_received": int(msg.datagrams_received), "frames_published": int(msg.frames_published),
            "drops": {str(r): c for r, c in zip(reasons, counts)}, "frame_rate_hz": float(msg.frame_rate_hz),
            "chan": int(msg.chan), "control_channel": int(msg.control_channel), "bw": int(msg.bw),
            "state": str(msg.state), "message": str(msg.message), "calibration_loaded": bool(msg.calibration_loaded),
            "calibration_state": str(msg.calibration_state), "lag_s": float(msg.lag_s)}


def image_rgb(msg: Any, max_side: int = 256) -> tuple[float, np.ndarray]:
    """``sensor_msgs/Image`` (rgb8, bgr8 or mono8) as (stamp, (H, W, 3) uint8), subsampled to at most ``max_side``
    pixels a side; another encoding or a buffer shorter than ``height * step`` raises."""
    h, w, step, enc = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding)
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1}.get(enc)
    if channels is None:
        raise MessageError(f"image: encoding {enc!r} not shown (rgb8, bgr8, mono8)")
    if h <= 0 or w <= 0 or step < w * channels:
        raise MessageError("image: bad size")
    data = msg.data
    buf = np.frombuffer(data, np.uint8) if isinstance(data, (bytes, bytearray, memoryview)) \
        else np.asarray(data, np.uint8).reshape(-1)
    if buf.size < h * step:
        raise MessageError("image: data shorter than height * step")
    img = buf[:h * step].reshape(h, step)[:, :w * channels].reshape(h, w, channels)
    if enc == "bgr8":
        img = img[:, :, ::-1]
    elif enc == "mono8":
        img = np.repeat(img, 3, axis=2)
    k = max(1, math.ceil(max(h, w) / max_side))
    return stamp_s(msg.header.stamp), np.ascontiguousarray(img[::k, ::k])


def channel_switch(msg: Any) -> dict:
    """``rf_msgs/ChannelSwitch``."""
    return {"t": stamp_s(msg.header.stamp), "rx_id": str(msg.rx_id), "from": int(msg.from_channel),
            "to": int(msg.to_channel), "reason": str(msg.reason)}


__all__ = ["ARROW", "LINE_STRIP", "MARKER_ADD", "MARKER_DELETE", "MARKER_DELETEALL", "SPHERE", "TEXT",
           "BearingRecord", "MarkerRecord", "MessageError", "PoseRecord", "bearing_estimate", "channel_switch",
           "csi_status", "image_rgb", "mac_text", "markers", "odometry", "path_xy", "pose_stamped",
           "pose_with_covariance", "stamp_s", "yaw_rad"]
