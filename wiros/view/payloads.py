"""The JSON-ready payloads of the view's layers (:mod:`wiros.view.state`): robot tracks that thin themselves, broken
polylines, marker layers drawn by role (SLAM's AP map, the IoT mapper's devices, plain shapes), the localizer's fixes,
profile images, and the compact JSON encoding the page can parse (no NaN or infinity)."""

from __future__ import annotations

import base64
import json
import math
from typing import Any

import numpy as np

from wiros.view import messages as M

JUMP_M = 2.0                   # tracks and paths are not joined across a jump this long (kidnap, re-anchor)


def rounded(v: float, nd: int = 3) -> float | None:
    """``v`` rounded to ``nd`` decimals for the page; None when it is not finite."""
    return round(float(v), nd) if math.isfinite(v) else None


class Track:
    """A robot track kept for drawing, as segments: a jump of more than ``jump_m`` between two poses (a kidnap, a
    re-anchor) starts a new segment. Points are at least ``min_step_m`` apart; past ``max_points`` every other point
    is dropped and the step doubles, so a long run stays ``max_points`` long and covers all of it."""

    def __init__(self, max_points: int = 2000, min_step_m: float = 0.02, jump_m: float = JUMP_M) -> None:
        self.max_points = max(8, int(max_points))
        self.min_step_m = float(min_step_m)
        self.jump_m = float(jump_m)
        self.segments: list[list[tuple[float, float]]] = []
        self.pose: tuple[float, float, float] | None = None
        self.cov_xy: tuple[float, float, float] | None = None
        self.t = -math.inf

    @property
    def xy(self) -> list[tuple[float, float]]:
        """Every kept point, segments joined."""
        return [p for seg in self.segments for p in seg]

    def add(self, x: float, y: float, yaw: float, t: float = math.nan,
            cov_xy: tuple[float, float, float] | None = None) -> None:
        """Append a pose (the latest pose is always kept, the point only when far enough from the last one)."""
        jumped = self.pose is not None and math.hypot(x - self.pose[0], y - self.pose[1]) > self.jump_m
        self.pose, self.cov_xy = (x, y, yaw), cov_xy
        if math.isfinite(t):
            self.t = t
        if jumped or not self.segments:
            self.segments.append([])
        seg = self.segments[-1]
        if seg and math.hypot(x - seg[-1][0], y - seg[-1][1]) < self.min_step_m:
            return
        seg.append((x, y))
        if sum(len(sg) for sg in self.segments) > self.max_points:
            self.segments = [sg[::2] + ([sg[-1]] if sg and len(sg) % 2 == 0 else []) for sg in self.segments]
            self.min_step_m *= 2.0

    def payload(self, role: str) -> dict:
        """The track as the page draws it: points up to the latest pose, ``[null, null]`` between segments."""
        pts: list[list[float | None]] = []
        for i, seg in enumerate(self.segments):
            if i:
                pts.append([None, None])
            pts += [[rounded(x), rounded(y)] for x, y in seg]
        if self.pose is not None and self.segments and self.segments[-1] and self.segments[-1][-1] != self.pose[:2]:
            pts.append([rounded(self.pose[0]), rounded(self.pose[1])])
        return {"role": role, "points": pts,
                "pose": [rounded(v) for v in self.pose] if self.pose else None,
                "cov": [rounded(v, 5) for v in self.cov_xy] if self.cov_xy else None}


def broken_polyline(pts: np.ndarray, jump_m: float = JUMP_M) -> list[list[float | None]]:
    """(N, 2) points as the page's polyline, with ``[null, null]`` where consecutive points are more than
    ``jump_m`` apart (SLAM's path across a re-anchor)."""
    out: list[list[float | None]] = []
    for i, (x, y) in enumerate(pts):
        if i and math.hypot(x - pts[i - 1][0], y - pts[i - 1][1]) > jump_m:
            out.append([None, None])
        out.append([rounded(x), rounded(y)])
    return out


def pose_role(msgtype: str, topic: str) -> str:
    """What a pose topic is: ``odom``, ``slam`` (SLAM's online pose), ``fix`` (the localizer) or ``pose``."""
    if msgtype == "nav_msgs/msg/Odometry":
        return "odom"
    low = topic.lower()
    if "slam" in low:
        return "slam"
    if "initialpose" in low or "local" in low:
        return "fix"
    return "pose"


def marker_role(topic: str) -> str:
    """What a MarkerArray topic is: ``aps`` (SLAM's AP map), ``devices`` (the IoT mapper) or ``markers``."""
    low = topic.lower()
    if "slam" in low or "ap_markers" in low:
        return "aps"
    if "iot" in low or "device" in low:
        return "devices"
    return "markers"

