"""ROS 2 CSI node (``csi_node``, node name ``wiros_csi_node``): a thin adapter around the ROS-free core.

- :class:`~wiros.csi.receiver.CsiReceiver` reads the router's UDP datagrams on its own thread and the node publishes
  every frame as ``csi`` (rf_msgs/Wifi) and ``rssi`` (rf_msgs/Rssi). Reception never waits for SSH.
- :class:`~wiros.csi.router.RouterWorker` runs all SSH operations (configure, beacon, scan, switch) on a background
  thread with retries; while the router is unreachable the node keeps publishing what it receives.
- ``status`` (rf_msgs/CsiStatus) once per ``status_period_s``; ``aps`` (rf_msgs/AccessPoints) after each scan;
  ``channel_switch`` (rf_msgs/ChannelSwitch) with the measured downtime of each channel change.
- Service ``configure_csi`` (rf_msgs/ConfigureCSI) changes channel, bandwidth and MAC filter at run time.

Every parameter is documented in ``wiros/config/csi_node.yaml``. Invalid parameters at start-up: a clear log line
and exit status 2. The SSH password is read from ``ssh_password_file`` or ``$WIROS_SSH_PASSWORD`` (taken out of the
process environment, ``/proc/<pid>/environ`` included, at start-up; the ``ssh_password`` parameter works but is
visible to anyone on the ROS graph until the node removes it after start-up).
"""

from __future__ import annotations

import math
import os
import socket
import sys
import threading
import time
import zlib
from concurrent.futures import Future
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rf_msgs.msg import AccessPoints, ChannelSwitch, CsiStatus, Rssi, Station, Wifi
from rf_msgs.srv import ConfigureCSI

from wiros.csi.channels import centre_channel, validate_channel
from wiros.csi.errors import RouterError
from wiros.csi.macfilter import MacFilter, parse_mac
from wiros.csi.nexmon import mac_to_bytes
from wiros.csi.receiver import CsiReceiver
from wiros.csi.router import RetryPolicy, RouterClient, RouterWorker, csi_params
from wiros.csi.source import UdpSource, resolve_ipv4
from wiros.csi.switching import ChannelSwitchPolicy, DowntimeMeter, SwitchConfig, SwitchRecord
from wiros.errors import ParameterError
from wiros.params import coerce_types
from wiros.resources import config_path
from wiros.ros.runtime import run_node
from wiros.secret_env import take_env_secret
from wiros.sim.simclock import SimClock

NODE_NAME = "wiros_csi_node"
PASSWORD_ENV = "WIROS_SSH_PASSWORD"

