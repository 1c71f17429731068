"""The view's recorded source: a rosbag2 (directory, ``.mcap``, ``.db3``) or ROS 1 ``.bag`` played into the state,
read with rosbags (no ROS runtime; the rf_msgs types come from :func:`wiros.csi.bag.wifi_typestore`, or from the
definitions the bag embeds).

Messages go in log-time order, paced at ``rate`` times their recorded speed (0: as fast as they decode). A
message that does not decode is a counted drop; a bag that is missing, of the wrong kind or was cut off fails
before anything is served, with the :class:`~wiros.csi.errors.CaptureError` of :func:`wiros.csi.bag.bag_info`.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

from wiros.view.state import SHOWN_TYPES, ViewState, image_shown, normalise_type


@dataclass
class PlayResult:
    """How a playback ended."""

    messages: int               # messages handed to the state
    skipped: int                # messages of types the view does not show
    duration_s: float           # recorded time span played
    stopped: bool               # stopped before the end


def check_bag(path: str | Path):
    """The bag's :class:`~wiros.csi.bag.BagInfo`, or a :class:`~wiros.csi.errors.CaptureError` saying what is
    wrong with the path (missing, not a recording, interrupted, corrupt)."""
    from wiros.csi.bag import bag_info
    return bag_info(path)


def play_bag(path: str | Path, state: ViewState, *, rate: float = 1.0, stop: threading.Event | None = None) \
        -> PlayResult:
    """Feed the bag's shown topics into ``state``; returns when it ends or ``stop`` is set."""
    from rosbags.highlevel import AnyReader

    from wiros.csi.bag import wifi_typestore
    from wiros.csi.errors import CaptureError

    path = Path(path)
    info = check_bag(path)
    target = path.parent if path.name == "metadata.yaml" else path
    stop = stop or threading.Event()
    n = skipped = 0
    t_first = t_last = None
    try:
        with AnyReader([target], default_typestore=wifi_typestore(info.kind == "ros1")) as reader:
            conns = []
            for c in reader.connections:
                kind = normalise_type(c.msgtype)
                if kind in SHOWN_TYPES and (kind != "sensor_msgs/msg/Image" or image_shown(c.topic)):
                    conns.append(c)
                else:
                    skipped += c.msgcount
            wall0 = time.monotonic()
            for conn, t_ns, raw in reader.messages(connections=conns):
                if stop.is_set():
                    return PlayResult(n, skipped, _span(t_first, t_last), True)
                t_first = t_ns if t_first is None else t_first
                t_last = t_ns
                if rate > 0:
                    wait = wall0 + (t_ns - t_first) * 1e-9 / rate - time.monotonic()
                    if wait > 0 and stop.wait(wait):
                        return PlayResult(n, skipped, _span(t_first, t_last), True)
                try:
                    msg = reader.deserialize(raw, conn.msgtype)
                except Exception:  # noqa: BLE001 - one undecodable message is a counted drop, the rest plays
                    state.drop(f"bag: undecodable {normalise_type(conn.msgtype)} message")
                    continue
                state.ingest(conn.topic, conn.msgtype, msg)
                n += 1
    except CaptureError:
        raise
    except Exception as exc:  # rosbags, sqlite/apsw and mcap errors on damaged files have no common base
        raise CaptureError(path, f"corrupt or truncated recording: {type(exc).__name__}: {exc}") from exc
    return PlayResult(n, skipped, _span(t_first, t_last), False)


def _span(t0: int | None, t1: int | None) -> float:
    return 0.0 if t0 is None or t1 is None else (t1 - t0) * 1e-9


__all__ = ["PlayResult", "check_bag", "play_bag"]
