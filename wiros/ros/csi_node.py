"""ROS 2 CSI node (``csi_node``, node name ``wiros_csi_node``): a thin adapter around the ROS-free core.

- :class:`~wiros.csi.receiver.CsiReceiver` reads the router's UDP datagrams on its own thread and the node publishes
  every frame as ``csi`` (rf_msgs/Wifi) and ``rssi`` (rf_msgs/Rssi) while anyone subscribes to them (nothing is
  built or published for a topic without subscribers; a subscriber that appears gets the next frames). Reception
  never waits for SSH.
- ``bearings: true``: the frames also go through an in-process bearing stage (:mod:`wiros.ros.csi_bearings`,
  parameters ``bearing.*`` as in ``bearing_node``) that publishes ``bearing_estimate`` (and ``bearing``) beside
  ``csi``, with per-receiver counters on ``bearing_status``: no separate bearing node, no Wifi message in between.
  Frames are estimated in batches of up to ``bearings_batch_s`` (the receive loop then drains the socket once per
  batch instead of once per datagram burst: fewer, larger decodes and estimates; csi waits as long).
- :class:`~wiros.csi.router_worker.RouterWorker` runs all SSH operations (configure, beacon, scan, switch) on a background
  thread with retries; while the router is unreachable the node keeps publishing what it receives.
- ``status`` (rf_msgs/CsiStatus) once per ``status_period_s``; ``aps`` (rf_msgs/AccessPoints) after each scan;
  ``channel_switch`` (rf_msgs/ChannelSwitch) with the measured downtime of each channel change.
- Service ``configure_csi`` (rf_msgs/ConfigureCSI) changes channel, bandwidth and MAC filter at run time.

Every parameter is documented in ``wiros/config/csi_node.yaml``. Invalid parameters at start-up: a clear log line
and exit status 2. The SSH password is read from ``ssh_password_file`` or ``$WIROS_SSH_PASSWORD`` (taken out of the
process environment, ``/proc/<pid>/environ`` included, at start-up; the ``ssh_password`` parameter works but is
visible to anyone on the ROS graph until the node removes it after start-up).

The node only adapts: parameters and their validation are :mod:`wiros.csi.node_config`, the router side is
:class:`~wiros.csi.capture_control.CaptureControl`, messages are built by :mod:`wiros.ros.convert`.
"""

from __future__ import annotations

import os
import sys
import threading
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rf_msgs.msg import AccessPoints, ChannelSwitch, CsiStatus, Rssi, Wifi
from rf_msgs.srv import ConfigureCSI

from wiros.bearing.blas import limit_blas_threads
from wiros.bearing.heap import retain_freed_memory
from wiros.csi.capture_control import Capture, CaptureControl
from wiros.csi.frames import Frame
from wiros.csi.node_config import PARAMETERS as CSI_PARAMETERS
from wiros.csi.node_config import NODE_NAME, PASSWORD_ENV, RUNTIME_PARAMETERS, CsiNodeConfig, validate_config
from wiros.csi.receiver import CsiReceiver, ReceiverStats
from wiros.csi.scanner import AccessPoint
from wiros.csi.source import UdpSource
from wiros.csi.switching import SwitchRecord
from wiros.errors import ParameterError
from wiros.resources import config_path
from wiros.ros import csi_bearings
from wiros.ros.bearing_params import BearingNodeConfig
from wiros.ros.csi_bearings import InProcessBearings, validate_stage_config
from wiros.ros.convert import (access_points_msg, channel_switch_msg, clock_now_s, frame_to_wifi_msg,
                               receiver_status_msg, rssi_msg)
from wiros.ros.runtime import run_node
from wiros.secret_env import take_env_secret
from wiros.sim.simclock import SimClock

# the receiver's parameter table and its validation are ROS-free (wiros.csi.node_config), re-exported for the node's
# users; PARAMETERS is every parameter the node declares: those and the in-process bearings' bearing.* ones
PARAMETERS: dict[str, tuple[Any, str]] = {**CSI_PARAMETERS, **csi_bearings.PARAMETERS}
__all__ = ["NODE_NAME", "PARAMETERS", "PASSWORD_ENV", "RUNTIME_PARAMETERS", "CsiNode", "CsiNodeConfig", "main",
           "validate_config"]


class CsiNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for name, (default, doc) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=doc))
        values = {name: self.get_parameter(name).value for name in PARAMETERS}
        env = dict(os.environ)
        secret = take_env_secret(PASSWORD_ENV)   # also scrubbed from /proc/<pid>/environ (`ps e`)
        if secret is not None:
            env[PASSWORD_ENV] = secret
        self.cfg, bearing_cfg = _validate(values, env, self.get_fully_qualified_name())
        self.undeclare_parameter("ssh_password")   # keep a password given as a parameter off the ROS graph
        c = self.cfg
        capture = Capture.initial(c)
        self._stop = threading.Event()
        self._status_lock = threading.Lock()

        # every stamp and timed decision (frames, scans, switches, the watchdog) on one clock: the node clock (wall
        # time on a robot, /clock under use_sim_time), or a simulator's scene clock file, which also maps each
        # datagram's kernel receive time exactly (no /clock quantisation)
        self._scene_clock = SimClock(c.scene_clock_file) if c.scene_clock_file else None
        stamp = self._scene_clock.stamp_s if self._scene_clock is not None else \
            ((lambda _wall: self._now_s()) if self._sim_time() else None)
        source = UdpSource(c.udp_bind_address, c.udp_port, [c.router_ip], rcvbuf_bytes=c.udp_rcvbuf_bytes,
                           frame_timeout_s=c.frame_timeout_s, rx_id=c.rx_id, expected_chains=c.expected_chains,
                           stamp=stamp)
        self.receiver = CsiReceiver(source, capture.mac_filter)
        self.receiver.set_expected_channel(c.channel, c.bw)
        host, port = source.address
        self.get_logger().info(f"listening on UDP {host}:{port} for {c.router_ip}; receive buffer "
                               f"{source.rcvbuf_bytes} B granted")
        self.control = CaptureControl(c, self.receiver, capture, now_s=self._now_s, log=self.get_logger(),
                                      stop=self._stop, on_aps=self._publish_aps, on_busy=self._send_status)

        self.pub_csi = self.create_publisher(Wifi, "csi", c.publish_depth)
        self.pub_rssi = self.create_publisher(Rssi, "rssi", 10)
        self.pub_status = self.create_publisher(CsiStatus, "status", 10)
        self.pub_aps = self.create_publisher(AccessPoints, "aps", 3)
        self.pub_switch = self.create_publisher(ChannelSwitch, "channel_switch", 10)
        self.bearings: InProcessBearings | None = None
        if bearing_cfg is not None:
            limit_blas_threads(1)     # as bearing_node: small products, threads only contend on a loaded machine
            retain_freed_memory()     # batched temporaries reuse the heap instead of page-faulting (wiros.bearing.heap)
            self.bearings = InProcessBearings(self, bearing_cfg, now_s=self._now_s, log=self.get_logger(),
                                              batch_s=c.bearings_batch_s)
        self._service_group = MutuallyExclusiveCallbackGroup()
        self.create_service(ConfigureCSI, "configure_csi", self._on_configure, callback_group=self._service_group)
        # steady: the status (and its watchdog) keeps running while a simulated clock is paused
        self.create_timer(c.status_period_s, self._publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.control.start()
        if c.configure_router and c.scan_period_s > 0:
            # scans at whole multiples of scan_period_s on the node clock (not a timer's arbitrary phase):
            # on a simulated clock the same scene times every run; a jump of the clock (the first /clock
            # message) reschedules without scanning
            self.create_timer(min(0.05, c.scan_period_s / 10), self.control.scan_tick,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

        self._rx_thread = threading.Thread(target=self._rx_loop, name="csi-rx", daemon=True)
        self._rx_thread.start()

    # --- reception ---------------------------------------------------------------------------------------------
    def _rx_loop(self) -> None:
        while not self._stop.is_set():
            wait_s = self.bearings.wait_s() if self.bearings is not None else None
            if wait_s:     # frames wait for their bearing batch: let datagrams pile up, then drain them at once
                self._stop.wait(wait_s)
            try:
                frames = self.receiver.poll(0.1 if wait_s is None else 0.0)
            except Exception as exc:  # noqa: BLE001 - the socket failing must not kill the node silently
                self.get_logger().error(f"UDP reception failed: {exc}")
                self._stop.wait(1.0)
                continue
            self._publish_frames(frames)
            if self.bearings is not None:
                self.bearings.add(frames)
                if self.bearings.wait_s() == 0.0:
                    self.bearings.flush()
        if self.bearings is not None:
            self.bearings.flush()            # what still waited: estimated and counted

    def _publish_frames(self, frames: list[Frame]) -> None:
        """``csi``, ``rssi`` and channel-switch bookkeeping of the frames one poll returned."""
        if not frames:
            return
        # rclpy converts (and the 65 KB Wifi message is built) even when nobody listens: skip unheard topics
        want_csi = self.pub_csi.get_subscription_count() > 0
        want_rssi = self.pub_rssi.get_subscription_count() > 0
        for f in frames:
            try:
                if want_csi:
                    self.pub_csi.publish(frame_to_wifi_msg(f))
                if want_rssi:
                    self.pub_rssi.publish(rssi_msg(f, self.cfg.rx_id))
            except Exception as exc:  # noqa: BLE001 - e.g. publishing during shutdown
                if self._stop.is_set():
                    return
                self.get_logger().warning(f"publish failed: {exc}")
            rec = self.control.observe_frame(f)
            if rec is not None:
                self._publish_switch(rec)

    # --- publishing what capture control reports ---------------------------------------------------------------
    def _publish_aps(self, aps: list[AccessPoint], t_s: float) -> None:
        self.pub_aps.publish(access_points_msg(aps, t_s, self.cfg.rx_id))

    def _publish_switch(self, rec: SwitchRecord) -> None:
        t_s = rec.t_first_new if rec.t_first_new is not None else self._now_s()
        m = channel_switch_msg(rec, t_s, self.cfg.rx_id)
        self.pub_switch.publish(m)
        self.get_logger().info(f"channel switch {m.from_channel} -> {m.to_channel} ({rec.reason}): downtime "
                               + (f"{rec.downtime_s * 1000:.0f} ms" if rec.downtime_s is not None else "unknown"))

    # --- service and parameters --------------------------------------------------------------------------------
    def _on_configure(self, request: ConfigureCSI.Request, response: ConfigureCSI.Response):
        response.success, response.result = self.control.configure(request.chan, request.bw, request.mac_filter)
        return response

    def _on_set_parameters(self, params) -> SetParametersResult:
        ok, reason = self.control.set_parameters({p.name: p.value for p in params})
        return SetParametersResult(successful=ok, reason=reason)

    # --- status ------------------------------------------------------------------------------------------------
    def _publish_status(self) -> None:
        s = self._send_status()
        self.control.watchdog(s.last_frame_t)
        if self.bearings is not None:
            self.bearings.publish_status(self.control.capture.channel)

    def _send_status(self) -> ReceiverStats:
        with self._status_lock:        # the timer and the router worker (busy changes) both publish
            rec = self.control.expire_switch()
            if rec is not None:
                self._publish_switch(rec)
            s = self.receiver.stats(self._now_s())
            cap = self.control.capture
            self.pub_status.publish(receiver_status_msg(
                s, t_s=self._now_s(), rx_id=self.cfg.rx_id, control_channel=cap.channel, bw_mhz=cap.bw,
                state=self.control.status_state(s), message=self.control.router_message))
            return s

    def _now_s(self) -> float:
        """The node's time base, s: the scene clock when given, else the node clock (simulated under use_sim_time)."""
        if self._scene_clock is not None:
            return self._scene_clock.stamp_s()
        return clock_now_s(self.get_clock())

    def _sim_time(self) -> bool:
        return bool(self.get_parameter("use_sim_time").value)

    def shutdown(self) -> None:
        """Stop reception and router control; stop a running beacon (best effort, bounded)."""
        self._stop.set()
        self._rx_thread.join(2.0)
        self.control.shutdown()
        self.receiver.close()


def _validate(values: dict, env: dict, node_name: str) -> tuple[CsiNodeConfig, BearingNodeConfig | None]:
    """The receiver's configuration and, with ``bearings``, the in-process bearings' one; one
    :class:`ParameterError` naming the problems of both."""
    problems: list[str] = []
    cfg = bearing_cfg = None
    try:
        cfg = validate_config({n: values[n] for n in CSI_PARAMETERS}, env=env, node_name=node_name)
    except ParameterError as exc:
        problems.append(str(exc))
    if values.get("bearings"):
        try:
            bearing_cfg = validate_stage_config(values)
        except ParameterError as exc:
            problems.append(str(exc))
    if problems or cfg is None:
        raise ParameterError("; ".join(problems))
    return cfg, bearing_cfg


def main(args: list[str] | None = None) -> int:
    """Entry point of ``csi_node``; returns the exit status (2 for invalid parameters)."""
    return run_node(CsiNode, NODE_NAME, args, threads=3, doc=__doc__, config=config_path("csi_node.yaml"))


if __name__ == "__main__":
    sys.exit(main())
