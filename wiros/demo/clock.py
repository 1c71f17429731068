"""``python -m wiros.demo.clock --registry DIR [--lag-topic T ...]``: the demo's scene clock.

Creates the scene's shared clock (``DIR/clock.bin``, :mod:`wiros.sim.simclock`) and its time origin
(``DIR/epoch.json``), paused at simulated time 0. Simulated time starts when the demo runner writes ``DIR/go``
(every process of the graph is up by then) and stops for good at ``--end-s`` or ``DIR/hold``. In between it runs at
``--rate`` unless a consumer falls behind (:class:`wiros.demo.pacing.Pacer`): the bearing nodes' and the recorder's
status (``rf_msgs/CsiStatus.lag_s`` on each ``--lag-topic``) pause it, and so do a CSI node's status in state
``configuring`` (a router command runs) and a virtual router whose emitter fell behind (``DIR/lag.<router_id>``).
Publishes ``/clock`` (rosgraph_msgs/Clock, ``epoch + t_sim``) for the nodes that run with ``use_sim_time``. Prints
``epoch <unix time>`` when ready; on SIGINT/SIGTERM writes ``DIR/pacing.json`` (pauses, paused wall seconds, worst
lag) and exits.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from wiros.sim.simclock import CLOCK_FILE, SimClock, SimClockWriter

EPOCH_GRID_S = 60.0
GO_FILE = "go"
HOLD_FILE = "hold"                   # the runner's end of the run: simulated time stops for good
PACING_FILE = "pacing.json"


def write_epoch(registry: Path, epoch_unix_s: float) -> float:
    """Write ``epoch.json`` (once, atomically); returns the epoch in effect."""
    registry.mkdir(parents=True, exist_ok=True)
    path = registry / "epoch.json"
    if path.exists():
        return float(json.loads(path.read_text())["epoch_unix_s"])
    tmp = registry / f".epoch.{os.getpid()}.tmp"
    tmp.write_text(json.dumps({"epoch_unix_s": epoch_unix_s}))
    try:
        os.link(tmp, path)               # fails if another writer won the race
    except FileExistsError:
        epoch_unix_s = float(json.loads(path.read_text())["epoch_unix_s"])
    finally:
        tmp.unlink()
    return epoch_unix_s


def read_epoch(registry: Path, timeout_s: float = 0.0) -> float | None:
    """The epoch of ``registry`` (waiting up to ``timeout_s``), or None."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return float(json.loads((registry / "epoch.json").read_text())["epoch_unix_s"])
        except (OSError, ValueError, KeyError):
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)


def open_clock(registry: Path, timeout_s: float = 0.0) -> SimClock | None:
    """The scene clock of ``registry`` (waiting up to ``timeout_s`` for it to appear), or None."""
    deadline = time.monotonic() + timeout_s
    while True:
        if (registry / CLOCK_FILE).exists():
            return SimClock(registry / CLOCK_FILE)
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.05)


def start_clock(registry: Path) -> None:
    """Let the scene clock of ``registry`` run (the demo runner calls this once the graph is up)."""
    (registry / GO_FILE).touch()


def hold_clock(registry: Path) -> None:
    """Stop the scene clock of ``registry`` for good (the end of a run: the consumers drain what was sent)."""
    (registry / HOLD_FILE).touch()