# name -> (default, description). The defaults fix each parameter's type.
PARAMETERS: dict[str, tuple[Any, str]] = {
    "router_host": ("", "router address or host name for SSH (required when configure_router is true)"),
    "ssh_port": (22, "router SSH port"),
    "ssh_user": ("admin", "router SSH user"),
    "ssh_key_file": ("", "private key file for SSH (preferred over a password)"),
    "ssh_password": ("", "SSH password (discouraged: visible on the ROS graph; use ssh_password_file)"),
    "ssh_password_file": ("", "file holding the SSH password (first line)"),
    "known_hosts_file": ("~/.ssh/known_hosts", "known_hosts file used to verify the router's host key"),
    "trust_new_host_key": (False, "accept and record the key of a router not yet in known_hosts"),
    "configure_router": (True, "configure the router over SSH (false: only receive)"),
    "channel": (157, "control channel to capture on"),
    "bw": (80, "bandwidth, MHz (20, 40, 80)"),
    "mac_filter": ("", "transmitter filter: '', full MAC, 'aa:bb:*:*:*:*' or a prefix 'aa:bb:cc'"),
    "core_mask": (15, "receive chains to report (bit mask 1..15)"),
    "nss_mask": (15, "spatial streams to report (bit mask 1..15)"),
    "beacon_period_ms": (0, "transmitter mode: inject a beacon every N ms (0 = off)"),
    "beacon_nss": (4, "spatial streams of the injected beacon (1..4; 1..3 on 2.4 GHz)"),
    "beacon_mac": ("", "addr2 of the injected beacon ('' = 11:11:11 + 3 bytes derived from host and node name)"),
    "scan_period_s": (0.0, "scan for access points every N s (0 = off; each scan interrupts CSI for scan_settle_s)"),
    "scan_settle_s": (3, "seconds between 'wl scan' and 'wl scanresults'"),
    "auto_switch": (False, "follow the strongest access point (needs scan_period_s > 0)"),
    "switch_margin_db": (6.0, "hysteresis: a new AP must be this much stronger than the current one, dB"),
    "switch_min_dwell_s": (5.0, "hysteresis: minimum time on one AP before switching away, s"),
    "switch_stale_after_s": (30.0, "an AP not heard for this long is considered gone, s"),
    "switch_lock_mac": (True, "after a switch, filter CSI to the target AP's MAC"),
    "switch_bw": (0, "bandwidth after a switch, MHz (0 = the AP's bandwidth)"),
    "udp_bind_address": ("0.0.0.0", "local address of the CSI UDP socket"),
    "udp_port": (5500, "local port of the CSI UDP socket"),
    "udp_rcvbuf_bytes": (4 * 1024 * 1024, "requested socket receive buffer, bytes"),
    "router_address": ("", "only datagrams from this address are accepted ('' = router_host)"),
    "frame_timeout_s": (0.05, "emit an incomplete frame after this long, s"),
    "rx_id": ("", "receiver id put in every message ('' = router address)"),
    "ssh_connect_timeout_s": (5.0, "SSH connect/handshake timeout, s"),
    "ssh_command_timeout_s": (30.0, "timeout of one router command, s"),
    "retry_attempts": (5, "attempts per router operation (transient errors only)"),
    "retry_base_delay_s": (0.5, "first retry delay, doubled per attempt, s"),
    "retry_max_delay_s": (10.0, "cap of the retry delay, s"),
    "status_period_s": (1.0, "period of the status topic, s"),
    "scene_clock_file": ("", "a simulator's shared scene clock (wiros.sim.simclock file, the demo's): frame stamps "
                             "and timed decisions on it instead of the node clock ('' = node clock)"),
    "publish_depth": (10, "history depth of the csi publisher (reliable: how far a subscriber may fall behind)"),
    "reconfigure_after_s": (10.0, "re-apply the router configuration after this long without frames, s (0 = off;"
                                  " recovers from a router reboot)"),
    "service_timeout_s": (60.0, "how long configure_csi waits for the router, s"),
}
RUNTIME_PARAMETERS = ("channel", "bw", "mac_filter")


@dataclass(frozen=True)
class CsiNodeConfig:
    """Validated node parameters (see :data:`PARAMETERS`)."""

    values: dict
    password: str | None
    router_ip: str
    rx_id: str
    beacon_mac: str
    expected_chains: tuple[tuple[int, int], ...]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.values[name]
        except KeyError:
            raise AttributeError(name) from None


def _default_beacon_mac(node_name: str) -> str:
    h = zlib.crc32(f"{socket.gethostname()}/{node_name}".encode()) & 0xFFFFFF
    return "11:11:11:" + ":".join(f"{(h >> s) & 0xFF:02x}" for s in (16, 8, 0))


