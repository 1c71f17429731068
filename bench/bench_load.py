"""Load bench: N virtual routers on 127.0.0.x -> N CSI nodes -> bearings, over loopback UDP and DDS.

Topologies (``--topology``): ``bearing-node`` (the CSI nodes publish ``csi``, remapped to one ``/csi``, and one
bearing node computes the bearings) or ``in-process`` (every CSI node runs with ``bearings: true`` and publishes
``bearing_estimate`` itself; no bearing node, nobody subscribes to ``csi``).

Every router (``bench/load/router_proc.py``, no SSH; configured through its control socket) hears one 4x4 AP at
``--rate`` frames/s on 36/80 MHz (16 datagrams per frame). Modes: ``live`` (each router runs the channel simulator)
or ``replay`` (each router replays a 1 s loop of simulated datagrams from memory, ``bench/load/replay.py``).

Accounting per router: datagrams sent (router-side emitter counter), datagrams received by the CSI node's socket,
kernel drops (``/proc/net/udp`` via the node's status) and the granted SO_RCVBUF, frames published (node status) and
Wifi messages received by a subscriber in this process (raw subscription, counted per ``frame_id`` = rx_id).
Bearing latency: receive time of each rf_msgs/Bearing (in-process: rf_msgs/BearingEstimate) at a subscriber here
minus its header stamp (the first datagram's kernel receive time; same host clock). In-process, per receiver: frames
delivered (= assembled by the CSI node), bearings published and drops by reason (the node's ``bearing_status``),
bearings received here, and the fraction bearings / delivered. Every ``--sample-s`` the RSS and CPU time of every child process
are sampled; slopes (least squares) of RSS and CPU% over the run are reported per process kind.

Bounded: a hard deadline, every child in its own process group, all killed in ``finally``; ports checked free.
Appends a section to bench/RESULTS.md unless ``--no-write``.

Run: .venv/bin/python bench/bench_load.py --mode replay --rate 200 --duration 60 [--topology in-process]
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import json
import os
import random
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "bench" / "RESULTS.md"
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
DATAGRAMS_PER_FRAME = 16


def scene_yaml(n: int, rate_hz: float) -> str:
    robots = []
    for i in range(n):
        x, y = 2.0 + 0.5 * (i % 5), 1.0 + 1.0 * (i // 5)
        robots.append(f'  - {{id: r{i + 1}, mac: "02:00:00:00:00:{i + 1:02x}", array: rtac86u_ula, '
                      f'rx_id: 127.0.0.{i + 2}, trajectory: {{type: static, pose: [{x}, {y}, 90]}}}}')
    return "\n".join([
        "name: load-bench",
        "walls:",
        "  - {polygon: [[0, 0], [8, 0], [8, 6], [0, 6]], reflection: -0.3}",
        "aps:",
        f'  - {{id: ap, mac: "02:00:00:00:01:01", position: [4, 4], array: square_0019, channel: 36, bw_mhz: 80, '
        f"rate_hz: {rate_hz}, ssid: load}}",
        "robots:", *robots, ""])


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def ros_env(tmp: Path) -> dict:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(random.randint(101, 200)),
               ROS_HOME=str(tmp / "ros_home"), ROS_LOG_DIR=str(tmp / "ros_log"), AMENT_PREFIX_PATH=sys.prefix,
               PYTHONUNBUFFERED="1", RCUTILS_LOGGING_USE_STDOUT="1", OPENBLAS_NUM_THREADS="1",
               OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    env.pop("ROS_LOCALHOST_ONLY", None)
    return env


class Children:
    """Child processes, each in its own session; ``kill_all`` is bounded."""

    def __init__(self) -> None:
        self.procs: list[tuple[str, subprocess.Popen]] = []

    def start(self, kind: str, argv: list[str], env: dict, log: Path) -> subprocess.Popen:
        fh = log.open("w")
        p = subprocess.Popen(argv, env=env, cwd=str(ROOT), stdout=fh, stderr=subprocess.STDOUT,
                             stdin=subprocess.DEVNULL, start_new_session=True)
        fh.close()
        self.procs.append((kind, p))
        return p

    def signal(self, kinds: set[str], sig: int, timeout_s: float) -> None:
        targets = [p for k, p in self.procs if k in kinds and p.poll() is None]
        for p in targets:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, sig)
        deadline = time.monotonic() + timeout_s
        for p in targets:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=max(0.01, deadline - time.monotonic()))

    def kill_all(self) -> None:
        self.signal({k for k, _ in self.procs}, signal.SIGINT, 5.0)
        for _, p in self.procs:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=2.0)


def proc_sample(pid: int) -> tuple[float, float] | None:
    """(CPU seconds user+system of the process, RSS MB), or None when it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        rss_pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
    except (OSError, ValueError, IndexError):
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK, rss_pages * PAGE / 1e6


