"""`wiros view`: the state model (messages in -> what is drawn; bad input -> counted drops), the server (page,
state, WebSocket updates, a client that goes away), the CLI's errors (missing or corrupt bag, port in use), a bag
played into the view, and the page in a real browser (headless chromium over the DevTools protocol) beside a small
scripted ROS 2 publisher: the map is drawn, the robot path is where it was published, and the page updates."""

from __future__ import annotations

import base64
import contextlib
import json
import math
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from ros_helpers import ros_processes  # noqa: F401  (fixture)
from wiros.view import messages as M
from wiros.view.errors import ViewError
from wiros.view.server import ViewServer, bind_socket, ws_accept
from wiros.view.payloads import Track
from wiros.view.state import RAY_TTL_S, ViewState

WIROS = [sys.executable, "-m", "wiros"]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")

# ---------------------------------------------------------------------------------------------------------------
# messages built with rosbags' typestore (pure Python: the same field names as rclpy's, no ROS runtime)


def _store():
    from wiros.csi.bag import wifi_typestore
    return wifi_typestore()


def _default(nt, spec):
    from rosbags.typesys.store import Nodetype
    if nt == Nodetype.BASE:
        t = spec[0]
        return "" if t == "string" else False if t == "bool" else 0.0 if t.startswith("float") else 0
    if nt == Nodetype.NAME:
        return msg(spec)
    sub, n = spec[0], (spec[1] if nt == Nodetype.ARRAY else 0)
    if sub[0] == Nodetype.BASE and sub[1][0] != "string":
        dtype = {"float64": np.float64, "float32": np.float32, "bool": np.bool_}.get(sub[1][0], np.int64)
        if sub[1][0] in ("uint8", "byte", "char"):
            dtype = np.uint8
        return np.zeros(n, dtype)
    return [_default(*sub) for _ in range(n)]


def msg(name: str, **fields):
    """A rosbags message of type ``name`` with every field not given at its default."""
    store = _store()
    _, defs = store.fielddefs[name]
    return store.types[name](**{f: fields[f] if f in fields else _default(nt, spec) for f, (nt, spec) in defs})


def hdr(t: float, frame: str = "map"):
    sec = int(math.floor(t))
    return msg("std_msgs/msg/Header", stamp=msg("builtin_interfaces/msg/Time", sec=sec,
                                                 nanosec=min(999_999_999, int(round((t - sec) * 1e9)))),
               frame_id=frame)


def pose(x: float, y: float, yaw: float = 0.0):
    return msg("geometry_msgs/msg/Pose", position=msg("geometry_msgs/msg/Point", x=x, y=y, z=0.0),
               orientation=msg("geometry_msgs/msg/Quaternion", x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)))


def odom(t, x, y, yaw=0.0):
    return msg("nav_msgs/msg/Odometry", header=hdr(t, "odom"),
               pose=msg("geometry_msgs/msg/PoseWithCovariance", pose=pose(x, y, yaw)))


def pose_cov(t, x, y, yaw=0.0, var=0.04):
    cov = np.zeros(36)
    cov[0] = cov[7] = var
    return msg("geometry_msgs/msg/PoseWithCovarianceStamped", header=hdr(t),
               pose=msg("geometry_msgs/msg/PoseWithCovariance", pose=pose(x, y, yaw), covariance=cov))


def path(t, pts):
    return msg("nav_msgs/msg/Path", header=hdr(t),
               poses=[msg("geometry_msgs/msg/PoseStamped", header=hdr(t), pose=pose(x, y)) for x, y in pts])


def marker(mid, mtype, x, y, *, ns="wiros_aps", yaw=0.0, scale=0.2, text="", action=0, points=()):
    return msg("visualization_msgs/msg/Marker", header=hdr(0.0), ns=ns, id=mid, type=mtype, action=action,
               pose=pose(x, y, yaw), scale=msg("geometry_msgs/msg/Vector3", x=scale, y=scale, z=scale), text=text,
               points=[msg("geometry_msgs/msg/Point", x=px, y=py, z=0.0) for px, py in points])


def marker_array(*ms):
    return msg("visualization_msgs/msg/MarkerArray", markers=list(ms))


def slam_aps(*aps):
    """SLAM's AP map as apps/slam/node.py publishes it: (label, x, y, yaw, 2-sigma) -> SPHERE, ARROW, TEXT."""
    out = []
    for j, (label, x, y, yaw, two_sigma) in enumerate(aps):
        out += [marker(3 * j, 2, x, y, yaw=yaw, scale=two_sigma), marker(3 * j + 1, 0, x, y, yaw=yaw, scale=1.0),
                marker(3 * j + 2, 9, x, y, yaw=yaw, text=label)]
    return marker_array(*out)


def bearing(t, rx_id, aoa, tx=(2, 0, 0, 0, 1, 1), sigma=0.05):
    return msg("rf_msgs/msg/BearingEstimate", header=hdr(t), rx_id=rx_id, txmac=np.array(tx, np.uint8),
               aoa_rad=aoa, sigma_aoa_rad=sigma, chan=36, bw=20, rssi=-50)


def status(t, rx_id, *, frames=10, datagrams=12, drops=(("bad_magic", 2),), state="streaming", calib="", bw=20):
    return msg("rf_msgs/msg/CsiStatus", header=hdr(t), rx_id=rx_id, datagrams_received=datagrams,
               frames_published=frames, drop_reasons=[r for r, _ in drops],
               drop_counts=np.array([n for _, n in drops], np.uint64), frame_rate_hz=10.0, chan=36, bw=bw,
               state=state, calibration_state=calib, calibration_loaded=calib == "loaded")