def fixes_payload(fixes: list) -> dict:
    """The ``fixes:<topic>`` layer: ``(t, x, y, yaw, cov_xy or None)`` per fix."""
    return {"role": "fix", "fixes": [[rounded(t), rounded(x), rounded(y), rounded(yaw, 4),
                                      [rounded(c, 5) for c in cov] if cov else None] for t, x, y, yaw, cov in fixes]}


def image_payload(router: str, t: float, rgb: np.ndarray) -> dict:
    """The ``image:<topic>`` layer: an (h, w, 3) uint8 RGB image as base64."""
    return {"router": router, "t": rounded(t), "w": int(rgb.shape[1]), "h": int(rgb.shape[0]),
            "rgb": base64.b64encode(rgb.tobytes()).decode("ascii")}


def finite_or_none(v: Any) -> Any:
    """``v`` with every non-finite float, in nested dicts, lists and tuples too, replaced by None."""
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: finite_or_none(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [finite_or_none(x) for x in v]
    return v


def encode_json(payload: dict) -> str:
    """Compact JSON; a NaN or infinity anywhere becomes null (the page's JSON.parse refuses them)."""
    try:
        return json.dumps(payload, separators=(",", ":"), allow_nan=False)
    except ValueError:
        return json.dumps(finite_or_none(payload), separators=(",", ":"), allow_nan=False)


def aps_from_markers(ms: list[M.MarkerRecord]) -> list[dict]:
    """SLAM's AP map markers: per AP a SPHERE (scale = max(0.2 m, 2 sigma) of the larger axis), an ARROW (yaw) and
    a TEXT (id) with ids 3j, 3j+1, 3j+2 (apps/slam/node.py); a sphere's label/yaw come from its own triple."""
    by_id = {(m.ns, m.id): m for m in ms}
    out = []
    for m in ms:
        if m.type != M.SPHERE:
            continue
        text = by_id.get((m.ns, m.id + 2))
        arrow = by_id.get((m.ns, m.id + 1))
        out.append({"label": text.text if text is not None and text.type == M.TEXT else f"{m.ns}/{m.id}",
                    "x": m.x, "y": m.y, "r2sigma": m.scale_x,
                    "yaw": arrow.yaw if arrow is not None and arrow.type == M.ARROW else None})
    return out


def markers_payload(topic: str, ms: list[M.MarkerRecord]) -> dict:
    """The ``markers:<topic>`` layer, drawn by the topic's :func:`marker_role`."""
    role = marker_role(topic)
    if role == "aps":
        aps = aps_from_markers(ms)
        return {"role": role, "aps": [{"label": a["label"], "x": rounded(a["x"]), "y": rounded(a["y"]),
                                       "r2sigma": rounded(a["r2sigma"]),
                                       "yaw": rounded(a["yaw"], 4) if a["yaw"] is not None else None} for a in aps]}
    if role == "devices":
        # the IoT mapper: per device id j a SPHERE ("devices"), a LINE_STRIP 2-sigma ellipse and a TEXT (its MAC)
        dev: dict[int, dict] = {}
        for m in ms:
            d = dev.setdefault(m.id, {"label": "", "x": None, "y": None, "ellipse": []})
            if m.type == M.SPHERE:
                d["x"], d["y"] = rounded(m.x), rounded(m.y)
            elif m.type == M.LINE_STRIP:
                d["ellipse"] = [[rounded(x), rounded(y)] for x, y in m.points]
            elif m.type == M.TEXT:
                d["label"] = m.text
                if d["x"] is None:
                    d["x"], d["y"] = rounded(m.x), rounded(m.y)
        return {"role": role, "devices": [d for _, d in sorted(dev.items()) if d["x"] is not None]}
    shapes: list[dict] = []
    for m in ms:
        if m.type == M.LINE_STRIP or m.points:
            shapes.append({"kind": "line", "points": [[rounded(x), rounded(y)] for x, y in m.points]})
        elif m.type == M.TEXT:
            shapes.append({"kind": "text", "x": rounded(m.x), "y": rounded(m.y), "text": m.text})
        else:
            shapes.append({"kind": "circle", "x": rounded(m.x), "y": rounded(m.y),
                           "r": rounded(max(m.scale_x, 0.05) / 2)})
    return {"role": role, "shapes": shapes}


__all__ = ["JUMP_M", "Track", "aps_from_markers", "broken_polyline", "encode_json", "finite_or_none", "fixes_payload",
           "image_payload", "marker_role", "markers_payload", "pose_role", "rounded"]
