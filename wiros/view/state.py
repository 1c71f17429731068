"""The view's state model: messages in, what the page draws out. No ROS, no server: the live source, the bag player
and the tests feed :meth:`ViewState.ingest`; the server reads :meth:`ViewState.changed`.

The state is a set of *layers*, each a JSON-ready dict under a key, with a version that grows when it changes, so a
client is sent only the layers that changed since it last heard (:meth:`ViewState.changed`):

- ``meta``: message and drop counters, topics, latest stamp, source; ``floor``: walls, obstacles and the true APs
  and devices of a simulated scene (:mod:`wiros.view.truth`); ``truth``: the true robot track at the robot's pose
  stamps;
- ``track:<topic>``: a robot track (odometry, SLAM's online pose, any pose), ``path:<topic>``: a ``nav_msgs/Path``
  (SLAM's optimised keyframes), ``fixes:<topic>``: the localizer's fixes;
- ``markers:<topic>``: a MarkerArray drawn by role: SLAM's AP map (2-sigma circles), the IoT mapper's devices
  (2-sigma ellipses), anything else as plain shapes;
- ``rays``: the current bearing of each (receiver, transmitter) as a ray from the receiver's pose;
- ``routers``: per router the CSI node's and bearing node's counters, channel, state and calibration;
- ``image:<topic>``: the latest profile image of a topic (RGB, base64); ``strings``: the last text per topic.

Bad input is a counted drop with its reason (``meta.drops``), never an exception out of :meth:`ingest`. Memory is
bounded: tracks thin themselves (``max_track_points``), fixes, rays and transmitters are capped.

The layers' payloads are built by :mod:`wiros.view.payloads`.
"""

from __future__ import annotations

import json
import math
import threading
from collections import OrderedDict
from typing import Any, Protocol

import numpy as np

from wiros.view import messages as M
from wiros.view.payloads import (Track, aps_from_markers, broken_polyline, encode_json, fixes_payload, image_payload,
                                 marker_role, markers_payload, pose_role, rounded)

RAY_TTL_S = 1.0                # a bearing older than this (behind its receiver's newest) is no longer drawn
MAX_TX_PER_RECEIVER = 64
MAX_FIXES = 500
MAX_STRING_CHARS = 300
FILTERED_DROPS = ("mac_filter",)   # drops by design (a receiver's MAC filter), counted apart from real drops
# message types the view shows (the demo recorder's, less the CSI frames and AP scans: counters come from status)
SHOWN_TYPES = (
    "nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseWithCovarianceStamped", "geometry_msgs/msg/PoseStamped",
    "nav_msgs/msg/Path", "visualization_msgs/msg/MarkerArray", "rf_msgs/msg/BearingEstimate",
    "rf_msgs/msg/CsiStatus", "rf_msgs/msg/ChannelSwitch", "sensor_msgs/msg/Image", "std_msgs/msg/String",
)


class Truth(Protocol):
    """What the state needs of a simulated scene's ground truth (:class:`wiros.view.truth.SceneTruth`)."""

    def floor(self) -> dict:
        """Walls, obstacles, true APs and devices (the ``floor`` layer)."""

    def robot_pose(self, t_stamp_s: float) -> tuple[float, float, float] | None:
        """The true robot pose (x, y, yaw) at a message stamp, or None (e.g. the epoch is not known yet)."""

    def receiver(self, rx_id: str) -> tuple[str, float, float, float] | None:
        """``("ap", x, y, yaw)`` for a static receiver, ``("robot", 0, 0, mount_yaw)`` for one on the robot."""


def normalise_type(msgtype: str) -> str:
    """``pkg/Name`` (ROS 1 style) as ``pkg/msg/Name``."""
    parts = msgtype.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else msgtype


def image_shown(topic: str) -> bool:
    """Image topics the view shows: the bearing nodes' profile images (``.../profile/image``)."""
    return "profile" in topic


def _namespace(topic: str) -> str:
    parts = [p for p in topic.split("/") if p]
    return parts[0] if len(parts) > 1 else ""