def image(t, rgb: np.ndarray, encoding="rgb8"):
    h, w, _ = rgb.shape
    return msg("sensor_msgs/msg/Image", header=hdr(t), height=h, width=w, encoding=encoding, step=w * 3,
               data=rgb.reshape(-1).astype(np.uint8))


class FakeTruth:
    """Ground truth of a scene with ap1 at (8, 5) yaw pi, and the robot on y = 1.5 from x = 1 at 0.5 m/s."""

    def __init__(self, epoch_s: float = 0.0) -> None:
        self.epoch_s = epoch_s

    def floor(self):
        return {"name": "fake", "walls": [[0, 0, 10, 0]], "obstacles": [], "aps": [], "devices": [],
                "robots": ["robot"]}

    def robot_pose(self, t):
        return (1.0 + 0.5 * (t - self.epoch_s), 1.5, 0.0)

    def receiver(self, rx_id):
        return {"127.0.1.1": ("ap", 8.0, 5.0, math.pi), "ap1": ("ap", 8.0, 5.0, math.pi),
                "127.0.0.2": ("robot", 0.0, 0.0, math.pi / 2)}.get(rx_id)


# ---------------------------------------------------------------------------------------------------------------
# (1) the state model


def test_tracks_paths_and_fixes_are_drawn_from_their_topics():
    s = ViewState()
    for k in range(5):
        assert s.ingest("/odom", "nav_msgs/msg/Odometry", odom(k, 1.0 + k, 2.0))
        assert s.ingest("/slam_node/pose", "geometry_msgs/msg/PoseWithCovarianceStamped", pose_cov(k, 1.0 + k, 2.5))
    s.ingest("/slam_node/path", "nav_msgs/msg/Path", path(4, [(1, 2), (3, 2), (5, 2)]))
    s.ingest("/initialpose", "geometry_msgs/msg/PoseWithCovarianceStamped", pose_cov(3, 4.0, 4.0, var=0.25))
    snap = s.snapshot()
    assert snap["track:/odom"]["role"] == "odom"
    assert snap["track:/odom"]["points"] == [[1.0 + k, 2.0] for k in range(5)]
    assert snap["track:/odom"]["pose"] == [5.0, 2.0, 0.0]
    assert snap["track:/slam_node/pose"]["role"] == "slam" and snap["track:/slam_node/pose"]["cov"] == [0.04, 0, 0.04]
    assert snap["path:/slam_node/path"] == {"role": "slam_path", "points": [[1, 2], [3, 2], [5, 2]]}
    (fix,) = snap["fixes:/initialpose"]["fixes"]
    assert fix[1:3] == [4.0, 4.0] and fix[4] == [0.25, 0.0, 0.25]
    assert snap["meta"]["messages"] == 12 and snap["meta"]["drops"] == {}
    assert snap["meta"]["t_latest"] == 4.0


def test_truth_track_follows_the_robot_pose_stamps_and_floor_is_drawn():
    s = ViewState(FakeTruth(100.0), epoch_s=100.0)
    for k in range(4):
        s.ingest("/odom", "nav_msgs/msg/Odometry", odom(100.0 + k, 9.0, 9.0))      # odometry far off: truth is not
    snap = s.snapshot()
    assert snap["floor"]["walls"] == [[0, 0, 10, 0]]
    assert snap["truth"]["points"] == [[1.0 + 0.5 * k, 1.5] for k in range(4)]
    assert snap["meta"]["t_scene"] == 3.0


def test_slam_ap_markers_become_aps_with_2_sigma_and_devices_their_ellipses():
    s = ViewState()
    s.ingest("/slam_node/ap_markers", "visualization_msgs/msg/MarkerArray",
             slam_aps(("ap1", 5.0, 6.0, 1.0, 0.8), ("ap2", -1.0, 2.0, 0.0, 0.2)))
    aps = s.snapshot()["markers:/slam_node/ap_markers"]
    assert aps["role"] == "aps"
    assert aps["aps"] == [{"label": "ap1", "x": 5.0, "y": 6.0, "r2sigma": 0.8, "yaw": 1.0},
                          {"label": "ap2", "x": -1.0, "y": 2.0, "r2sigma": 0.2, "yaw": 0.0}]
    ellipse = [(3 + math.cos(a), 4 + 0.5 * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 9)]
    devices = marker_array(marker(0, 0, 0, 0, action=3),                                    # DELETEALL first
                           marker(0, 2, 3.0, 4.0, ns="devices"), marker(0, 4, 0, 0, ns="ellipses", points=ellipse),
                           marker(0, 9, 3.0, 4.0, ns="labels", text="02:00:00:00:02:01"))
    s.ingest("/iot_mapper/devices", "visualization_msgs/msg/MarkerArray", devices)
    (d,) = s.snapshot()["markers:/iot_mapper/devices"]["devices"]
    assert d["label"] == "02:00:00:00:02:01" and (d["x"], d["y"]) == (3.0, 4.0)
    assert np.allclose(d["ellipse"], ellipse, atol=1e-3)
    s.ingest("/iot_mapper/devices", "visualization_msgs/msg/MarkerArray", marker_array(marker(0, 0, 0, 0, action=3)))
    assert s.snapshot()["markers:/iot_mapper/devices"]["devices"] == []                      # DELETEALL clears


