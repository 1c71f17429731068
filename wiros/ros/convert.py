"""rclpy-side message conversions: fill ``rf_msgs.msg`` objects from core types (needs the built rf_msgs package).

The field mapping itself lives in :mod:`wiros.csi.wifi_msg`; this module only copies it into rclpy messages.
Reading goes through :func:`wiros.csi.wifi_msg.frame_from_wifi_fields`, which accepts rclpy messages directly.
"""

from __future__ import annotations

from array import array

import numpy as np
from rf_msgs.msg import Wifi

from wiros.csi.frames import Frame
from wiros.csi.wifi_msg import frame_from_wifi_fields, frame_to_wifi_fields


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
    """The frame carried by an rclpy ``rf_msgs/msg/Wifi``."""
    return frame_from_wifi_fields(msg)


__all__ = ["frame_from_wifi_msg", "frame_to_wifi_msg"]
