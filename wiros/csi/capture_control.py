"""Capture control of the CSI node (ROS-free): what the router captures (channel, bandwidth, MAC filter) and every
router operation that sets it: configuration at start-up and on request, the periodic access-point scan, the
automatic channel switch and the no-frames watchdog.

All router operations run on the :class:`~wiros.csi.router_worker.RouterWorker` thread; requests (the service, parameter
changes, timers) come from other threads and read the current :class:`Capture` under a lock. The node supplies the
time base (``now_s``), a logger, and callbacks that publish a scan's access points and a status when a router
operation starts or ends; the channel switches that the frame stream completes are returned to it
(:meth:`CaptureControl.observe_frame`, :meth:`CaptureControl.expire_switch`).
"""

from __future__ import annotations

import math
import threading
import time
from concurrent.futures import Future
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

from wiros.csi.channels import validate_channel
from wiros.csi.errors import RouterError
from wiros.csi.frames import Frame
from wiros.csi.macfilter import MacFilter
from wiros.csi.node_config import RUNTIME_PARAMETERS, CsiNodeConfig
from wiros.csi.receiver import CsiReceiver, ReceiverStats
from wiros.csi.router import RouterClient
from wiros.csi.router_commands import csi_params
from wiros.csi.router_worker import RetryPolicy, RouterWorker
from wiros.csi.scanner import AccessPoint
from wiros.csi.switching import ChannelSwitchPolicy, DowntimeMeter, SwitchConfig, SwitchRecord
from wiros.errors import ParameterError


class Log(Protocol):
    """The logger the node passes in (an rclpy logger or a :class:`logging.Logger`)."""

    def info(self, message: str) -> Any: ...

    def warning(self, message: str) -> Any: ...

    def error(self, message: str) -> Any: ...


@dataclass(frozen=True)
class Capture:
    """What the router captures: control channel, bandwidth (MHz) and MAC filter (``""`` = every transmitter)."""

    channel: int
    bw: int
    mac_filter: str

    @classmethod
    def initial(cls, cfg: CsiNodeConfig) -> "Capture":
        """The capture the node's parameters ask for at start-up (the filter normalised)."""
        return cls(cfg.channel, cfg.bw, str(MacFilter.parse(cfg.mac_filter)) if cfg.mac_filter else "")