class ViewState:
    """Thread-safe; see the module docstring. ``truth`` is a simulated scene's ground truth, or None."""

    def __init__(self, truth: Truth | None = None, *, source: str = "", max_track_points: int = 2000,
                 epoch_s: Any = None) -> None:
        self.lock = threading.Lock()
        self.truth = truth
        self.source = source
        self.max_track_points = int(max_track_points)
        self._epoch = epoch_s                       # float, a callable returning float | None, or None
        self._version = 0
        self._versions: dict[str, int] = {}
        self._payloads: dict[str, dict] = {}        # key -> JSON-ready payload (built lazily, see _build)
        self._encoded: dict[str, tuple[int, str]] = {}
        self._dirty: set[str] = set()
        self.messages = 0
        self.drops: dict[str, int] = {}
        self.topic_counts: dict[str, list] = {}     # topic -> [type, messages]
        self.t_latest = -math.inf
        self.tracks: dict[str, tuple[str, Track]] = {}
        self.truth_track = Track(max_track_points)
        self.paths: dict[str, np.ndarray] = {}
        self.fixes: dict[str, list] = {}
        self.marker_sets: dict[str, OrderedDict] = {}
        self.bearings: dict[str, OrderedDict] = {}  # receiver name -> txmac -> BearingRecord
        self.bearing_rx: dict[str, str] = {}        # receiver name -> rx_id
        self.bearing_counts: dict[str, int] = {}
        self.status_csi: dict[str, dict] = {}       # router name -> last CSI node status
        self.status_bearing: dict[str, dict] = {}   # router name -> {(rx_id, chan, bw): last bearing status}
        self.switches: dict[str, int] = {}
        self.images: dict[str, tuple[float, np.ndarray]] = {}
        self.strings: dict[str, str] = {}
        self._touch("meta")
        if truth is not None:
            self._set("floor", truth.floor())

    # -- versions ------------------------------------------------------------------------------------------------
    def _touch(self, key: str) -> None:
        self._version += 1
        self._versions[key] = self._version
        self._dirty.add(key)

    def _set(self, key: str, payload: dict) -> None:
        self._touch(key)
        self._payloads[key] = payload
        self._dirty.discard(key)

    @property
    def version(self) -> int:
        """The newest version of any layer."""
        return self._version

    def epoch_s(self) -> float | None:
        """The scene's epoch (stamp of simulated time 0) when known."""
        e = self._epoch() if callable(self._epoch) else self._epoch
        return float(e) if e is not None else None

    # -- input ---------------------------------------------------------------------------------------------------
    def drop(self, reason: str) -> None:
        """Count a message that was not used, by reason."""
        with self.lock:
            self._drop(reason)

    def _drop(self, reason: str) -> None:
        self.drops[reason] = self.drops.get(reason, 0) + 1
        self._touch("meta")

    def ingest(self, topic: str, msgtype: str, msg: Any) -> bool:
        """Take one message of ``msgtype`` (``pkg/msg/Name``) from ``topic``; False when it was dropped."""
        kind = normalise_type(msgtype)
        handler = self._HANDLERS.get(kind)
        with self.lock:
            self.messages += 1
            entry = self.topic_counts.setdefault(topic, [kind, 0])
            entry[1] += 1
            self._touch("meta")
            if handler is None:
                self._drop(f"type not shown: {kind}")
                return False
            try:
                handler(self, topic, kind, msg)
            except M.MessageError as exc:
                self._drop(str(exc))
                return False
            except Exception as exc:  # noqa: BLE001 - a malformed message of any shape is a counted drop
                self._drop(f"{kind.rsplit('/', 1)[-1]}: malformed message ({type(exc).__name__})")
                return False
        return True

    def _stamp(self, t: float) -> None:
        if math.isfinite(t) and t > self.t_latest:
            self.t_latest = t

    def _truth_at(self, t: float) -> None:
        if self.truth is None or not t > self.truth_track.t:
            return
        p = self.truth.robot_pose(t)
        if p is not None:
            self.truth_track.add(*p, t=t)
            self._touch("truth")

    def _on_pose(self, topic: str, kind: str, msg: Any) -> None:
        rec = {"nav_msgs/msg/Odometry": M.odometry, "geometry_msgs/msg/PoseStamped": M.pose_stamped}.get(
            kind, M.pose_with_covariance)(msg)
        self._stamp(rec.t)
        role = pose_role(kind, topic)
        if role == "fix":
            fixes = self.fixes.setdefault(topic, [])
            fixes.append((rec.t, rec.x, rec.y, rec.yaw, rec.cov_xy))
            if len(fixes) > MAX_FIXES:
                del fixes[: len(fixes) - MAX_FIXES]
            self._touch(f"fixes:{topic}")
            return
        if topic not in self.tracks:
            self.tracks[topic] = (role, Track(self.max_track_points))
        self.tracks[topic][1].add(rec.x, rec.y, rec.yaw, rec.t, rec.cov_xy)
        self._touch(f"track:{topic}")
        if role in ("odom", "slam"):
            self._truth_at(rec.t)
        self._touch("rays")

    def _on_path(self, topic: str, kind: str, msg: Any) -> None:
        pts = M.path_xy(msg)
        self._stamp(M.stamp_s(msg.header.stamp))
        self.paths[topic] = pts
        self._touch(f"path:{topic}")

    def _on_markers(self, topic: str, kind: str, msg: Any) -> None:
        recs = M.markers(msg)
        current = self.marker_sets.setdefault(topic, OrderedDict())
        for m in recs:
            if m.action == M.MARKER_DELETEALL:
                current.clear()
            elif m.action == M.MARKER_DELETE:
                current.pop((m.ns, m.id), None)
            else:
                current[(m.ns, m.id)] = m
        self._touch(f"markers:{topic}")
        if marker_role(topic) == "aps":
            self._touch("rays")

    def _on_bearing(self, topic: str, kind: str, msg: Any) -> None:
        b = M.bearing_estimate(msg)
        self._stamp(b.t)
        name = _namespace(topic) or b.rx_id
        per_tx = self.bearings.setdefault(name, OrderedDict())
        per_tx.pop(b.txmac, None)
        per_tx[b.txmac] = b
        while len(per_tx) > MAX_TX_PER_RECEIVER:
            per_tx.popitem(last=False)
        self.bearing_rx[name] = b.rx_id
        self.bearing_counts[name] = self.bearing_counts.get(name, 0) + 1
        self._touch("rays")
        self._touch("routers")

    def _on_status(self, topic: str, kind: str, msg: Any) -> None:
        s = M.csi_status(msg)
        if s["rx_id"] == "recorder":          # the demo recorder's lag report, not a router
            return
        name = _namespace(topic) or s["rx_id"]
        if "bearing" in topic.rsplit("/", 1)[-1]:
            self.status_bearing.setdefault(name, {})[(s["rx_id"], s["chan"], s["bw"])] = s
        else:
            self.status_csi[name] = s
        self._touch("routers")

    def _on_switch(self, topic: str, kind: str, msg: Any) -> None:
        s = M.channel_switch(msg)
        name = _namespace(topic) or s["rx_id"]
        self.switches[name] = self.switches.get(name, 0) + 1
        self._touch("routers")

    def _on_image(self, topic: str, kind: str, msg: Any) -> None:
        if not image_shown(topic):
            return
        t, rgb = M.image_rgb(msg)
        self.images[topic] = (t, rgb)
        self._touch(f"image:{topic}")

    def _on_string(self, topic: str, kind: str, msg: Any) -> None:
        self.strings[topic] = str(msg.data)[:MAX_STRING_CHARS]
        self._touch("strings")

    _HANDLERS = {
        "nav_msgs/msg/Odometry": _on_pose, "geometry_msgs/msg/PoseWithCovarianceStamped": _on_pose,
        "geometry_msgs/msg/PoseStamped": _on_pose, "nav_msgs/msg/Path": _on_path,
        "visualization_msgs/msg/MarkerArray": _on_markers, "rf_msgs/msg/BearingEstimate": _on_bearing,
        "rf_msgs/msg/CsiStatus": _on_status, "rf_msgs/msg/ChannelSwitch": _on_switch,
        "sensor_msgs/msg/Image": _on_image, "std_msgs/msg/String": _on_string,
    }

    # -- output --------------------------------------------------------------------------------------------------
    def robot_pose(self) -> tuple[float, float, float] | None:
        """The robot pose rays of robot-mounted receivers start from: the truth when simulated, else SLAM's online
        pose, else odometry, else any pose."""
        if self.truth_track.pose is not None:
            return self.truth_track.pose
        for role in ("slam", "odom", "pose"):
            for r, tr in self.tracks.values():
                if r == role and tr.pose is not None:
                    return tr.pose
        return None

    def _ap_estimates(self) -> dict[str, tuple[float, float, float | None]]:
        """SLAM's AP map: label -> (x, y, yaw or None), from the ``aps`` marker topics."""
        out: dict[str, tuple[float, float, float | None]] = {}
        for topic, ms in self.marker_sets.items():
            if marker_role(topic) == "aps":
                for ap in aps_from_markers(list(ms.values())):
                    out[ap["label"]] = (ap["x"], ap["y"], ap["yaw"])
        return out

    def _receiver_pose(self, name: str, rx_id: str, est: dict) -> tuple[float, float, float] | None:
        """Where a receiver's array is and its yaw in the map (the truth when simulated, else SLAM's AP map for an
        AP, else on the robot)."""
        mount = 0.0
        if self.truth is not None:
            rcv = self.truth.receiver(rx_id) or self.truth.receiver(name)
            if rcv is not None and rcv[0] == "ap":
                return rcv[1], rcv[2], rcv[3]
            if rcv is not None:
                mount = rcv[3]
        else:
            for key in (name, rx_id):
                if key in est and est[key][2] is not None:
                    x, y, yaw = est[key]
                    return x, y, float(yaw)
        robot = self.robot_pose()
        if robot is None:
            return None
        return robot[0], robot[1], robot[2] + mount

    def _rays(self) -> dict:
        est = self._ap_estimates() if self.truth is None else {}
        rays = []
        for name, per_tx in self.bearings.items():
            if not per_tx:
                continue
            pose = self._receiver_pose(name, self.bearing_rx.get(name, name), est)
            if pose is None:
                continue
            newest = max(b.t for b in per_tx.values())
            for b in per_tx.values():
                if b.t < newest - RAY_TTL_S:
                    continue
                theta = math.remainder(pose[2] + b.aoa_rad, 2 * math.pi)
                rays.append({"router": name, "tx": b.txmac, "x": rounded(pose[0]), "y": rounded(pose[1]),
                             "theta": rounded(theta, 4), "sigma": rounded(b.sigma_aoa_rad, 4),
                             "rssi": rounded(b.rssi_dbm, 1), "t": rounded(b.t)})
        return {"rays": rays}

    def _routers(self) -> dict:
        rows = {}
        for name in sorted(set(self.status_csi) | set(self.status_bearing) | set(self.bearing_counts)):
            csi = self.status_csi.get(name, {})
            keys = self.status_bearing.get(name, {})
            b_drops: dict[str, int] = {}
            for s in keys.values():
                for reason, n in s["drops"].items():
                    b_drops[reason] = b_drops.get(reason, 0) + n
            calib = sorted({s["calibration_state"] or ("loaded" if s["calibration_loaded"] else "none")
                            for s in keys.values()})
            rows[name] = {
                "rx_id": csi.get("rx_id") or next(iter(keys), ("",))[0] or self.bearing_rx.get(name, ""),
                "state": csi.get("state", ""), "message": csi.get("message", "")[:MAX_STRING_CHARS],
                "chan": csi.get("chan") or next((k[1] for k in keys), 0), "bw": csi.get("bw", 0),
                "datagrams": csi.get("datagrams_received", 0), "frames": csi.get("frames_published", 0),
                "rate_hz": rounded(csi.get("frame_rate_hz", math.nan), 1),
                "csi_drops": sum(n for k, n in csi.get("drops", {}).items() if k not in FILTERED_DROPS),
                "csi_filtered": sum(n for k, n in csi.get("drops", {}).items() if k in FILTERED_DROPS),
                "csi_drop_reasons": csi.get("drops", {}),
                "bearings_in": sum(s["datagrams_received"] for s in keys.values()),
                "bearings_out": sum(s["frames_published"] for s in keys.values()),
                "bearing_drops": sum(b_drops.values()), "bearing_drop_reasons": b_drops,
                "calibration": "/".join(calib) if calib else "",
                "bearings_seen": self.bearing_counts.get(name, 0), "switches": self.switches.get(name, 0)}
        return {"routers": rows}

    def _meta(self) -> dict:
        epoch = self.epoch_s()
        t = self.t_latest if math.isfinite(self.t_latest) else None
        return {"source": self.source, "messages": self.messages, "drops": dict(self.drops),
                "topics": {k: {"type": v[0], "messages": v[1]} for k, v in sorted(self.topic_counts.items())},
                "t_latest": rounded(t) if t is not None else None, "epoch": epoch,
                "t_scene": rounded(t - epoch, 2) if t is not None and epoch is not None else None,
                "version": self._version}

    def _build(self, key: str) -> dict:
        kind, _, topic = key.partition(":")
        if kind == "meta":
            return self._meta()
        if kind == "truth":
            return self.truth_track.payload("truth")
        if kind == "track":
            role, tr = self.tracks[topic]
            return tr.payload(role)
        if kind == "path":
            return {"role": "slam_path" if "slam" in topic.lower() else "path",
                    "points": broken_polyline(self.paths[topic])}
        if kind == "fixes":
            return fixes_payload(self.fixes[topic])
        if kind == "markers":
            return markers_payload(topic, list(self.marker_sets[topic].values()))
        if kind == "rays":
            return self._rays()
        if kind == "routers":
            return self._routers()
        if kind == "image":
            t, rgb = self.images[topic]
            return image_payload(_namespace(topic), t, rgb)
        if kind == "strings":
            return {"strings": dict(sorted(self.strings.items()))}
        return self._payloads[key]

    def _payload(self, key: str) -> dict:
        if key in self._dirty or key not in self._payloads:
            self._payloads[key] = self._build(key)
            self._dirty.discard(key)
        return self._payloads[key]

    def changed(self, since: dict[str, int]) -> tuple[dict[str, str], dict[str, int]]:
        """The layers whose version is newer than in ``since`` as encoded JSON (key -> text), and the versions they
        had; a client keeps the versions and passes them next time."""
        with self.lock:
            out, vers = {}, {}
            for key, v in self._versions.items():
                if since.get(key, -1) >= v:
                    continue
                cached = self._encoded.get(key)
                if cached is None or cached[0] != v:
                    try:
                        cached = (v, encode_json(self._payload(key)))
                    except Exception as exc:  # noqa: BLE001 - one layer that cannot be drawn must not stop the rest
                        why = f"view: layer {key.split(':')[0]} failed ({type(exc).__name__})"
                        self.drops[why] = self.drops.get(why, 0) + 1
                        continue
                    self._encoded[key] = cached
                out[key], vers[key] = cached[1], v
            return out, vers

    def snapshot(self) -> dict:
        """Every layer, decoded (the ``/state.json`` of the server; what the tests look at)."""
        enc, _ = self.changed({})
        return {k: json.loads(v) for k, v in enc.items()}


__all__ = ["FILTERED_DROPS", "RAY_TTL_S", "SHOWN_TYPES", "Truth", "ViewState", "image_shown", "normalise_type"]