def read_pacing(registry: Path) -> dict:
    """What the clock wrote at its end (pauses, paused wall seconds, worst lag), or {}."""
    try:
        return json.loads((registry / PACING_FILE).read_text())
    except (OSError, ValueError):
        return {}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wiros.demo.clock", description=__doc__.split("\n\n")[0])
    p.add_argument("--registry", required=True, type=Path)
    p.add_argument("--rate", type=float, default=1.0, help="simulated seconds per wall second when nobody lags")
    p.add_argument("--lag-topic", action="append", default=[], help="a CsiStatus topic whose lag_s paces the clock")
    p.add_argument("--lag-high-s", type=float, default=0.5)
    p.add_argument("--lag-low-s", type=float, default=0.15)
    # /clock costs each subscribed node 2-4% of a core at 50 Hz here; the CSI nodes, whose stamps need better than
    # 50 ms, read the clock file instead
    p.add_argument("--publish-hz", type=float, default=20.0)
    p.add_argument("--end-s", type=float, default=math.inf, help="simulated time at which the clock stops for good")
    args, ros_args = p.parse_known_args(argv)

    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.executors import ExternalShutdownException
    from rclpy.qos import QoSProfile
    from rosgraph_msgs.msg import Clock as ClockMsg

    from rf_msgs.msg import CsiStatus
    from wiros.demo.pacing import Pacer
    from wiros.ros.convert import time_to_msg

    registry = args.registry
    for stale in (GO_FILE, HOLD_FILE, PACING_FILE, CLOCK_FILE):
        (registry / stale).unlink(missing_ok=True)
    # a whole minute: node timers on the simulated clock run at whole multiples of their period in ROS time, so
    # with a round epoch their phase in scene time is the same every run
    epoch = write_epoch(registry, math.floor(time.time() / EPOCH_GRID_S) * EPOCH_GRID_S)
    clock = SimClockWriter(registry / CLOCK_FILE, epoch, rate=0.0, end_s=args.end_s)
    pacer = Pacer(high_s=args.lag_high_s, low_s=args.lag_low_s)
    state = {"started": False, "running": False}

    rclpy.init(args=[sys.argv[0], *ros_args])
    node = rclpy.create_node("wiros_scene_clock")
    pub = node.create_publisher(ClockMsg, "/clock", QoSProfile(depth=10))
    steady = Clock(clock_type=ClockType.STEADY_TIME)

    def on_status(topic: str):
        def cb(m: CsiStatus) -> None:
            # per node, not per receiver key: a CSI node's key changes with its channel
            pacer.report(f"{topic}|{m.rx_id}" + ("" if m.state == "configuring" else f"|{m.chan}|{m.bw}"),
                         m.lag_s, time.monotonic(), hold=m.state == "configuring")
            if m.state != "configuring":
                pacer.report(f"{topic}|{m.rx_id}", 0.0, time.monotonic())
        return cb

    for topic in args.lag_topic:
        node.create_subscription(CsiStatus, topic, on_status(topic), 50)

    emitters: set[str] = set()

    def emitter_lags() -> None:
        # virtual routers behind the scene clock leave registry/lag.<router_id> until they caught up
        now, seen = time.monotonic(), set()
        for path in registry.glob("lag.*"):
            seen.add(path.name)
            pacer.report(f"emitter {path.name[4:]}", 0.0, now, hold=True)
        for name in emitters - seen:
            pacer.report(f"emitter {name[4:]}", 0.0, now)
        emitters.clear()
        emitters.update(seen)

    def tick() -> None:
        emitter_lags()
        if not state["started"]:
            if not (registry / GO_FILE).exists():
                return
            state["started"] = True
        run = pacer.should_run(time.monotonic()) and not (registry / HOLD_FILE).exists()
        if run != state["running"]:
            t = clock.set_rate(args.rate if run else 0.0)
            state["running"] = run
            if not run and not pacer.paused:
                node.get_logger().info(f"scene clock held at t = {t:.2f} s: the run is over")
            elif not run:
                lag, who = pacer.worst(time.monotonic())
                holders = pacer.holders(time.monotonic())
                why = (f"{holders[0]} is behind the scene clock" if holders[0].startswith("emitter ") else
                       f"{holders[0].split('|')[0]} runs a router command") if holders else \
                    f"{who.split('|')[0]} lags {lag:.2f} s"
                node.get_logger().info(f"scene paused at t = {t:.2f} s: {why} (pause {pacer.stats.pauses})")
        pub.publish(ClockMsg(clock=time_to_msg(clock.stamp_s())))

    node.create_timer(1.0 / args.publish_hz, tick, clock=steady)
    print(f"epoch {epoch:.6f}", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        st = pacer.stats
        (registry / PACING_FILE).write_text(json.dumps({
            "pauses": st.pauses, "holds": st.holds, "pause_timeouts": st.timeouts,
            "paused_wall_s": round(st.paused_wall_s, 3), "worst_lag_s": round(st.worst_lag_s, 3),
            "t_sim_end_s": round(clock.now_s(), 3)}))
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