class CaptureControl:
    """See the module docstring. :meth:`start` connects to the router (``configure_router``); :meth:`shutdown`
    stops the worker and a running beacon."""

    def __init__(self, cfg: CsiNodeConfig, receiver: CsiReceiver, capture: Capture, *, now_s: Callable[[], float],
                 log: Log, stop: threading.Event, on_aps: Callable[[list[AccessPoint], float], Any],
                 on_busy: Callable[[], Any]) -> None:
        self.cfg = cfg
        self.receiver = receiver
        self._capture = capture
        self._lock = threading.Lock()
        self._now_s = now_s
        self.log = log
        self._stop = stop
        self._on_aps, self._on_busy = on_aps, on_busy
        self.router_state, self.router_message = ("starting", "") if cfg.configure_router else ("ok", "receive only")
        self.router_busy = False
        self._last_apply_t = time.monotonic()
        self._apply_pending: Future | None = None
        self._next_scan_t = math.nan
        self.meter = DowntimeMeter(timeout_s=max(10.0, 2 * cfg.ssh_command_timeout_s))
        self.policy = ChannelSwitchPolicy(SwitchConfig(cfg.switch_margin_db, cfg.switch_min_dwell_s,
                                                       cfg.switch_stale_after_s, 1.0, cfg.switch_bw or None))
        self.worker: RouterWorker | None = None

    @property
    def capture(self) -> Capture:
        with self._lock:
            return self._capture

    # --- start and stop ----------------------------------------------------------------------------------------
    def start(self) -> None:
        """With ``configure_router``: start the router worker and apply the initial capture (and, for
        ``auto_switch``, scan at once). Scans after that are the caller's timer calling :meth:`scan_tick`."""
        c = self.cfg
        if not c.configure_router:
            return
        client = RouterClient(c.router_host, c.ssh_user, key_file=c.ssh_key_file or None, password=c.password,
                              known_hosts=str(Path(c.known_hosts_file).expanduser()) if c.known_hosts_file
                              else None, port=c.ssh_port, trust_new_host_key=c.trust_new_host_key,
                              connect_timeout_s=c.ssh_connect_timeout_s,
                              command_timeout_s=c.ssh_command_timeout_s)
        self.worker = RouterWorker(client, RetryPolicy(c.retry_attempts, c.retry_base_delay_s,
                                                       c.retry_max_delay_s), on_state=self._on_router_state,
                                   on_busy=self._on_router_busy)
        self.log.info(f"router {client!r}; host key check "
                      f"{'trusts new keys' if c.trust_new_host_key else 'strict'}")
        self._submit_apply(self.capture, reason="startup", measure=False)
        if c.scan_period_s > 0 and c.auto_switch:
            self._submit_scan()

    def shutdown(self) -> None:
        """Stop the router worker; stop a running beacon (best effort, bounded)."""
        if self.worker is None:
            return
        client = self.worker.client
        self.worker.stop(timeout_s=3.0)
        if self.cfg.beacon_period_ms > 0 and client.beacon_running:
            try:
                client.stop_beacon()
            except RouterError as exc:
                self.log.warning(f"could not stop the beacon: {exc}")
            finally:
                client.close()

    # --- frames and status -------------------------------------------------------------------------------------
    def observe_frame(self, f: Frame) -> SwitchRecord | None:
        """Feed a received frame to the switch policy and the downtime meter; a channel switch it completes."""
        self.policy.observe_frame(f.txmac, f.rssi_dbm, f.t)
        return self.meter.frame(f.t, f.chan)

    def expire_switch(self) -> SwitchRecord | None:
        """A channel switch that never saw a frame on its new channel, given up on now."""
        return self.meter.expire(self._now_s())

    def status_state(self, s: ReceiverStats) -> str:
        """The node state for the status topic: the router's trouble first, then a running router command, then
        the frame stream (``streaming``, ``stopped`` after frames stopped, e.g. a router reboot, or ``starting``)."""
        if self.router_state in ("reconnecting", "error"):
            return self.router_state
        if self.router_busy:
            return "configuring"
        if s.frame_rate_hz > 0:
            return "streaming"
        if s.frames_emitted > 0:
            return "stopped"
        return "starting"

    # --- router operations (all on the worker thread) ----------------------------------------------------------
    def _on_router_state(self, state: str, message: str) -> None:
        self.router_state, self.router_message = state, message
        # rclpy pins one severity per logging call site: one call per severity, on separate lines
        log = self.log
        if state == "error":
            log.error(f"router: {message}")
        elif state == "reconnecting":
            log.warning(f"router: {message}")
        else:
            log.info(f"router: {message}")

    def _on_router_busy(self, busy: bool) -> None:
        # a status at once when a router operation starts and ends (state "configuring" in between): a simulated
        # scene (the demo's clock) pauses for it, so scans and switches take no scene time whatever the load
        self.router_busy = busy
        self._on_busy()

    def _configure_router(self, client: RouterClient, cap: Capture) -> None:
        c = self.cfg
        client.configure(cap.channel, cap.bw, c.core_mask, c.nss_mask, cap.mac_filter)
        if c.beacon_period_ms > 0:    # reload.sh stopped any beacon: restart it
            client.start_beacon(cap.bw, min(c.beacon_nss, 4 if cap.channel >= 32 else 3),
                                c.beacon_period_ms * 1000, self.cfg.beacon_mac)

    def _apply_now(self, client: RouterClient, cap: Capture, reason: str, target_mac: str = "",
                   measure: bool = True) -> str:
        with self._lock:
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
        with self._lock:
            self._capture = cap
        self.receiver.set_expected_channel(cap.channel, cap.bw)
        return (f"capturing on channel {cap.channel}/{cap.bw} MHz, filter {cap.mac_filter or '*'}"
                + (f", beaconing as {self.cfg.beacon_mac}" if self.cfg.beacon_period_ms > 0 else ""))

    def _submit_apply(self, cap: Capture, reason: str, measure: bool = True) -> Future:
        assert self.worker is not None
        self._last_apply_t = time.monotonic()
        fut = self.worker.submit(f"configure ({reason})", lambda client: self._apply_now(client, cap, reason,
                                                                                          measure=measure))
        self._apply_pending = fut
        return fut

    def watchdog(self, last_frame_t: float | None) -> None:
        """No frames for reconfigure_after_s (e.g. the router rebooted and lost its CSI setup): re-apply it."""
        limit = self.cfg.reconfigure_after_s
        if self.worker is None or limit <= 0 or (self._apply_pending and not self._apply_pending.done()):
            return
        silent_for = self._now_s() - last_frame_t if last_frame_t is not None else math.inf
        if silent_for >= limit and time.monotonic() - self._last_apply_t >= limit:
            cap = self.capture
            self.log.warning(f"no CSI for {min(silent_for, 1e6):.0f} s: re-applying the router configuration")
            self._submit_apply(cap, reason="watchdog", measure=False)

    def scan_tick(self) -> None:
        """Scan at whole multiples of scan_period_s on the node's time base (call it often, e.g. every 50 ms)."""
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
        cap = self.capture
        t0, wall0 = self._now_s(), time.monotonic()
        result = client.scan(settle_s=self.cfg.scan_settle_s, reapply=False)
        self._configure_router(client, cap)   # a scan leaves monitor mode: resume capture at once
        t = self._now_s()
        self.log.info(f"scan at {t0:.3f}: {len(result.aps_5g)} APs at 5 GHz, {len(result.aps_2g)} at "
                      f"2.4 GHz; capture interrupted {t - t0:.2f} s ({time.monotonic() - wall0:.2f} s wall)")
        self._on_aps(result.all, t)
        if not self.cfg.auto_switch:
            return
        self.policy.observe_scan(result.all, t)
        decision = self.policy.decide(self._now_s())
        if decision is None:
            return
        try:
            validate_channel(decision.to_channel, decision.bw_mhz)
        except ParameterError as exc:
            self.log.warning(f"not switching to {decision.target.mac}: {exc}")
            return
        mac = decision.target.mac if self.cfg.switch_lock_mac else cap.mac_filter
        self.log.info(f"switching to AP {decision.target.mac} on {decision.to_channel}/{decision.bw_mhz} "
                      f"({decision.reason}, {decision.target.rssi_dbm:.0f} dBm)")
        self._apply_now(client, Capture(decision.to_channel, decision.bw_mhz, mac), decision.reason,
                        target_mac=decision.target.mac)
        self.policy.commit(decision, self._now_s())

    # --- requests: the configure_csi service and run-time parameters -------------------------------------------
    def requested_capture(self, chan: int, bw: int, mac_filter: str) -> Capture:
        """The capture a request asks for (-1 / '' keep the current value); :class:`ParameterError` when invalid."""
        cur = self.capture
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
        return Capture(new_chan, new_bw, new_filter)

    def configure(self, chan: int, bw: int, mac_filter: str) -> tuple[bool, str]:
        """The configure_csi service: (success, result text). Waits up to service_timeout_s for the router."""
        try:
            cap = self.requested_capture(chan, bw, mac_filter)
        except ParameterError as exc:
            result = f"rejected: {exc}"
            self.log.warning(f"configure_csi {result}")
            return False, result
        with self._lock:
            unchanged = cap == self._capture
        if unchanged:
            return True, "no change"
        if self.worker is None:
            self.receiver.set_mac_filter(cap.mac_filter)
            with self._lock:
                self._capture = replace(self._capture, mac_filter=cap.mac_filter)
            changed = (cap.channel, cap.bw) != (self._capture.channel, self._capture.bw)
            return (not changed, "software MAC filter updated" if not changed else
                    "configure_router is false: cannot change channel/bandwidth (filter updated)")
        fut = self._submit_apply(cap, reason="service")
        self.log.info(f"configure_csi: {cap.channel}/{cap.bw} MHz, filter {cap.mac_filter or '*'}")
        try:
            return True, fut.result(timeout=self.cfg.service_timeout_s)
        except Exception as exc:  # noqa: BLE001 - every failure becomes a clear service error
            return False, f"router configuration failed: {exc}"

    def set_parameters(self, changes: Mapping[str, Any]) -> tuple[bool, str]:
        """Run-time parameter changes (only :data:`RUNTIME_PARAMETERS`): (accepted, reason when not)."""
        bad = [n for n in changes if n not in RUNTIME_PARAMETERS]
        if bad:
            return False, f"{', '.join(bad)} cannot change at run time (only {', '.join(RUNTIME_PARAMETERS)})"
        try:
            cur = self.capture
            cap = self.requested_capture(int(changes.get("channel", cur.channel)), int(changes.get("bw", cur.bw)),
                                         str(changes.get("mac_filter", "")) or cur.mac_filter)
        except (ParameterError, TypeError, ValueError) as exc:
            return False, str(exc)
        if self.worker is not None:
            self._submit_apply(cap, reason="parameter")
        else:
            self.receiver.set_mac_filter(cap.mac_filter)
        return True, ""


__all__ = ["Capture", "CaptureControl", "Log"]
