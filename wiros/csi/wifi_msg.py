"""The one conversion between :class:`~wiros.csi.frames.Frame` and ``rf_msgs/Wifi`` (no ROS runtime needed).

Layout (identical to upstream rf_msgs/WiROS): ``csi_real``/``csi_imag`` hold ``csi.flatten(order='F')`` of the
``(n_sub, n_rows, n_cols)`` matrix, so ``flat = sub + n_sub * rx + n_sub * n_rows * tx``; ``n_rows = n_cols = 4``
(nexmon core and stream slots); ``chan`` is the centre channel; ``bw`` is in MHz; ``seq_num`` the raw 802.11
sequence-control field; ``rssi`` 0 means unknown. Upstream carries no chain mask, so on reading a chain is valid
when any of its values is non-zero.

The message definitions themselves live once, in ``msgs/rf_msgs`` (see :func:`rf_msgs_definitions`).
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from wiros.csi.errors import CsiError
from wiros.csi.frames import N_CHAINS, Frame
from wiros.csi.nexmon import mac_to_bytes, mac_to_str

WIFI_TYPE = "rf_msgs/msg/Wifi"
RF_MSGS_PACKAGE = "rf_msgs"
_REPO_MSG_DIR = Path(__file__).resolve().parents[2] / "msgs" / RF_MSGS_PACKAGE / "msg"


class WifiMessageError(CsiError, ValueError):
    """A Wifi message (or field dict) is inconsistent: wrong CSI length, bad MAC, too many chains."""


def rf_msgs_msg_dir() -> Path:
    """Directory holding the rf_msgs ``.msg`` files.

    The repository's ``msgs/rf_msgs/msg`` is the single source; the copy that the interface build installs into
    ``<prefix>/share/rf_msgs/msg`` (the venv, or any ``AMENT_PREFIX_PATH`` entry) is used when wiros runs from a
    non-editable install.
    """
    candidates = [_REPO_MSG_DIR, Path(sys.prefix) / "share" / RF_MSGS_PACKAGE / "msg"]
    candidates += [Path(p) / "share" / RF_MSGS_PACKAGE / "msg"
                   for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for directory in candidates:
        if (directory / "Wifi.msg").is_file():
            return directory
    raise CsiError("rf_msgs message definitions not found; searched " + ", ".join(map(str, candidates)))


def rf_msgs_definitions() -> dict[str, str]:
    """``{"rf_msgs/msg/Wifi": <msg text>, ...}`` for every message of the rf_msgs package."""
    directory = rf_msgs_msg_dir()
    return {f"{RF_MSGS_PACKAGE}/msg/{p.stem}": p.read_text(encoding="utf-8")
            for p in sorted(directory.glob("*.msg"))}


def _get(obj: Any, name: str) -> Any:
    return obj[name] if isinstance(obj, Mapping) else getattr(obj, name)


_SEC_MAX = 2**31 - 1        # builtin_interfaces/Time.sec is an int32


class StampError(CsiError, ValueError):
    """A time no ROS stamp can carry: negative, NaN, infinite or past 2038 (``Time.sec`` is an int32)."""


def stamp_from_time(t: float) -> tuple[int, int]:
    """(sec, nanosec) of a time in seconds, rounded to the nearest nanosecond, with nanosec in [0, 1e9)
    (0.9999999995 s is (1, 0)). A negative, non-finite or too large time raises :class:`StampError`."""
    if not math.isfinite(t) or t < 0:
        raise StampError(f"time {t!r} s cannot be a ROS stamp (it must be finite and >= 0)")
    sec = math.floor(t)
    nanosec = int(round((t - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    if sec > _SEC_MAX:
        raise StampError(f"time {t!r} s is past the last ROS stamp ({_SEC_MAX} s)")
    return int(sec), nanosec


def time_from_stamp(sec: int, nanosec: int) -> float:
    """The time in seconds of a (sec, nanosec) stamp (the inverse of :func:`stamp_from_time`)."""
    return int(sec) + int(nanosec) * 1e-9


def frame_to_wifi_fields(frame: Frame) -> dict[str, Any]:
    """The ``rf_msgs/Wifi`` fields of a frame, as a dict in message field order.

    ``header`` is ``{"stamp": {"sec", "nanosec"}, "frame_id"}``; ``txmac`` is a uint8 array of 6 bytes and
    ``csi_real``/``csi_imag`` are contiguous float64 arrays (Fortran-order flattening, see the module docstring).
    """
    csi = np.asarray(frame.csi)
    if csi.ndim != 3:
        raise WifiMessageError(f"frame csi must be (n_sub, n_rx, n_tx), got shape {csi.shape}")
    n_sub, n_rows, n_cols = csi.shape
    flat = csi.flatten(order="F")
    try:
        txmac = np.frombuffer(mac_to_bytes(frame.txmac), dtype=np.uint8).copy()
    except ValueError as exc:
        raise WifiMessageError(str(exc)) from None
    sec, nanosec = stamp_from_time(frame.t)
    rx_id = frame.rx_id or ""
    return {
        "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": rx_id},
        "ap_id": 0,
        "txmac": txmac,
        "chan": int(frame.chan),
        "n_sub": int(n_sub),
        "n_rows": int(n_rows),
        "n_cols": int(n_cols),
        "bw": int(frame.bw_mhz),
        "mcs": 0,
        "rssi": 0 if frame.rssi_dbm is None else int(frame.rssi_dbm),
        "fc": int(frame.fc or 0),
        "seq_num": int(frame.seq),
        "csi_real": np.ascontiguousarray(flat.real, dtype=np.float64),
        "csi_imag": np.ascontiguousarray(flat.imag, dtype=np.float64),
        "rx_id": rx_id,
        "msg_id": 0,
    }


def frame_from_wifi_fields(msg: Any) -> Frame:
    """A :class:`Frame` from a Wifi field dict, a rosbags message or an rclpy ``rf_msgs.msg.Wifi``.

    Matrices smaller than 4x4 are zero-padded (padding is invalid); larger ones raise :class:`WifiMessageError`.
    ``rssi == 0`` reads as unknown (``None``); ``rx_id`` falls back to ``header.frame_id`` when empty.
    """
    n_sub, n_rows, n_cols = int(_get(msg, "n_sub")), int(_get(msg, "n_rows")), int(_get(msg, "n_cols"))
    if n_rows > N_CHAINS or n_cols > N_CHAINS:
        raise WifiMessageError(f"{n_rows}x{n_cols} CSI matrix exceeds {N_CHAINS}x{N_CHAINS} chains")
    re = np.asarray(_get(msg, "csi_real"), dtype=np.float64)
    im = np.asarray(_get(msg, "csi_imag"), dtype=np.float64)
    expected = n_sub * n_rows * n_cols
    if re.size != expected or im.size != expected:
        raise WifiMessageError(f"csi_real/csi_imag have {re.size}/{im.size} values, "
                               f"n_sub*n_rows*n_cols = {n_sub}*{n_rows}*{n_cols} = {expected}")
    small = (re + 1j * im).reshape((n_sub, n_rows, n_cols), order="F")
    csi = np.zeros((n_sub, N_CHAINS, N_CHAINS), dtype=complex)
    csi[:, :n_rows, :n_cols] = small
    valid = np.any(csi != 0, axis=0)
    mac = bytes(np.asarray(_get(msg, "txmac"), dtype=np.uint8).tobytes())
    if len(mac) != 6:
        raise WifiMessageError(f"txmac has {len(mac)} bytes, expected 6")
    header = _get(msg, "header")
    stamp = _get(header, "stamp")
    t = time_from_stamp(_get(stamp, "sec"), _get(stamp, "nanosec"))
    rx_id = str(_get(msg, "rx_id") or _get(header, "frame_id") or "")
    rssi = int(_get(msg, "rssi"))
    return Frame(csi=csi, valid=valid, txmac=mac_to_str(mac), seq=int(_get(msg, "seq_num")),
                 chan=int(_get(msg, "chan")), bw_mhz=int(_get(msg, "bw")), rssi_dbm=None if rssi == 0 else rssi,
                 t=t, rx_id=rx_id, fc=int(_get(msg, "fc")), n_datagrams=int(valid.sum()))


__all__ = ["WIFI_TYPE", "StampError", "WifiMessageError", "frame_from_wifi_fields", "frame_to_wifi_fields",
           "rf_msgs_definitions", "rf_msgs_msg_dir", "stamp_from_time", "time_from_stamp"]