def test_rays_start_at_the_receiver_pose_truth_when_simulated():
    s = ViewState(FakeTruth(), epoch_s=0.0)
    s.ingest("/odom", "nav_msgs/msg/Odometry", odom(2.0, 0.0, 0.0))           # truth robot at (2, 1.5), yaw 0
    s.ingest("/ap1/bearing_estimate", "rf_msgs/msg/BearingEstimate", bearing(2.0, "127.0.1.1", 0.25))
    s.ingest("/robot/bearing_estimate", "rf_msgs/msg/BearingEstimate", bearing(2.0, "127.0.0.2", 0.5))
    rays = {r["router"]: r for r in s.snapshot()["rays"]["rays"]}
    assert (rays["ap1"]["x"], rays["ap1"]["y"]) == (8.0, 5.0)
    assert rays["ap1"]["theta"] == pytest.approx(math.remainder(math.pi + 0.25, 2 * math.pi), abs=1e-4)
    assert (rays["robot"]["x"], rays["robot"]["y"]) == (2.0, 1.5)
    assert rays["robot"]["theta"] == pytest.approx(math.pi / 2 + 0.5, abs=1e-4)    # robot yaw + mount + AoA


def test_rays_without_truth_use_slam_ap_map_and_robot_pose_and_expire():
    s = ViewState()
    s.ingest("/slam_node/ap_markers", "visualization_msgs/msg/MarkerArray", slam_aps(("ap1", 5.0, 6.0, 1.0, 0.5)))
    s.ingest("/slam_node/pose", "geometry_msgs/msg/PoseWithCovarianceStamped", pose_cov(1.0, 2.0, 3.0, yaw=0.5))
    s.ingest("/ap1/bearing_estimate", "rf_msgs/msg/BearingEstimate", bearing(1.0, "127.0.1.1", 0.1))
    s.ingest("/robot/bearing_estimate", "rf_msgs/msg/BearingEstimate", bearing(1.0, "127.0.0.2", 0.2, tx=(1,) * 6))
    s.ingest("/robot/bearing_estimate", "rf_msgs/msg/BearingEstimate",
             bearing(1.0 + RAY_TTL_S + 0.5, "127.0.0.2", -0.2, tx=(2,) * 6))
    rays = s.snapshot()["rays"]["rays"]
    by = {(r["router"], r["tx"]): r for r in rays}
    assert by[("ap1", "02:00:00:00:01:01")]["theta"] == pytest.approx(1.1) and by[("ap1", "02:00:00:00:01:01")]["x"] == 5
    assert by[("robot", "02:02:02:02:02:02")]["theta"] == pytest.approx(0.3) and by[("robot", "02:02:02:02:02:02")]["x"] == 2
    assert ("robot", "01:01:01:01:01:01") not in by                  # older than the TTL behind its receiver's newest


def test_router_counters_from_csi_and_bearing_status():
    s = ViewState()
    s.ingest("/ap1/status", "rf_msgs/msg/CsiStatus",
             status(1, "127.0.1.1", frames=90, datagrams=100, drops=(("bad_magic", 2), ("mac_filter", 30))))
    s.ingest("/ap1/bearing_status", "rf_msgs/msg/CsiStatus",
             status(1, "127.0.1.1", frames=80, datagrams=90, drops=(("rssi", 4),), calib="loaded"))
    s.ingest("/ap1/bearing_status", "rf_msgs/msg/CsiStatus",
             status(1, "127.0.1.1", frames=5, datagrams=6, drops=(("rssi", 1),), calib="stale", bw=40))
    s.ingest("/ap1/bearing_estimate", "rf_msgs/msg/BearingEstimate", bearing(1, "127.0.1.1", 0.0))
    s.ingest("/demo/recorder_status", "rf_msgs/msg/CsiStatus", status(1, "recorder"))     # not a router
    r = s.snapshot()["routers"]["routers"]
    assert list(r) == ["ap1"]
    a = r["ap1"]
    assert (a["frames"], a["datagrams"], a["csi_drops"], a["chan"], a["state"]) == (90, 100, 2, 36, "streaming")
    assert a["csi_filtered"] == 30 and a["csi_drop_reasons"] == {"bad_magic": 2, "mac_filter": 30}
    assert (a["bearings_in"], a["bearings_out"], a["bearing_drops"]) == (96, 85, 5)
    assert a["calibration"] == "loaded/stale" and a["bearings_seen"] == 1


def test_profile_images_latest_per_topic_and_bad_images_drop():
    s = ViewState()
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[:, :, 0] = 200
    rgb[1, 2] = (1, 2, 3)
    assert s.ingest("/ap1/profile/image", "sensor_msgs/msg/Image", image(1.0, rgb))
    assert s.ingest("/ap1/profile/image", "sensor_msgs/msg/Image", image(2.0, rgb[:, :, ::-1].copy(), "bgr8"))
    im = s.snapshot()["image:/ap1/profile/image"]
    assert (im["w"], im["h"], im["t"], im["router"]) == (6, 4, 2.0, "ap1")
    got = np.frombuffer(base64.b64decode(im["rgb"]), np.uint8).reshape(4, 6, 3)
    assert np.array_equal(got, rgb)                                        # bgr8 shown in its true colours
    bad = image(3.0, rgb)
    bad.height = 40                                                        # claims more rows than it carries
    assert not s.ingest("/ap1/profile/image", "sensor_msgs/msg/Image", bad)
    assert not s.ingest("/ap1/profile/image", "sensor_msgs/msg/Image", image(3.0, rgb, "32FC1"))
    assert s.snapshot()["meta"]["drops"] == {"image: data shorter than height * step": 1,
                                             "image: encoding '32FC1' not shown (rgb8, bgr8, mono8)": 1}
    assert s.snapshot()["image:/ap1/profile/image"]["t"] == 2.0           # the last good one stays