def slope(t: list[float], y: list[float]) -> float:
    if len(t) < 3:
        return float("nan")
    return float(np.polyfit(np.asarray(t), np.asarray(y), 1)[0])


def cdr_frame_id(raw: bytes) -> str:
    """frame_id of a serialized message whose first field is a std_msgs/Header (CDR, 4-byte encapsulation)."""
    n = struct.unpack_from("<I", raw, 12)[0]
    return raw[16:16 + max(0, n - 1)].decode("utf-8", "replace")


class Observer:
    """rclpy node in this process: counts Wifi per rx_id (raw), bearing latency, last CSI status per rx_id; with
    ``in_process`` the CSI nodes' own bearing_estimate (raw: stamp and count per receiver) and bearing_status."""

    def __init__(self, n: int, in_process: bool = False) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile
        from rf_msgs.msg import Bearing, BearingEstimate, CsiStatus, Wifi

        from wiros.ros.convert import serialized_stamp_s, time_from_msg
        self.rclpy = rclpy
        self._stamp_s, self._raw_stamp_s = time_from_msg, serialized_stamp_s
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("load_bench_observer", context=self.ctx)
        self.exe = SingleThreadedExecutor(context=self.ctx)
        self.exe.add_node(self.node)
        self.wifi: dict[str, int] = {}
        self.latency_s: list[float] = []
        self.latency_t: list[float] = []
        self.status: dict[str, object] = {}
        self.counting = False
        q = QoSProfile(depth=100)
        self.bearing_status: dict[str, object] = {}      # per-receiver bearing status (frames in/out, drops)
        self.node_lag_s: list[float] = []                # in-process: each bearing_status's lag_s (the most a
                                                          # bearing lagged its first datagram when published, per period)
        self.estimates: dict[int, int] = {}              # in-process: bearing_estimate received per router index
        if in_process:
            for i in range(n):
                self.node.create_subscription(BearingEstimate, f"/r{i + 1}/bearing_estimate",
                                              lambda raw, i=i: self._on_estimate(i, raw), q, raw=True)
                self.node.create_subscription(CsiStatus, f"/r{i + 1}/bearing_status", self._on_bearing_status, 10)
        else:
            self.node.create_subscription(Wifi, "/csi", self._on_wifi, q, raw=True)
            self.node.create_subscription(Bearing, "/bearing", self._on_bearing, q)
            self.node.create_subscription(CsiStatus, "/status", self._on_bearing_status, 50)
        for i in range(n):
            self.node.create_subscription(CsiStatus, f"/r{i + 1}/status", self._on_status, 10)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.exe.spin_once(timeout_sec=0.1)

    def _on_wifi(self, raw: bytes) -> None:
        if self.counting:
            rx = cdr_frame_id(raw)
            self.wifi[rx] = self.wifi.get(rx, 0) + 1

    def _on_bearing(self, msg) -> None:
        now = time.time()
        if self.counting:
            self.latency_s.append(now - self._stamp_s(msg.header.stamp))
            self.latency_t.append(now)

    def _on_estimate(self, i: int, raw: bytes) -> None:
        now = time.time()
        if self.counting:
            self.latency_s.append(now - self._raw_stamp_s(raw))
            self.latency_t.append(now)
            self.estimates[i] = self.estimates.get(i, 0) + 1

    def status_time_s(self, msg) -> float:
        """The header stamp of a status message, s."""
        return self._stamp_s(msg.header.stamp)

    def _on_status(self, msg) -> None:
        self.status[msg.rx_id] = msg

    def _on_bearing_status(self, msg) -> None:
        self.bearing_status[msg.rx_id] = msg
        if self.counting and msg.frames_published:
            self.node_lag_s.append(float(msg.lag_s))

    def close(self) -> None:
        self._stop.set()
        self.thread.join(2.0)
        self.exe.remove_node(self.node)
        self.node.destroy_node()
        self.exe.shutdown()
        self.rclpy.try_shutdown(context=self.ctx)


