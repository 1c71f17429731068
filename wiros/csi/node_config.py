"""The CSI node's parameters (ROS-free): the table of names, defaults and meanings, and their validation.

:func:`validate_config` is what ``csi_node`` runs on its declared parameters at start-up and what the tests call
directly; every parameter is documented in ``wiros/config/csi_node.yaml``. The in-process bearings' ``bearing.*``
parameters (with ``bearings: true``) are bearing_node's and are validated by the node (:mod:`wiros.ros.csi_bearings`).
"""

from __future__ import annotations

import math
import os
import socket
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from wiros.csi.channels import validate_channel
from wiros.csi.macfilter import MacFilter, parse_mac
from wiros.csi.nexmon import mac_to_str
from wiros.csi.source import resolve_ipv4
from wiros.csi.switching import SwitchConfig
from wiros.errors import ParameterError
from wiros.params import coerce_types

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
    "bearings": (False, "estimate bearings in this process and publish bearing_estimate beside csi (parameters "
                        "bearing.*, as in bearing_node.yaml; no separate bearing node needed)"),
    "bearings_batch_s": (0.1, "in-process bearings: frames wait up to this long to be estimated as one batch, s "
                              "(CPU per frame falls with the batch; adds up to this much latency, also to csi)"),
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


def default_beacon_mac(node_name: str) -> str:
    """``11:11:11`` followed by 3 bytes of a hash of this host's name and the node's name (stable per node)."""
    h = zlib.crc32(f"{socket.gethostname()}/{node_name}".encode()) & 0xFFFFFF
    return mac_to_str(b"\x11\x11\x11" + h.to_bytes(3, "big"))


def validate_config(values: dict, env: Mapping[str, str] | None = None, node_name: str = NODE_NAME) -> CsiNodeConfig:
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
    check(math.isfinite(v["bearings_batch_s"]) and 0 <= v["bearings_batch_s"] <= 10,
          "bearings_batch_s must be in 0..10")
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

    beacon_mac = v["beacon_mac"] or default_beacon_mac(node_name)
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


__all__ = ["NODE_NAME", "PARAMETERS", "PASSWORD_ENV", "RUNTIME_PARAMETERS", "CsiNodeConfig", "default_beacon_mac",
           "validate_config"]