def test_bad_input_is_a_counted_drop_not_a_crash():
    s = ViewState()
    assert not s.ingest("/odom", "nav_msgs/msg/Odometry", odom(1.0, float("nan"), 0.0))
    assert not s.ingest("/robot/bearing_estimate", "rf_msgs/msg/BearingEstimate", bearing(1.0, "x", float("inf")))
    assert not s.ingest("/odom", "nav_msgs/msg/Odometry", SimpleNamespace(header=None))           # wrong shape
    assert not s.ingest("/slam_node/ap_markers", "visualization_msgs/msg/MarkerArray",
                        marker_array(marker(0, 2, float("nan"), 0.0)))
    assert not s.ingest("/ap1/status", "rf_msgs/msg/CsiStatus",
                        msg("rf_msgs/msg/CsiStatus", drop_reasons=["a", "b"], drop_counts=np.array([1], np.uint64)))
    assert not s.ingest("/x", "std_msgs/msg/Float64", SimpleNamespace(data=1.0))
    assert s.ingest("/odom", "nav_msgs/msg/Odometry", odom(2.0, 1.0, 1.0))                      # still going
    drops = s.snapshot()["meta"]["drops"]
    assert drops == {"odometry: non-finite pose": 1, "bearing: non-finite aoa_rad": 1,
                     "Odometry: malformed message (AttributeError)": 1, "markers: non-finite marker position": 1,
                     "status: drop_reasons and drop_counts differ in length": 1,
                     "type not shown: std_msgs/msg/Float64": 1}
    assert s.snapshot()["meta"]["messages"] == 7
    assert s.snapshot()["track:/odom"]["points"] == [[1.0, 1.0]]


def test_a_layer_that_cannot_be_encoded_is_left_out_and_counted():
    s = ViewState()
    s.ingest("/odom", "nav_msgs/msg/Odometry", odom(1.0, 1.0, 1.0))
    s.ingest("/slam_node/ap_markers", "visualization_msgs/msg/MarkerArray", slam_aps(("ap1", 1.0, 1.0, 0.0, math.nan)))
    s.tracks["/odom"] = ("odom", None)                        # a broken layer (cannot happen through ingest)
    s._touch("track:/odom")
    snap = s.snapshot()
    assert "track:/odom" not in snap and snap["markers:/slam_node/ap_markers"]["aps"][0]["r2sigma"] is None
    assert s.drops == {"view: layer track failed (AttributeError)": 1}


def test_tracks_stay_bounded_and_cover_the_whole_run():
    tr = Track(max_points=100, min_step_m=0.01)
    for k in range(10_000):
        tr.add(0.01 * k, 0.0, 0.0)
    assert len(tr.xy) <= 101 and len(tr.segments) == 1
    drawn = tr.payload("odom")["points"]
    assert drawn[0] == [0.0, 0.0] and drawn[-1][0] == pytest.approx(99.99)     # up to the latest pose
    assert max(b[0] - a[0] for a, b in zip(tr.xy, tr.xy[1:])) < 2.0      # evenly thinned, no gap


def test_jumps_break_tracks_and_paths():
    s = ViewState()
    for k, x in enumerate([0.0, 0.5, 1.0, 9.0, 9.5]):                         # a kidnap between 1.0 and 9.0
        s.ingest("/slam_node/pose", "geometry_msgs/msg/PoseWithCovarianceStamped", pose_cov(k, x, 0.0))
    s.ingest("/slam_node/path", "nav_msgs/msg/Path", path(5, [(0, 0), (1, 0), (8, 0), (8.5, 0)]))
    snap = s.snapshot()
    assert snap["track:/slam_node/pose"]["points"] == [[0, 0], [0.5, 0], [1, 0], [None, None], [9, 0], [9.5, 0]]
    assert snap["path:/slam_node/path"]["points"] == [[0, 0], [1, 0], [None, None], [8, 0], [8.5, 0]]


def test_changed_sends_only_layers_that_changed():
    s = ViewState()
    s.ingest("/odom", "nav_msgs/msg/Odometry", odom(1.0, 1.0, 1.0))
    s.ingest("/slam_node/path", "nav_msgs/msg/Path", path(1.0, [(0, 0)]))
    first, vers = s.changed({})
    assert {"meta", "track:/odom", "path:/slam_node/path"} <= set(first)
    assert s.changed(vers) == ({}, {})
    s.ingest("/odom", "nav_msgs/msg/Odometry", odom(2.0, 2.0, 2.0))
    again, _ = s.changed(vers)
    assert set(again) == {"meta", "track:/odom", "rays"}
    assert json.loads(again["track:/odom"])["pose"] == [2.0, 2.0, 0.0]


def test_message_helpers():
    assert M.mac_text(np.array([2, 0, 0, 0, 1, 255], np.uint8)) == "02:00:00:00:01:ff"
    assert M.mac_text(bytes([1, 2, 3, 4, 5, 6])) == "01:02:03:04:05:06"
    assert M.yaw_rad(pose(0, 0, 2.0).orientation) == pytest.approx(2.0)
    assert M.stamp_s(hdr(12.25).stamp) == pytest.approx(12.25)


# ---------------------------------------------------------------------------------------------------------------
# the server