def run(args: argparse.Namespace) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="wiros-load-"))
    env = ros_env(tmp)
    os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_DOMAIN_ID", "ROS_HOME",
                                           "ROS_LOG_DIR", "AMENT_PREFIX_PATH")})
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
    scene = tmp / "scene.yaml"
    scene.write_text(scene_yaml(args.routers, args.rate))
    kids = Children()
    hard_deadline = time.monotonic() + args.duration + 240
    ports = [free_udp_port() for _ in range(args.routers)]
    addrs = [f"127.0.0.{i + 2}" for i in range(args.routers)]
    in_process = args.topology == "in-process"
    result: dict = {"mode": args.mode, "topology": args.topology, "routers": args.routers, "rate_hz": args.rate,
                    "duration_s": args.duration, "algorithm": args.algorithm}
    if in_process:
        result["batch_s"] = args.batch_s
    obs = None
    try:
        from wiros.csi.router_commands import configure_command
        from wiros.sim.control import ControlClient
        source = "bench.load.replay:make_source" if args.mode == "replay" else "simulator"
        routers = []
        for i, (addr, port) in enumerate(zip(addrs, ports)):
            sd = tmp / f"router{i + 1}"
            sd.mkdir()
            p = kids.start("router", [sys.executable, "-m", "bench.load.router_proc", "--id", f"r{i + 1}",
                                      "--address", addr, "--udp-dest", f"127.0.0.1:{port}", "--scene", str(scene),
                                      "--state-dir", str(sd), "--registry", str(tmp / "registry"),
                                      "--source", source], env, tmp / f"router{i + 1}.log")
            routers.append((p, sd))
        for i, (p, sd) in enumerate(routers):
            while not (sd / "sent.json").exists():
                if p.poll() is not None or time.monotonic() > hard_deadline:
                    raise RuntimeError(f"router {i + 1} did not start: {(tmp / f'router{i + 1}.log').read_text()}")
                time.sleep(0.2)
        obs = Observer(args.routers, in_process=in_process)
        nodes = []
        for i, (addr, port) in enumerate(zip(addrs, ports)):
            params = tmp / f"csi{i + 1}.yaml"
            values: dict = dict(configure_router=False, router_address=addr, udp_bind_address="127.0.0.1",
                                udp_port=port, udp_rcvbuf_bytes=args.rcvbuf, channel=36, bw=80, status_period_s=1.0)
            if in_process:
                values.update({"bearings": True, "bearings_batch_s": args.batch_s, "bearing.algorithm": args.algorithm,
                               "bearing.window": 1})
            params.write_text(json.dumps({"/**": {"ros__parameters": values}}))
            remap = [] if in_process else ["-r", "csi:=/csi"]
            nodes.append(kids.start("csi_node", [sys.executable, "-m", "wiros.ros.csi_node", "--ros-args", "-r",
                                                 f"__ns:=/r{i + 1}", *remap, "--params-file", str(params)],
                                    env, tmp / f"csi{i + 1}.log"))
        if not in_process:
            kids.start("bearing_node", [sys.executable, "-m", "wiros.ros.bearing_node", "--ros-args", "-r",
                                        "csi:=/csi", "-r", "bearing:=/bearing", "-p", "publish_profile:=false",
                                        "-p", "publish_channel:=false", "-p", "publish_marker:=false",
                                        "-p", f"algorithm:={args.algorithm}", "-p", "window:=1",
                                        "-p", "queue_depth:=100"], env, tmp / "bearing.log")
        # wait for every CSI node's status before starting the routers' streams
        while len(obs.status) < args.routers:
            if time.monotonic() > hard_deadline - args.duration - 60:
                raise RuntimeError(f"only {len(obs.status)} CSI nodes reported status")
            time.sleep(0.5)
        time.sleep(3.0)   # let the bearing node (in-process: this observer) subscribe
        granted = []
        for i in range(args.routers):
            log = (tmp / f"csi{i + 1}.log").read_text()
            granted += [int(w) for w in log.split("receive buffer ")[1].split()[:1]] if "receive buffer " in log \
                else []
        result["rcvbuf_granted_bytes"] = sorted(set(granted))
        sent0 = [json.loads((sd / "sent.json").read_text())["sent"] for _, sd in routers]
        obs.counting = True
        for i, (p, sd) in enumerate(routers):
            with ControlClient(str(sd / "control.sock")) as ctl:
                res = ctl.exec(command=configure_command(36, 80))
                if res["rc"] != 0:
                    raise RuntimeError(f"router {i + 1} configure failed: {res}")
        t_start = time.time()
        samples: dict[int, list[tuple[float, float, float]]] = {p.pid: [] for _, p in kids.procs}
        samples[os.getpid()] = []
        kinds = {p.pid: k for k, p in kids.procs}
        kinds[os.getpid()] = "observer"
        while time.time() - t_start < args.duration and time.monotonic() < hard_deadline:
            now = time.time() - t_start
            for pid in samples:
                s = proc_sample(pid)
                if s is not None:
                    samples[pid].append((now, *s))
            time.sleep(args.sample_s)
        for p, _ in routers:                 # stop the senders; final counters written on exit
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p, _ in routers:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(timeout=10)
        elapsed = time.time() - t_start
        t_stop = time.time()
        time.sleep(3.0)                       # drain sockets, DDS and a fresh status from every node

        def drained() -> bool:
            if not all(obs.status_time_s(st) > t_stop + 1 for st in obs.status.values()):
                return False
            if not in_process:
                return True
            # every assembled frame went through the bearing stage (its backlog may outlast the stream)
            bsts = [obs.bearing_status.get(a) for a in addrs]
            return all(b is not None and obs.status_time_s(b) > t_stop + 1 and obs.status.get(a) is not None
                       and b.datagrams_received == obs.status[a].frames_published for a, b in zip(addrs, bsts))
        while time.time() - t_stop < (60 if in_process else 15) and not drained():
            time.sleep(0.5)
        result["drain_s"] = round(time.time() - t_stop, 1)
        obs.counting = False
        per = []
        for i, (p, sd) in enumerate(routers):
            sent = json.loads((sd / "sent.json").read_text())["sent"] - sent0[i]
            st = obs.status.get(addrs[i])
            drops = dict(zip(st.drop_reasons, st.drop_counts)) if st is not None else {}
            kdrop = int(drops.pop("kernel_buffer_full", 0))
            per.append(dict(rx=addrs[i], sent=sent, received=int(st.datagrams_received) if st else 0,
                            kernel_drops=kdrop, other_drops=drops,
                            published=int(st.frames_published) if st else 0,
                            subscribed=obs.wifi.get(addrs[i], 0)))
            bst = obs.bearing_status.get(addrs[i])
            if bst is not None and in_process:   # the CSI node's own stage: frames in = bearings + drops
                bdrops = dict(zip(bst.drop_reasons, map(int, bst.drop_counts)))
                delivered = per[-1]["published"]
                per[-1].update(delivered_frames=delivered, stage_in=int(bst.datagrams_received),
                               bearings=int(bst.frames_published), bearing_drops=bdrops,
                               bearings_received=obs.estimates.get(i, 0),
                               fraction=round(int(bst.frames_published) / max(1, delivered), 4))
            elif bst is not None:   # cumulative since the node started (it saw no frames before the streams began)
                per[-1].update(bearing_node_in=int(bst.datagrams_received), bearing_node_out=int(bst.frames_published),
                               bearing_node_drops=dict(zip(bst.drop_reasons, map(int, bst.drop_counts))))
        result["elapsed_s"] = round(elapsed, 1)
        result["per_router"] = per
        if in_process:
            fractions = [p.get("fraction", 0.0) for p in per]
            result["fraction_min"] = min(fractions) if fractions else 0.0
            result["bearings_published"] = sum(p.get("bearings", 0) for p in per)
        lat = np.asarray(obs.latency_s)
        result["bearings"] = int(lat.size)
        if lat.size:
            result["latency_ms"] = {q: round(float(np.percentile(lat, int(q[1:]))) * 1e3, 1)
                                    for q in ("p50", "p90", "p99")}
            result["latency_ms"]["max"] = round(float(lat.max()) * 1e3, 1)
        node_lag = np.asarray(obs.node_lag_s)
        if node_lag.size:       # per status period and node: an upper bound of the stage's own latency
            result["node_lag_ms"] = {q: round(float(np.percentile(node_lag, int(q[1:]))) * 1e3, 1)
                                     for q in ("p50", "p90", "p99")}
            result["node_lag_ms"]["max"] = round(float(node_lag.max()) * 1e3, 1)
        agg: dict[str, dict] = {}
        for pid, rows in samples.items():
            if len(rows) < 3:
                continue
            warm = min(10.0, args.duration / 4)          # slopes after the warm-up (imports, DDS discovery)
            rows = [r for r in rows if r[0] >= warm] or rows
            t = [r[0] for r in rows]
            cpu = [r[1] for r in rows]
            rss = [r[2] for r in rows]
            k = kinds[pid]
            a = agg.setdefault(k, dict(n=0, cpu_s=0.0, rss_mb=0.0, rss_slope_mb_per_min=[], cpu_pct_slope_per_min=[]))
            a["n"] += 1
            a["cpu_s"] += cpu[-1] - cpu[0]
            a["rss_mb"] += rss[-1]
            a["rss_first_mb"] = a.get("rss_first_mb", 0.0) + rss[0]
            a["rss_slope_mb_per_min"].append(slope(t, rss) * 60)
            half = [j for j, tj in enumerate(t) if tj >= (t[0] + t[-1]) / 2]   # growth that is not warm-up
            if len(half) >= 3:
                a.setdefault("rss_slope_2nd_half", []).append(slope([t[j] for j in half], [rss[j] for j in half]) * 60)
            series = a.setdefault("rss_series_mb", {})
            for tj, rj in zip(t, rss):
                series[round(tj)] = series.get(round(tj), 0.0) + rj
            tm = [(t[j] + t[j + 1]) / 2 for j in range(len(t) - 1)]
            pct = [100 * (cpu[j + 1] - cpu[j]) / max(1e-6, t[j + 1] - t[j]) for j in range(len(t) - 1)]
            a["cpu_pct_slope_per_min"].append(slope(tm, pct) * 60)
            a["span_s"] = t[-1] - t[0]
        for k, a in agg.items():
            a["cpu_pct_of_one_core"] = round(100 * a.pop("cpu_s") / max(1e-6, a["span_s"]), 1)
            a["rss_mb"] = round(a["rss_mb"], 1)
            a["rss_first_mb"] = round(a["rss_first_mb"], 1)
            a["rss_slope_mb_per_min"] = round(float(np.max(np.abs(a["rss_slope_mb_per_min"]))), 3)
            if "rss_slope_2nd_half" in a:
                a["rss_slope_2nd_half_mb_per_min"] = round(float(np.max(np.abs(a.pop("rss_slope_2nd_half")))), 3)
            a["rss_series_mb"] = [[tj, round(v, 1)] for tj, v in sorted(a["rss_series_mb"].items())]
            a["cpu_pct_slope_per_min"] = round(float(np.nanmax(np.abs(a["cpu_pct_slope_per_min"]))), 2)
            a.pop("span_s")
        result["processes"] = agg
        with contextlib.suppress(OSError):
            result["loadavg"] = Path("/proc/loadavg").read_text().split()[:3]
    finally:
        if obs is not None:
            obs.close()
        kids.kill_all()
        busy = []
        for port in ports:
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    busy.append(port)
        result["ports_still_bound"] = busy
        result["children_alive"] = sum(1 for _, p in kids.procs if p.poll() is None)
        result["logs"] = str(tmp)
    return result