def validate_config(values: dict, env: dict | None = None, node_name: str = NODE_NAME) -> CsiNodeConfig:
    """Check every parameter; raises :class:`ParameterError` listing all problems at once."""
    env = os.environ if env is None else env
    v = dict(values)
    problems: list[str] = []

    def check(cond: bool, msg: str) -> None:
        if not cond:
            problems.append(msg)

    v, type_problems = coerce_types(PARAMETERS, v)
    problems += type_problems
    if problems:
        raise ParameterError("; ".join(problems))
    try:
        validate_channel(v["channel"], v["bw"])
    except ParameterError as exc:
        problems.append(f"channel/bw: {exc}")
    for name in ("core_mask", "nss_mask"):
        check(1 <= v[name] <= 15, f"{name} {v[name]} out of range 1..15")
    try:
        MacFilter.parse(v["mac_filter"])
    except ParameterError as exc:
        problems.append(f"mac_filter: {exc}")
    check(1 <= v["ssh_port"] <= 65535, f"ssh_port {v['ssh_port']} out of range")
    check(0 <= v["udp_port"] <= 65535, f"udp_port {v['udp_port']} out of range")
    check(v["udp_rcvbuf_bytes"] >= 4096, "udp_rcvbuf_bytes must be >= 4096")
    check(0 <= v["beacon_period_ms"] <= 60_000, f"beacon_period_ms {v['beacon_period_ms']} not in 0..60000")
    check(1 <= v["beacon_nss"] <= 4, f"beacon_nss {v['beacon_nss']} not in 1..4")
    check(math.isfinite(v["scan_period_s"]) and (v["scan_period_s"] == 0 or v["scan_period_s"] >= 1.0),
          "scan_period_s must be 0 (off) or >= 1")
    check(0 <= v["scan_settle_s"] <= 60, "scan_settle_s must be in 0..60")
    check(v["switch_bw"] in (0, 20, 40, 80), "switch_bw must be 0, 20, 40 or 80")
    for name in ("frame_timeout_s", "ssh_connect_timeout_s", "ssh_command_timeout_s", "status_period_s",
                 "service_timeout_s", "retry_max_delay_s"):
        check(math.isfinite(v[name]) and v[name] > 0, f"{name} must be > 0")
    check(math.isfinite(v["reconfigure_after_s"]) and v["reconfigure_after_s"] >= 0,
          "reconfigure_after_s must be >= 0")
    check(v["retry_base_delay_s"] >= 0, "retry_base_delay_s must be >= 0")
    check(1 <= v["retry_attempts"] <= 100, "retry_attempts must be in 1..100")
    check(1 <= v["publish_depth"] <= 10_000, "publish_depth must be in 1..10000")
    try:
        SwitchConfig(v["switch_margin_db"], v["switch_min_dwell_s"], v["switch_stale_after_s"], 1.0,
                     v["switch_bw"] or None).validate()
    except ParameterError as exc:
        problems.append(str(exc))
    if v["auto_switch"]:
        check(v["configure_router"] and v["scan_period_s"] > 0,
              "auto_switch needs configure_router=true and scan_period_s > 0")
    if v["scan_period_s"] > 0:
        check(v["configure_router"], "scan_period_s > 0 needs configure_router=true")
    if v["beacon_period_ms"] > 0:
        check(v["configure_router"], "beacon_period_ms > 0 needs configure_router=true")

    beacon_mac = v["beacon_mac"] or _default_beacon_mac(node_name)
    try:
        parse_mac(beacon_mac)
    except ParameterError as exc:
        problems.append(f"beacon_mac: {exc}")

    password: str | None = None
    if v["configure_router"]:
        check(bool(v["router_host"]), "router_host is required when configure_router is true")
        check(bool(v["ssh_user"]), "ssh_user is required")
        if v["ssh_password_file"]:
            try:
                password = Path(v["ssh_password_file"]).expanduser().read_text().splitlines()[0]
            except (OSError, IndexError, UnicodeDecodeError) as exc:
                problems.append(f"ssh_password_file {v['ssh_password_file']}: cannot read a password "
                                f"({type(exc).__name__})")
        elif env.get(PASSWORD_ENV):
            password = env[PASSWORD_ENV]
        elif v["ssh_password"]:
            password = v["ssh_password"]
        if v["ssh_key_file"]:
            check(Path(v["ssh_key_file"]).expanduser().is_file(), f"ssh_key_file {v['ssh_key_file']} not found")
        check(bool(v["ssh_key_file"]) or password is not None,
              f"SSH needs ssh_key_file, ssh_password_file or ${PASSWORD_ENV}")
        kh = Path(v["known_hosts_file"]).expanduser() if v["known_hosts_file"] else None
        check(v["trust_new_host_key"] or (kh is not None and kh.is_file()),
              f"known_hosts_file {v['known_hosts_file']!r} not found (set trust_new_host_key to accept a new router)")
    addr = v["router_address"] or v["router_host"]
    router_ip = ""
    if not addr:
        problems.append("router_address (or router_host) is needed to filter datagram sources")
    else:
        try:
            router_ip = resolve_ipv4(addr)
        except ParameterError as exc:
            problems.append(str(exc))
    if problems:
        raise ParameterError("; ".join(problems))
    chains = tuple((c, s) for c in range(4) if v["core_mask"] >> c & 1 for s in range(4) if v["nss_mask"] >> s & 1)
    return CsiNodeConfig(v, password, router_ip, v["rx_id"] or router_ip, beacon_mac, chains)