def _ws_connect(port: int) -> socket.socket:
    s = socket.create_connection(("127.0.0.1", port), timeout=10)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(f"GET /ws HTTP/1.1\r\nHost: x\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
              f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n".encode())
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    assert b" 101 " in head.split(b"\r\n")[0] and ws_accept(key).encode() in head
    return s


def _ws_read(s: socket.socket) -> tuple[int, bytes]:
    def exact(n):
        out = b""
        while len(out) < n:
            chunk = s.recv(n - len(out))
            assert chunk, "connection closed"
            out += chunk
        return out
    b0, b1 = exact(2)
    n = b1 & 0x7F
    if n == 126:
        n = struct.unpack("!H", exact(2))[0]
    elif n == 127:
        n = struct.unpack("!Q", exact(8))[0]
    return b0 & 0x0F, exact(n)


def test_server_page_state_updates_and_a_client_that_goes_away():
    s = ViewState(source="test")
    srv = ViewServer(s, "127.0.0.1", 0, push_period_s=0.05)
    url = srv.start()
    try:
        page = urllib.request.urlopen(url, timeout=10).read().decode()
        assert '<canvas id="map">' in page
        assert "http://" not in page and "https://" not in page       # nothing fetched from elsewhere
        with pytest.raises(urllib.error.HTTPError):
            urllib.request.urlopen(url + "nothing", timeout=10)
        rude = _ws_connect(srv.port)
        op, body = _ws_read(rude)
        assert op == 1 and json.loads(body) == {"type": "update", "layers": {"meta": json.loads(body)["layers"]["meta"]}}
        s.ingest("/odom", "nav_msgs/msg/Odometry", odom(1.0, 1.0, 2.0))
        op, body = _ws_read(rude)
        assert op == 1 and json.loads(body)["layers"]["track:/odom"]["points"] == [[1.0, 2.0]]
        rude.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
        rude.close()                                                   # reset, no close frame
        s.ingest("/odom", "nav_msgs/msg/Odometry", odom(2.0, 2.0, 2.5))
        polite = _ws_connect(srv.port)
        op, body = _ws_read(polite)
        assert json.loads(body)["layers"]["track:/odom"]["points"] == [[1.0, 2.0], [2.0, 2.5]]   # full state first
        s.ingest("/odom", "nav_msgs/msg/Odometry", odom(3.0, 3.0, 3.0))
        op, body = _ws_read(polite)
        assert set(json.loads(body)["layers"]) == {"meta", "track:/odom", "rays"}           # then what changed
        state = json.load(urllib.request.urlopen(url + "state.json", timeout=10))
        assert state["meta"]["messages"] == 3
        deadline = time.monotonic() + 5
        while srv.clients != 1 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert srv.clients == 1 and srv.clients_total == 2
        polite.close()
    finally:
        srv.stop()


def test_port_in_use_is_a_view_error():
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen(1)
        port = holder.getsockname()[1]
        with pytest.raises(ViewError, match=f"port {port} on 127.0.0.1 is in use"):
            bind_socket("127.0.0.1", port)


# ---------------------------------------------------------------------------------------------------------------
# (3), (4) the CLI: a bag, bad input


def _write_bag(bag_path: Path, n: int = 40) -> dict:
    """A small bag of what the demo's graph publishes; returns what it holds."""
    from rosbags.rosbag2 import Writer
    store = _store()
    items = []
    for k in range(n):
        t = 1000.0 + 0.1 * k
        items.append(("/odom", "nav_msgs/msg/Odometry", odom(t, 1.0 + 0.1 * k, 2.0), t))
        items.append(("/robot/bearing_estimate", "rf_msgs/msg/BearingEstimate", bearing(t, "127.0.0.2", 0.3), t))
        if k % 10 == 9:
            items.append(("/slam_node/path", "nav_msgs/msg/Path",
                          path(t, [(1.0 + 0.1 * j, 2.5) for j in range(k + 1)]), t))
            items.append(("/slam_node/ap_markers", "visualization_msgs/msg/MarkerArray",
                          slam_aps(("ap1", 5.0, 6.0, 1.0, 0.6)), t))
            items.append(("/robot/status", "rf_msgs/msg/CsiStatus", status(t, "127.0.0.2", frames=10 * k), t))
    items.append(("/odom", "nav_msgs/msg/Odometry", odom(1010.0, float("nan"), 0.0), 1010.0))     # a bad one
    with Writer(bag_path, version=9) as w:
        conns = {}
        for topic, kind, m, t in items:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, kind, typestore=store)
            w.write(conns[topic], int(t * 1e9), store.serialize_cdr(m, kind))
    return {"messages": len(items), "odom_x_end": 1.0 + 0.1 * (n - 1)}