def summary_rows(r: dict) -> list[str]:
    per = r.get("per_router", [])
    tot = {k: sum(p[k] for p in per) for k in ("sent", "received", "kernel_drops", "published", "subscribed")}
    other = sum(sum(p["other_drops"].values()) for p in per)
    expect_frames = tot["sent"] / DATAGRAMS_PER_FRAME
    lat = r.get("latency_ms", {})
    return [f"| {r['mode']} | {r['routers']} x {r['rate_hz']:g} | {r.get('elapsed_s', 0):.0f} | {tot['sent']} | "
            f"{tot['received']} | {tot['kernel_drops']} | {other} | {expect_frames:.0f} | {tot['published']} | "
            f"{tot['subscribed']} | {r.get('bearings', 0)} | {lat.get('p50', '-')} / {lat.get('p99', '-')} |"]


def per_receiver_rows(r: dict) -> list[str]:
    """Markdown rows of an in-process run: per receiver, frames delivered (assembled), bearings published, drops by
    reason, the fraction bearings / delivered and the bearings this process received."""
    rows = ["| receiver | delivered frames | bearings | drops | fraction | received here |", "|---|---|---|---|---|---|"]
    for p in r.get("per_router", []):
        drops = ", ".join(f"{k} {v}" for k, v in sorted(p.get("bearing_drops", {}).items())) or "0"
        rows.append(f"| {p['rx']} | {p.get('delivered_frames', 0)} | {p.get('bearings', 0)} | {drops} | "
                    f"{100 * p.get('fraction', 0.0):.2f} % | {p.get('bearings_received', 0)} |")
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=("live", "replay"), default="replay")
    ap.add_argument("--routers", type=int, default=10)
    ap.add_argument("--rate", type=float, default=200.0, help="frames/s per router")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--sample-s", type=float, default=3.0)
    ap.add_argument("--rcvbuf", type=int, default=8 * 1024 * 1024, help="requested SO_RCVBUF per CSI node")
    ap.add_argument("--algorithm", default="full_svd")
    ap.add_argument("--topology", choices=("bearing-node", "in-process"), default="bearing-node",
                    help="bearing-node: CSI nodes -> /csi -> one bearing node; in-process: CSI nodes with "
                         "bearings: true, no bearing node")
    ap.add_argument("--batch-s", type=float, default=0.1, help="in-process: the CSI nodes' bearings_batch_s")
    ap.add_argument("--json", help="also write the raw result here")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    if not 1 <= args.routers <= 50 or not 0 < args.duration <= 600:
        ap.error("routers in 1..50, duration in (0, 600]")
    r = run(args)
    text = json.dumps(r, indent=1)
    print(text)
    if args.topology == "in-process":
        print("\n".join(per_receiver_rows(r)))
    if args.json:
        Path(args.json).write_text(text)
    if not args.no_write:
        with RESULTS.open("a") as f:
            brief = dict(r, processes={k: {n: v for n, v in a.items() if n != "rss_series_mb"}
                                       for k, a in r.get("processes", {}).items()})
            f.write(f"\n<!-- load bench raw ({datetime.date.today()}): {json.dumps(brief)} -->\n")
    return 0 if not r["ports_still_bound"] and not r["children_alive"] else 1


if __name__ == "__main__":
    sys.exit(main())