@dataclass(frozen=True)
class _Capture:
    channel: int
    bw: int
    mac_filter: str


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
        self.cfg = validate_config(values, env=env, node_name=self.get_fully_qualified_name())
        self.undeclare_parameter("ssh_password")   # keep a password given as a parameter off the ROS graph
        c = self.cfg
        self._capture = _Capture(c.channel, c.bw, str(MacFilter.parse(c.mac_filter)) if c.mac_filter else "")
        self._capture_lock = threading.Lock()
        self._router_state, self._router_message = ("starting", "") if c.configure_router else ("ok", "receive only")
        self._stop = threading.Event()
        self._router_busy = False
        self._status_lock = threading.Lock()
        self._last_apply_t = time.monotonic()
        self._apply_pending: Future | None = None

        # every stamp and timed decision (frames, scans, switches, the watchdog) on one clock: the node clock (wall
        # time on a robot, /clock under use_sim_time), or a simulator's scene clock file, which also maps each
        # datagram's kernel receive time exactly (no /clock quantisation)
        self._scene_clock = SimClock(c.scene_clock_file) if c.scene_clock_file else None
        stamp = self._scene_clock.stamp_s if self._scene_clock is not None else \
            ((lambda _wall: self._now_s()) if self._sim_time() else None)
        source = UdpSource(c.udp_bind_address, c.udp_port, [c.router_ip], rcvbuf_bytes=c.udp_rcvbuf_bytes,
                           frame_timeout_s=c.frame_timeout_s, rx_id=c.rx_id, expected_chains=c.expected_chains,
                           stamp=stamp)
        self.receiver = CsiReceiver(source, self._capture.mac_filter)
        self.receiver.set_expected_channel(c.channel, c.bw)
        host, port = source.address
        self.get_logger().info(f"listening on UDP {host}:{port} for {c.router_ip}; receive buffer "
                               f"{source.rcvbuf_bytes} B granted")
        self.meter = DowntimeMeter(timeout_s=max(10.0, 2 * c.ssh_command_timeout_s))
        self.policy = ChannelSwitchPolicy(SwitchConfig(c.switch_margin_db, c.switch_min_dwell_s,
                                                       c.switch_stale_after_s, 1.0, c.switch_bw or None))

        self.pub_csi = self.create_publisher(Wifi, "csi", c.publish_depth)
        self.pub_rssi = self.create_publisher(Rssi, "rssi", 10)
        self.pub_status = self.create_publisher(CsiStatus, "status", 10)
        self.pub_aps = self.create_publisher(AccessPoints, "aps", 3)
        self.pub_switch = self.create_publisher(ChannelSwitch, "channel_switch", 10)
        self._service_group = MutuallyExclusiveCallbackGroup()
        self.create_service(ConfigureCSI, "configure_csi", self._on_configure, callback_group=self._service_group)
        # steady: the status (and its watchdog) keeps running while a simulated clock is paused
        self.create_timer(c.status_period_s, self._publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.worker: RouterWorker | None = None
        if c.configure_router:
            client = RouterClient(c.router_host, c.ssh_user, key_file=c.ssh_key_file or None, password=c.password,
                                  known_hosts=str(Path(c.known_hosts_file).expanduser()) if c.known_hosts_file
                                  else None, port=c.ssh_port, trust_new_host_key=c.trust_new_host_key,
                                  connect_timeout_s=c.ssh_connect_timeout_s,
                                  command_timeout_s=c.ssh_command_timeout_s)
            self.worker = RouterWorker(client, RetryPolicy(c.retry_attempts, c.retry_base_delay_s,
                                                           c.retry_max_delay_s), on_state=self._on_router_state,
                                       on_busy=self._on_router_busy)
            self.get_logger().info(f"router {client!r}; host key check "
                                   f"{'trusts new keys' if c.trust_new_host_key else 'strict'}")
            self._submit_apply(self._capture, reason="startup", measure=False)
            if c.scan_period_s > 0:
                # scans at whole multiples of scan_period_s on the node clock (not a timer's arbitrary phase):
                # on a simulated clock the same scene times every run; a jump of the clock (the first /clock
                # message) reschedules without scanning
                self._next_scan_t = math.nan
                self.create_timer(min(0.05, c.scan_period_s / 10), self._scan_tick,
                                  clock=Clock(clock_type=ClockType.STEADY_TIME))
                if c.auto_switch:
                    self._submit_scan()

        self._rx_thread = threading.Thread(target=self._rx_loop, name="csi-rx", daemon=True)
        self._rx_thread.start()

    # --- reception ---------------------------------------------------------------------------------------------
    def _rx_loop(self) -> None:
        from wiros.ros.convert import frame_to_wifi_msg
        while not self._stop.is_set():
            try:
                frames = self.receiver.poll(0.1)
            except Exception as exc:  # noqa: BLE001 - the socket failing must not kill the node silently
                self.get_logger().error(f"UDP reception failed: {exc}")
                self._stop.wait(1.0)
                continue
            for f in frames:
                try:
                    self.pub_csi.publish(frame_to_wifi_msg(f))
                    self.pub_rssi.publish(self._rssi_msg(f))
                except Exception as exc:  # noqa: BLE001 - e.g. publishing during shutdown
                    if self._stop.is_set():
                        return
                    self.get_logger().warning(f"publish failed: {exc}")
                self.policy.observe_frame(f.txmac, f.rssi_dbm, f.t)
                rec = self.meter.frame(f.t, f.chan)
                if rec is not None:
                    self._publish_switch(rec)

    def _rssi_msg(self, f) -> Rssi:
        m = Rssi()
        m.header.stamp = _stamp(f.t)
        m.header.frame_id = self.cfg.rx_id
        m.rx_id, m.txmac, m.chan, m.rssi = self.cfg.rx_id, list(mac_to_bytes(f.txmac)), f.chan, f.rssi_dbm or 0
        return m

    # --- router operations (all on the worker thread) ----------------------------------------------------------
    def _on_router_state(self, state: str, message: str) -> None:
        self._router_state, self._router_message = state, message
        # rclpy pins one severity per logging call site: one call per severity, on separate lines
        log = self.get_logger()
        if state == "error":
            log.error(f"router: {message}")
        elif state == "reconnecting":
            log.warning(f"router: {message}")
        else:
            log.info(f"router: {message}")

    def _on_router_busy(self, busy: bool) -> None:
        # a status at once when a router operation starts and ends (state "configuring" in between): a simulated
        # scene (the demo's clock) pauses for it, so scans and switches take no scene time whatever the load
        self._router_busy = busy
        self._send_status()

    def _configure_router(self, client: RouterClient, cap: _Capture) -> None:
        c = self.cfg
        client.configure(cap.channel, cap.bw, c.core_mask, c.nss_mask, cap.mac_filter)
        if c.beacon_period_ms > 0:    # reload.sh stopped any beacon: restart it
            client.start_beacon(cap.bw, min(c.beacon_nss, 4 if cap.channel >= 32 else 3),
                                c.beacon_period_ms * 1000, self.cfg.beacon_mac)

    def _apply_now(self, client: RouterClient, cap: _Capture, reason: str, target_mac: str = "",
                   measure: bool = True) -> str:
        with self._capture_lock:
            old = self._capture
        channel_changes = (cap.channel, cap.bw) != (old.channel, old.bw)
        if measure and channel_changes:
            self.meter.begin(old.channel, cap.channel, cap.bw, target_mac, reason, self._now_s())
        self.receiver.set_mac_filter(cap.mac_filter)
        try:
            self._configure_router(client, cap)
        except BaseException:
            self.receiver.set_mac_filter(old.mac_filter)
            raise
        with self._capture_lock:
            self._capture = cap
        self.receiver.set_expected_channel(cap.channel, cap.bw)
        return (f"capturing on channel {cap.channel}/{cap.bw} MHz, filter {cap.mac_filter or '*'}"
                + (f", beaconing as {self.cfg.beacon_mac}" if self.cfg.beacon_period_ms > 0 else ""))

    def _submit_apply(self, cap: _Capture, reason: str, measure: bool = True) -> Future:
        assert self.worker is not None
        self._last_apply_t = time.monotonic()
        fut = self.worker.submit(f"configure ({reason})", lambda client: self._apply_now(client, cap, reason,
                                                                                          measure=measure))
        self._apply_pending = fut
        return fut

    def _watchdog(self, last_frame_t: float | None) -> None:
        """No frames for reconfigure_after_s (e.g. the router rebooted and lost its CSI setup): re-apply it."""
        limit = self.cfg.reconfigure_after_s
        if self.worker is None or limit <= 0 or (self._apply_pending and not self._apply_pending.done()):
            return
        silent_for = self._now_s() - last_frame_t if last_frame_t is not None else math.inf
        if silent_for >= limit and time.monotonic() - self._last_apply_t >= limit:
            with self._capture_lock:
                cap = self._capture
            self.get_logger().warning(f"no CSI for {min(silent_for, 1e6):.0f} s: re-applying the router configuration")
            self._submit_apply(cap, reason="watchdog", measure=False)

    def _scan_tick(self) -> None:
        period, now = self.cfg.scan_period_s, self._now_s()
        if not math.isfinite(self._next_scan_t) or now >= self._next_scan_t + period:
            self._next_scan_t = (math.floor(now / period) + 1) * period      # first tick or a clock jump
        elif now >= self._next_scan_t:
            self._next_scan_t += period
            self._submit_scan()

    def _submit_scan(self) -> None:
        if self.worker is not None and not self._stop.is_set():
            self.worker.submit("scan", self._scan_now)

    def _scan_now(self, client: RouterClient) -> None:
        with self._capture_lock:
            cap = self._capture
        t0, wall0 = self._now_s(), time.monotonic()
        result = client.scan(settle_s=self.cfg.scan_settle_s, reapply=False)
        self._configure_router(client, cap)   # a scan leaves monitor mode: resume capture at once
        t = self._now_s()
        self.get_logger().info(f"scan at {t0:.3f}: {len(result.aps_5g)} APs at 5 GHz, {len(result.aps_2g)} at "
                               f"2.4 GHz; capture interrupted {t - t0:.2f} s ({time.monotonic() - wall0:.2f} s wall)")
        msg = AccessPoints()
        msg.header.stamp = _stamp(t)
        msg.header.frame_id = self.cfg.rx_id
        for ap in result.all:
            st = Station()
            st.header = msg.header
            st.mac, st.channel, st.rssi = list(mac_to_bytes(ap.mac)), ap.channel, ap.rssi_dbm
            msg.aps.append(st)
        self.pub_aps.publish(msg)
        if not self.cfg.auto_switch:
            return
        self.policy.observe_scan(result.all, t)
        decision = self.policy.decide(self._now_s())
        if decision is None:
            return
        try:
            validate_channel(decision.to_channel, decision.bw_mhz)
        except ParameterError as exc:
            self.get_logger().warning(f"not switching to {decision.target.mac}: {exc}")
            return
        mac = decision.target.mac if self.cfg.switch_lock_mac else cap.mac_filter
        self.get_logger().info(f"switching to AP {decision.target.mac} on {decision.to_channel}/{decision.bw_mhz} "
                               f"({decision.reason}, {decision.target.rssi_dbm:.0f} dBm)")
        self._apply_now(client, _Capture(decision.to_channel, decision.bw_mhz, mac), decision.reason,
                        target_mac=decision.target.mac)
        self.policy.commit(decision, self._now_s())

    def _publish_switch(self, rec: SwitchRecord) -> None:
        m = ChannelSwitch()
        m.header.stamp = _stamp(rec.t_first_new if rec.t_first_new is not None else self._now_s())
        m.header.frame_id = self.cfg.rx_id
        m.rx_id = self.cfg.rx_id
        m.from_channel = rec.from_channel if rec.from_channel is not None else -1
        m.to_channel = rec.to_channel
        m.target_mac = list(mac_to_bytes(rec.target_mac)) if rec.target_mac else []
        m.downtime_s = rec.downtime_s if rec.downtime_s is not None else -1.0
        m.reason = rec.reason if rec.downtime_s is not None else f"{rec.reason} (no frames on the new channel)"
        self.pub_switch.publish(m)
        self.get_logger().info(f"channel switch {m.from_channel} -> {m.to_channel} ({rec.reason}): downtime "
                               + (f"{rec.downtime_s * 1000:.0f} ms" if rec.downtime_s is not None else "unknown"))

    # --- service and parameters --------------------------------------------------------------------------------
    def _requested_capture(self, chan: int, bw: int, mac_filter: str) -> _Capture:
        with self._capture_lock:
            cur = self._capture
        if chan != -1 and chan < 1:
            raise ParameterError(f"channel {chan} invalid (-1 keeps the current one)")
        if bw not in (-1, 20, 40, 80):
            raise ParameterError(f"bandwidth {bw} invalid: use 20, 40, 80 or -1 to keep")
        new_chan = cur.channel if chan == -1 else int(chan)
        new_bw = cur.bw if bw == -1 else int(bw)
        validate_channel(new_chan, new_bw)
        new_filter = cur.mac_filter if mac_filter == "" else str(MacFilter.parse(mac_filter))
        if new_filter == "*:*:*:*:*:*":
            new_filter = ""
        csi_params(new_chan, new_bw, self.cfg.core_mask, self.cfg.nss_mask, new_filter)
        return _Capture(new_chan, new_bw, new_filter)

    def _on_configure(self, request: ConfigureCSI.Request, response: ConfigureCSI.Response):
        try:
            cap = self._requested_capture(request.chan, request.bw, request.mac_filter)
        except ParameterError as exc:
            response.success, response.result = False, f"rejected: {exc}"
            self.get_logger().warning(f"configure_csi {response.result}")
            return response
        with self._capture_lock:
            unchanged = cap == self._capture
        if unchanged:
            response.success, response.result = True, "no change"
            return response
        if self.worker is None:
            self.receiver.set_mac_filter(cap.mac_filter)
            with self._capture_lock:
                self._capture = replace(self._capture, mac_filter=cap.mac_filter)
            changed = (cap.channel, cap.bw) != (self._capture.channel, self._capture.bw)
            response.success = not changed
            response.result = ("software MAC filter updated" if not changed else
                               "configure_router is false: cannot change channel/bandwidth (filter updated)")
            return response
        fut = self._submit_apply(cap, reason="service")
        self.get_logger().info(f"configure_csi: {cap.channel}/{cap.bw} MHz, filter {cap.mac_filter or '*'}")
        try:
            response.result = fut.result(timeout=self.cfg.service_timeout_s)
            response.success = True
        except Exception as exc:  # noqa: BLE001 - every failure becomes a clear service error
            response.success = False
            response.result = f"router configuration failed: {exc}"
        return response

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        bad = [n for n in changes if n not in RUNTIME_PARAMETERS]
        if bad:
            return SetParametersResult(successful=False, reason=f"{', '.join(bad)} cannot change at run time "
                                                                 f"(only {', '.join(RUNTIME_PARAMETERS)})")
        try:
            with self._capture_lock:
                cur = self._capture
            cap = self._requested_capture(int(changes.get("channel", cur.channel)), int(changes.get("bw", cur.bw)),
                                          str(changes.get("mac_filter", "")) or cur.mac_filter)
        except (ParameterError, TypeError, ValueError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if self.worker is not None:
            self._submit_apply(cap, reason="parameter")
        else:
            self.receiver.set_mac_filter(cap.mac_filter)
        return SetParametersResult(successful=True)

    # --- status ------------------------------------------------------------------------------------------------
    def _publish_status(self) -> None:
        s = self._send_status()
        self._watchdog(s.last_frame_t)

    def _send_status(self):
        with self._status_lock:        # the timer and the router worker (busy changes) both publish
            return self._send_status_locked()

    def _send_status_locked(self):
        rec = self.meter.expire(self._now_s())
        if rec is not None:
            self._publish_switch(rec)
        s = self.receiver.stats(self._now_s())
        m = CsiStatus()
        m.header.stamp = _stamp(self._now_s())
        m.header.frame_id = self.cfg.rx_id
        m.rx_id = self.cfg.rx_id
        m.datagrams_received, m.frames_published = s.datagrams_received, s.frames_emitted
        drops = dict(s.drops)
        if s.kernel_drops:
            drops["kernel_buffer_full"] = s.kernel_drops
        m.drop_reasons = sorted(drops)
        m.drop_counts = [int(drops[k]) for k in m.drop_reasons]
        m.frame_rate_hz = float(s.frame_rate_hz)
        with self._capture_lock:
            cap = self._capture
        m.control_channel, m.bw = cap.channel, cap.bw
        m.chan = centre_channel(cap.channel, cap.bw)
        if self._router_state in ("reconnecting", "error"):
            m.state = self._router_state
        elif self._router_busy:
            m.state = "configuring"
        elif s.frame_rate_hz > 0:
            m.state = "streaming"
        elif s.frames_emitted > 0:        # frames came before and stopped (e.g. the router rebooted)
            m.state = "stopped"
        else:
            m.state = "starting"
        m.message = self._router_message
        m.calibration_loaded, m.calibration_state = False, "none"
        self.pub_status.publish(m)
        return s

    def _now_s(self) -> float:
        """The node's time base, s: the scene clock when given, else the node clock (simulated under use_sim_time)."""
        if self._scene_clock is not None:
            return self._scene_clock.stamp_s()
        return self.get_clock().now().nanoseconds * 1e-9

    def _sim_time(self) -> bool:
        return bool(self.get_parameter("use_sim_time").value)

    def shutdown(self) -> None:
        """Stop reception and router control; stop a running beacon (best effort, bounded)."""
        self._stop.set()
        self._rx_thread.join(2.0)
        if self.worker is not None:
            client = self.worker.client
            self.worker.stop(timeout_s=3.0)
            if self.cfg.beacon_period_ms > 0 and client.beacon_running:
                try:
                    client.stop_beacon()
                except RouterError as exc:
                    self.get_logger().warning(f"could not stop the beacon: {exc}")
                finally:
                    client.close()
        self.receiver.close()


def _stamp(t: float):
    from builtin_interfaces.msg import Time
    sec = int(math.floor(t))
    return Time(sec=sec, nanosec=min(999_999_999, int(round((t - sec) * 1e9))))


def main(args: list[str] | None = None) -> int:
    """Entry point of ``csi_node``; returns the exit status (2 for invalid parameters)."""
    return run_node(CsiNode, NODE_NAME, args, threads=3, doc=__doc__, config=config_path("csi_node.yaml"))


if __name__ == "__main__":
    sys.exit(main())