def _cli(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([*WIROS, "view", *args], capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)


@contextlib.contextmanager
def _view_process(*args: str, env: dict | None = None):
    """``wiros view ARGS --port 0``; yields (process, url) once it serves."""
    p = subprocess.Popen([*WIROS, "view", *args, "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, stdin=subprocess.DEVNULL, env=env, start_new_session=True)
    try:
        line = p.stdout.readline()
        if "serving http://" not in line:
            p.kill()
            pytest.fail(f"wiros view did not serve: {line!r} {p.stderr.read()[-2000:]!r}")
        yield p, line.split("serving ", 1)[1].split(" ", 1)[0]
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 2)
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, 9)
                p.wait(5)


def _get_state(url: str) -> dict:
    return json.load(urllib.request.urlopen(url + "state.json", timeout=10))


def test_view_plays_a_bag(tmp_path):
    bag = tmp_path / "run_bag"
    want = _write_bag(bag)
    with _view_process(str(bag), "--rate", "0") as (p, url):
        deadline = time.monotonic() + 30
        while _get_state(url)["meta"]["messages"] < want["messages"] and time.monotonic() < deadline:
            time.sleep(0.2)
        st = _get_state(url)
        assert st["meta"]["messages"] == want["messages"]
        assert st["meta"]["drops"] == {"odometry: non-finite pose": 1}
        assert st["track:/odom"]["pose"][0] == pytest.approx(want["odom_x_end"])
        assert len(st["path:/slam_node/path"]["points"]) == 40
        assert st["markers:/slam_node/ap_markers"]["aps"][0]["label"] == "ap1"
        assert st["routers"]["routers"]["robot"]["frames"] == 390
        assert str(bag) in st["meta"]["source"]
        assert "end of the bag: " in p.stdout.readline()
    assert p.returncode == 0, p.stderr.read()


def test_view_exits_at_the_end_of_a_bag_when_asked(tmp_path):
    bag = tmp_path / "b.mcap"
    from rosbags.rosbag2 import StoragePlugin, Writer
    store = _store()
    with Writer(tmp_path / "dir", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        w.write(c, 1, store.serialize_cdr(odom(0.0, 1.0, 1.0), "nav_msgs/msg/Odometry"))
    (tmp_path / "dir" / "dir.mcap").rename(bag)
    r = _cli(str(bag), "--rate", "0", "--exit-at-end", "--port", "0")
    assert r.returncode == 0, r.stderr
    assert "end of the bag: 1 messages" in r.stdout


@pytest.mark.parametrize("kind", ["missing", "not_a_bag", "corrupt_mcap", "cut_off_dir"])
def test_bad_bag_is_a_one_line_error(tmp_path, kind):
    if kind == "missing":
        target = tmp_path / "nope.mcap"
    elif kind == "not_a_bag":
        target = tmp_path / "notes.txt"
        target.write_text("hello\n")
    elif kind == "corrupt_mcap":
        target = tmp_path / "x.mcap"
        target.write_bytes(b"\x89MCAP0\r\n" + os.urandom(200) + b"\x89MCAP0\r\n")
    else:
        target = tmp_path / "cut"
        target.mkdir()
        (target / "cut_0.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)
    r = _cli(str(target), "--port", "0")
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("wiros view: error: ") and str(target) in lines[0], r.stderr
    assert "serving" not in r.stdout                                  # nothing served


def test_port_in_use_is_a_one_line_error(tmp_path):
    bag = tmp_path / "b"
    _write_bag(bag, n=2)
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", 0))
        holder.listen(1)
        port = holder.getsockname()[1]
        r = _cli(str(bag), "--port", str(port))
    assert r.returncode == 2
    assert r.stderr.strip() == (f"wiros view: error: port {port} on 127.0.0.1 is in use (another wiros view?); "
                                "choose another with --port, or --port 0 for a free one")


def test_bad_flags_are_one_line_errors():
    for args, text in ((["--port", "70000"], "--port must be in [0, 65535]"), (["--rate", "-1"], "--rate must be"),
                       (["--update-hz", "0"], "--update-hz must be")):
        r = _cli(*args)
        assert r.returncode == 2 and text in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_view_help_imports_nothing_heavy():
    probe = ("import sys\nfrom wiros.cli import main\ntry:\n    main(['view', '--help'])\nexcept SystemExit:\n    pass\n"
             "print(sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'rclpy', 'rosbags', 'yaml', 'scipy'}"
             " | {m for m in sys.modules if m.startswith('wiros.view')}))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


# ---------------------------------------------------------------------------------------------------------------
# (2) a real browser: headless chromium over the DevTools protocol, beside a scripted ROS 2 publisher

SCENE = """
name: view_test
description: a 24 x 6 m hall for the view's browser test (the tracks stay inside it for 40 s)
walls:
  - {polygon: [[0, 0], [24, 0], [24, 6], [0, 6]]}
aps:
  - {id: ap1, position: [20.0, 5.0], yaw_deg: 180, rx_id: 127.0.1.1}
robots:
  - {id: robot, rx_id: 127.0.0.2, trajectory: {type: waypoints, points: [[1, 1.5], [23, 1.5]], speed_mps: 0.5,
     loop: false}}
devices:
  - {id: phone, position: [12.0, 4.5]}
"""
ODOM_Y, SLAM_Y, SPEED = 2.6, 2.0, 0.5           # the publisher's tracks: x = 1 + SPEED * t along these lines

PUBLISHER = r"""
import math, sys, time
import rclpy
from geometry_msgs.msg import Point, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from sensor_msgs.msg import Image
from visualization_msgs.msg import Marker, MarkerArray
from rf_msgs.msg import BearingEstimate, CsiStatus

epoch, duration, odom_y, slam_y, speed = map(float, sys.argv[1:6])
rclpy.init()
node = rclpy.create_node("view_test_publisher")
P = {t: node.create_publisher(c, t, 10) for t, c in [
    ("/odom", Odometry), ("/slam_node/pose", PoseWithCovarianceStamped), ("/slam_node/path", Path),
    ("/slam_node/ap_markers", MarkerArray), ("/initialpose", PoseWithCovarianceStamped),
    ("/iot_mapper/devices", MarkerArray), ("/robot/bearing_estimate", BearingEstimate),
    ("/ap1/bearing_estimate", BearingEstimate), ("/robot/status", CsiStatus), ("/ap1/status", CsiStatus),
    ("/robot/profile/image", Image)]}

def stamp(h, t):
    h.stamp.sec = int(t); h.stamp.nanosec = int((t - int(t)) * 1e9); h.frame_id = "map"

def setpose(p, x, y, yaw=0.0):
    p.position.x, p.position.y = float(x), float(y); p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)

print("publishing", flush=True)
t_wall0 = time.monotonic(); k = 0; keyframes = []
while (el := time.monotonic() - t_wall0) < duration:
    t = epoch + el; x = 1.0 + speed * el
    o = Odometry(); stamp(o.header, t); setpose(o.pose.pose, x, odom_y); P["/odom"].publish(o)
    s = PoseWithCovarianceStamped(); stamp(s.header, t); setpose(s.pose.pose, x, slam_y)
    c = [0.0] * 36; c[0] = c[7] = 0.02; s.pose.covariance = c; P["/slam_node/pose"].publish(s)
    for rx, name, aoa in (("127.0.0.2", "/robot/bearing_estimate", math.atan2(5.0 - 1.5, 20.0 - (1.0 + 0.5 * el))),
                          ("127.0.1.1", "/ap1/bearing_estimate", math.atan2(1.5 - 5.0, (1.0 + 0.5 * el) - 20.0) - math.pi)):
        b = BearingEstimate(); stamp(b.header, t); b.rx_id = rx; b.txmac = [2, 0, 0, 0, 1, 1]; b.aoa_rad = aoa
        b.sigma_aoa_rad = 0.05; b.chan = 36; b.bw = 20; P[name].publish(b)
    if k % 5 == 0:
        keyframes.append((t, x))
        path = Path(); stamp(path.header, t)
        for tk, xk in keyframes:
            ps = PoseStamped(); stamp(ps.header, tk); setpose(ps.pose, xk, slam_y); path.poses.append(ps)
        P["/slam_node/path"].publish(path)
        arr = MarkerArray()
        for kind, mtype in ((0, Marker.SPHERE), (1, Marker.ARROW), (2, Marker.TEXT_VIEW_FACING)):
            m = Marker(); stamp(m.header, t); m.ns = "wiros_aps"; m.id = kind; m.type = mtype
            setpose(m.pose, 19.6, 4.7, math.pi); m.scale.x = m.scale.y = m.scale.z = 0.8 if kind == 0 else 1.0
            m.text = "ap1" if kind == 2 else ""; arr.markers.append(m)
        P["/slam_node/ap_markers"].publish(arr)
        dev = MarkerArray(); clear = Marker(); clear.action = Marker.DELETEALL; dev.markers.append(clear)
        for ns, mtype in (("devices", Marker.SPHERE), ("ellipses", Marker.LINE_STRIP), ("labels", Marker.TEXT_VIEW_FACING)):
            m = Marker(); stamp(m.header, t); m.ns = ns; m.id = 0; m.type = mtype; setpose(m.pose, 12.2, 4.3)
            if mtype == Marker.LINE_STRIP:
                m.points = [Point(x=12.2 + 0.6 * math.cos(a / 8 * 6.283), y=4.3 + 0.3 * math.sin(a / 8 * 6.283)) for a in range(9)]
            m.text = "02:00:00:00:02:01"; dev.markers.append(m)
        P["/iot_mapper/devices"].publish(dev)
        f = PoseWithCovarianceStamped(); stamp(f.header, t); setpose(f.pose.pose, x, 3.6)
        f.pose.covariance = c; P["/initialpose"].publish(f)
        for name, rx in (("/robot/status", "127.0.0.2"), ("/ap1/status", "127.0.1.1")):
            st = CsiStatus(); stamp(st.header, t); st.rx_id = rx; st.frames_published = 10 * k
            st.datagrams_received = 11 * k; st.drop_reasons = ["bad_magic"]; st.drop_counts = [k]
            st.frame_rate_hz = 10.0; st.chan = 36; st.bw = 20; st.state = "streaming"; P[name].publish(st)
        im = Image(); stamp(im.header, t); im.height, im.width, im.encoding, im.step = 24, 32, "rgb8", 96
        im.data = bytes([(i * 7 + k) % 256 for i in range(24 * 96)]); P["/robot/profile/image"].publish(im)
    k += 1
    time.sleep(0.1)
node.destroy_node(); rclpy.try_shutdown()
"""


class DevTools:
    """Headless chromium driven over the DevTools protocol (a stdlib WebSocket client; no selenium)."""

    def __init__(self, profile: Path, width: int = 1280, height: int = 800) -> None:
        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", "--no-first-run", "--no-default-browser-check",
             "--disable-extensions", "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--remote-debugging-port=0", f"--user-data-dir={profile}", f"--window-size={width},{height}",
             "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 30
        port_file = profile / "DevToolsActivePort"
        while not (port_file.is_file() and port_file.read_text().strip()):
            if time.monotonic() > deadline or self.proc.poll() is not None:
                self.close()
                pytest.fail("chromium did not open its DevTools port")
            time.sleep(0.1)
        port = int(port_file.read_text().split()[0])
        pages = json.load(urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10))
        ws_url = next(p["webSocketDebuggerUrl"] for p in pages if p["type"] == "page")
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=30)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET {ws_url.split(str(port), 1)[1]} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
                           "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                           f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        assert b" 101 " in head.split(b"\r\n")[0], head
        self.next_id = 0
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1, mobile=False)

    def _send(self, text: str) -> None:
        data, mask = text.encode(), os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else bytes([0xFE]) + struct.pack("!H", n) if n < 1 << 16
                                else bytes([0xFF]) + struct.pack("!Q", n))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def call(self, method: str, **params):
        self.next_id += 1
        self._send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            chunks = []
            while True:
                op, payload = _ws_read(self.sock)
                chunks.append(payload)
                if op in (0, 1):
                    break
            reply = json.loads(b"".join(chunks))
            if reply.get("id") == self.next_id:
                assert "error" not in reply, reply
                return reply["result"]

    def evaluate(self, expression: str):
        r = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return r["result"].get("value")

    def screenshot(self, path: Path) -> np.ndarray:
        from PIL import Image
        path.write_bytes(base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"]))
        return np.asarray(Image.open(path).convert("RGB"))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.sock.close()
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, 15)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, 9)
                self.proc.wait(5)


def _near_colour(img: np.ndarray, x: float, y: float, rgb: tuple, r: int = 3, tol: int = 60) -> bool:
    xi, yi = int(round(x)), int(round(y))
    patch = img[max(0, yi - r): yi + r + 1, max(0, xi - r): xi + r + 1].astype(int)
    return bool((np.abs(patch - np.array(rgb)).sum(axis=2) <= tol).any())


ODOM_RGB, SLAM_RGB = (230, 120, 0), (0, 90, 230)          # the page's colours (page.html, C.odom and C.slam)


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (`make chromium`, or apt-get install chromium)")
def test_page_in_headless_chromium_draws_the_map_and_updates(tmp_path, ros_processes):
    from ros_helpers import wait_for_line

    scene = tmp_path / "scene.yaml"
    scene.write_text(SCENE)
    epoch = float(int(time.time()))
    pub = ros_processes(["python", "-c", PUBLISHER, str(epoch), "40", str(ODOM_Y), str(SLAM_Y), str(SPEED)])
    wait_for_line(pub, "publishing", timeout_s=20)
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with _view_process("--scene", str(scene), "--epoch", str(epoch), "--update-hz", "5", env=env) as (view, url), \
            tempfile.TemporaryDirectory(prefix="wiros-chromium-") as profile:
        browser = DevTools(Path(profile))
        try:
            browser.call("Page.navigate", url=url)
            deadline = time.monotonic() + 25
            while time.monotonic() < deadline:
                span = browser.evaluate(                    # metres of odometry the page has drawn so far
                    "(() => { const o = window.wirosView && wirosView.layers['track:/odom'];"
                    " return o && wirosView.layers['path:/slam_node/path'] ? o.points[o.points.length - 1][0]"
                    " - o.points[0][0] : 0; })()")
                if span >= 1.5:
                    break
                time.sleep(0.3)
            else:
                pytest.fail(f"the page got no odometry and SLAM path; view state: {_get_state(url)['meta']}")
            time.sleep(0.5)                                   # one more update and a frame drawn
            probe = ("JSON.stringify({u: wirosView.updates, p: wirosView.layers['track:/odom'].pose,"
                     " t: wirosView.transform, m: document.getElementById('messages').textContent,"
                     " c: [document.getElementById('map').getBoundingClientRect().left,"
                     "     document.getElementById('map').getBoundingClientRect().top],"
                     " odom: wirosView.layers['track:/odom'].points, slam: wirosView.layers['path:/slam_node/path'].points,"
                     " routers: document.querySelectorAll('#routers tbody tr').length,"
                     " images: document.querySelectorAll('#images canvas').length})")
            first = json.loads(browser.evaluate(probe))
            img1 = browser.screenshot(tmp_path / "view_1.png")
            after_first = json.loads(browser.evaluate(probe))     # what the page may have drawn by the shot
            time.sleep(5.0)
            second = json.loads(browser.evaluate(probe))
            img2 = browser.screenshot(tmp_path / "view_2.png")
        finally:
            browser.close()
    # not blank: the map area holds walls, tracks, markers in many colours
    map_area = img2[30:, : img2.shape[1] - 440]
    assert (map_area.reshape(-1, 3) < 235).any(axis=1).mean() > 0.01
    assert len(np.unique(map_area.reshape(-1, 3) // 16, axis=0)) > 15
    # the page kept updating: more updates and messages, the robot further along
    assert second["u"] > first["u"] + 5 and int(second["m"]) > int(first["m"])
    assert second["p"][0] > first["p"][0] + 1.5
    assert second["routers"] == 2 and second["images"] == 1
    t = second["t"]
    assert t == first["t"], "the walls fix the fitted area: the transform stays put"

    left, top = second["c"]                                  # the map canvas sits below the page's header

    def screen(x, y):
        return left + t["ox"] + t["s"] * x, top + t["oy"] - t["s"] * y

    # the tracks are where they were published (their y), drawn in their colours at those screen positions
    assert all(abs(y - ODOM_Y) < 1e-6 for _, y in second["odom"]) and all(abs(y - SLAM_Y) < 1e-6 for _, y in second["slam"])
    x_start = max(second["odom"][0][0], second["slam"][0][0]) + 0.2
    for img, shot in ((img1, first), (img2, second)):
        xs = np.arange(x_start, shot["slam"][-1][0] - 0.3, 0.25)
        assert len(xs) >= 3
        for x in xs:
            assert _near_colour(img, *screen(x, SLAM_Y), SLAM_RGB), f"no SLAM path at x={x:.2f}"
            assert _near_colour(img, *screen(x, ODOM_Y), ODOM_RGB), f"no odometry at x={x:.2f}"
        assert not _near_colour(img, *screen(x_start, (ODOM_Y + SLAM_Y) / 2 + 1.0), SLAM_RGB)   # only on its line
    # what was new in the second screenshot was not in the first: the path grew on screen
    # (ahead of the path's end the SLAM pose's marker and 2-sigma ellipse reach ~0.55 m)
    grown = np.arange(after_first["slam"][-1][0] + 0.8, second["slam"][-1][0] - 0.3, 0.25)
    assert len(grown) >= 3
    assert all(_near_colour(img2, *screen(x, SLAM_Y), SLAM_RGB) for x in grown)
    assert not any(_near_colour(img1, *screen(x, SLAM_Y), SLAM_RGB) for x in grown)
