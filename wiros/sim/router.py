"""The virtual router: the state of a nexmon RT-AC86U, and the process that emits its CSI datagrams over UDP.

:class:`VirtualRouter` holds what a real router running WiROS' nexmon build holds: whether the firmware was loaded
this boot, per-interface radio state (``eth6`` 5 GHz, ``eth5`` 2.4 GHz: up, radio, country, monitor, link, chanspec),
the CSI parameters of nexmon ioctl 500 (:class:`CsiParams`, the 34-byte ``makecsiparams`` struct), the beacon
injector of ``send.sh`` and a boot id. Its methods are the typed operations behind the router's command line; the
command strings themselves are interpreted by :mod:`wiros.sim.shell`, which calls these methods either directly
(in-process) or through the control socket (:class:`ControlServer` / :class:`wiros.sim.shell.ControlClient`).

What the router hears comes from a :class:`CsiSource` (the channel simulator, adapted by
:class:`SimulatorSource`). The emitter sends one datagram per (core, stream) of every frame heard on the tuned
chanspec, after the firmware's filters: collect flag, the WiROS hardware MAC filter (first two bytes of each entry
only) and the core/stream masks. Datagrams go from ``(address, 5500)`` to a loopback destination only.

Beacons: while ``send.sh`` runs, the router is a transmitter in the scene. It announces that in a
:class:`BeaconRegistry` (a directory of JSON files shared by every virtual router of the scene), which the other
routers read and pass to their simulator as extra transmitters.
"""

from __future__ import annotations

import argparse
import base64
import binascii
import ipaddress
import json
import math
import os
import signal
import socket
import socketserver
import struct
import sys
import threading
import time
import uuid
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Protocol, Sequence

from wiros.csi.channels import decode_chanspec, encode_chanspec
from wiros.csi.errors import BadChanspec
from wiros.errors import ParameterError, WirosError
from wiros.sim.router_args import add_arguments
from wiros.sim.simclock import SimClock

NEXMON_PORT = 5500
IFACES = {"eth6": 5.0, "eth5": 2.4}           # interface -> band (GHz)
DEFAULT_CHANSPEC = {"eth6": encode_chanspec(36, 80), "eth5": encode_chanspec(6, 20)}
CSI_PARAMS_BYTES = 34
MAX_MAC_FILTERS = 4
_CSI_STRUCT = struct.Struct("<HBBBBH24sH")


# ---------------------------------------------------------------------------------------------------------------
# Errors

class VirtualRouterError(WirosError):
    """Base class of virtual-router errors."""


class CommandError(VirtualRouterError):
    """A router tool rejected its arguments; ``message`` is what the tool prints on stderr, ``rc`` its exit code."""

    def __init__(self, message: str, rc: int = 1) -> None:
        super().__init__(message)
        self.message = message
        self.rc = rc


class RouterOffline(VirtualRouterError):
    """The router is rebooting (or stopped): no SSH, no UDP."""


class NotLoopbackError(VirtualRouterError, ParameterError):
    """A bind or destination address outside 127.0.0.0/8: the virtual router never leaves loopback."""


def require_loopback(host: str, what: str) -> str:
    """Return ``host`` if it is a literal IPv4 loopback address, else raise :class:`NotLoopbackError`."""
    try:
        addr = ipaddress.IPv4Address(str(host).strip())
    except ValueError:
        raise NotLoopbackError(f"{what} {host!r} is not an IPv4 address; the virtual router only uses "
                               f"literal loopback addresses (127.0.0.0/8)") from None
    if not addr.is_loopback:
        raise NotLoopbackError(f"{what} {host} is not a loopback address; the virtual router only binds and sends "
                               f"on 127.0.0.0/8")
    return str(addr)


def parse_hostport(text: str, what: str) -> tuple[str, int]:
    """``"127.0.0.1:5500"`` -> ``("127.0.0.1", 5500)``, loopback only."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise ParameterError(f"{what} {text!r} is not HOST:PORT")
    return require_loopback(host, what), int(port)


# ---------------------------------------------------------------------------------------------------------------
# The CSI parameter struct (nexmon makecsiparams / ioctl 500)

@dataclass(frozen=True)
class CsiParams:
    """The 34-byte little-endian CSI parameter struct of nexmon's ``makecsiparams``.

    ``macs`` are the source-MAC filter entries (6 raw bytes each, at most four). The WiROS ucode compares only the
    first two bytes of each entry (:meth:`hardware_mac_pass`).
    """

    chanspec: int
    collect: bool = True
    core_mask: int = 0xF
    nss_mask: int = 0xF
    use_pkt_filter: bool = False
    first_pkt_byte: int = 0
    macs: tuple[bytes, ...] = ()
    delay_us: int = 0x50

    def __post_init__(self) -> None:
        if len(self.macs) > MAX_MAC_FILTERS:
            raise ParameterError(f"at most {MAX_MAC_FILTERS} MAC filter entries, got {len(self.macs)}")
        if any(len(m) != 6 for m in self.macs):
            raise ParameterError("MAC filter entries must be 6 bytes")
        for name, value, top in (("core_mask", self.core_mask, 0xF), ("nss_mask", self.nss_mask, 0xF),
                                 ("first_pkt_byte", self.first_pkt_byte, 0xFF), ("delay_us", self.delay_us, 0xFFFF),
                                 ("chanspec", self.chanspec, 0xFFFF)):
            if not 0 <= int(value) <= top:
                raise ParameterError(f"{name} {value} out of range 0..{top:#x}")

    def pack(self) -> bytes:
        macs = b"".join(self.macs).ljust(24, b"\0")
        return _CSI_STRUCT.pack(self.chanspec, int(self.collect), (self.nss_mask << 4) | self.core_mask,
                                int(self.use_pkt_filter), self.first_pkt_byte, len(self.macs), macs, self.delay_us)

    def to_base64(self) -> str:
        return base64.b64encode(self.pack()).decode("ascii")

    @classmethod
    def unpack(cls, data: bytes) -> "CsiParams":
        if len(data) != CSI_PARAMS_BYTES:
            raise ParameterError(f"CSI parameter struct is {CSI_PARAMS_BYTES} bytes, got {len(data)}")
        chanspec, collect, masks, use_filter, first, n_mac, macs, delay = _CSI_STRUCT.unpack(data)
        if n_mac > MAX_MAC_FILTERS:
            raise ParameterError(f"n_mac_addr {n_mac} > {MAX_MAC_FILTERS}")
        entries = tuple(macs[6 * i:6 * i + 6] for i in range(n_mac))
        return cls(chanspec, bool(collect), masks & 0xF, masks >> 4, bool(use_filter), first, entries, delay)

    @classmethod
    def from_base64(cls, text: str) -> "CsiParams":
        try:
            raw = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError):
            raise ParameterError(f"{text!r} is not base64") from None
        return cls.unpack(raw)

    def hardware_mac_pass(self, mac: bytes) -> bool:
        """The WiROS ucode filter: pass if no entries, or the first two bytes match any entry's first two."""
        return not self.macs or any(mac[:2] == m[:2] for m in self.macs)

    def chains(self) -> list[tuple[int, int]]:
        """(core, stream) pairs sent, in ucode order (core outer, stream inner)."""
        return [(c, s) for c in range(4) for s in range(4) if (self.core_mask >> c) & 1 and (self.nss_mask >> s) & 1]


# ---------------------------------------------------------------------------------------------------------------
# Interface state, beacons, scan entries

@dataclass
class InterfaceState:
    """One radio. After boot the stock firmware runs as an AP: up, radio on, not in monitor mode."""

    name: str
    band_ghz: float
    up: bool = True
    radio_on: bool = True
    country: str = "US"
    monitor: bool = False
    link_up: bool = True
    chanspec: int = 0
    csi: CsiParams | None = None
    scanned: bool = False

    @property
    def collecting(self) -> bool:
        return self.up and self.radio_on and self.csi is not None and self.csi.collect


@dataclass(frozen=True)
class Beacon:
    """An injected-frame stream of ``send.sh``: who sends, on which chanspec, how often, with which MAC."""

    router_id: str
    mac: str
    chanspec: int
    bw_mhz: int
    nss: int
    period_us: int
    hw_generation: int = 0


@dataclass(frozen=True)
class ScanEntry:
    """One BSS as ``wl scanresults`` prints it."""

    ssid: str
    bssid: str
    chanspec: int
    rssi_dbm: int
    noise_dbm: int = -88


class CsiSource(Protocol):
    """What the router needs from the channel simulator (one instance per router process)."""

    def canonical_id(self, receiver_id: str) -> str:
        """The scene's id of a receiver given by id, rx_id (router address) or MAC."""

    def datagrams(self, receiver_id: str, params: CsiParams, t0_s: float, t1_s: float,
                  beacons: Sequence[Beacon]) -> list[tuple[float, bytes]]:
        """Payloads ``(t, payload)`` for frames heard in [t0, t1) on ``params.chanspec`` with its core/stream masks
        (the hardware MAC filter is applied by the router), from the scene's transmitters plus other routers'
        ``beacons``, whose frames carry the beacon MAC."""

    def scan(self, receiver_id: str, band_ghz: float, t_s: float) -> list[ScanEntry]:
        """The access points of the scene this receiver hears on a band, with their RSSI."""

    def redraw_hardware(self, receiver_id: str) -> None:
        """Re-draw the receiver's per-chain phase offsets (a reboot)."""

    def hardware_state(self, receiver_id: str) -> dict:
        """JSON-able description of the current hardware offsets (for tests and the control socket)."""


class SimulatorSource:
    """:class:`CsiSource` backed by :class:`wiros.sim.engine.Simulator` (the channel simulator).

    Every router process runs its own simulator of the same scene and seed. Other routers' beacons (from the
    registry) switch their radio to transmit at ``1e6 / period_us`` Hz on the beacon chanspec; a router that stops
    beaconing returns to the scene's own transmit settings. A beacon's ``hw_generation`` (its router's reboot count)
    re-draws that radio's transmit offsets here too.
    """

    def __init__(self, scene: Any, seed: int = 0) -> None:
        from wiros.sim.engine import Simulator
        from wiros.sim.scene import Scene
        if not isinstance(scene, Scene):
            scene = Scene.load(scene)
        self.sim = Simulator(scene, seed=seed)
        self._scene_tx = {r.id: self.sim.transmit_settings(r.id) for r in scene.radios}
        self._beaconing: dict[str, Beacon] = {}
        self._generation: dict[str, int] = {}
        self._lock = threading.Lock()

    def canonical_id(self, receiver_id: str) -> str:
        r = self.sim.radio(receiver_id)
        if not r.rx_id:
            raise ParameterError(f"scene radio {r.id!r} is not a receiver (it has no rx_id)")
        return r.id

    def _apply_beacons(self, beacons: Sequence[Beacon]) -> dict[bytes, bytes]:
        """Bring the simulator's transmitters in line with ``beacons``; returns scene MAC -> beacon MAC."""
        from wiros.csi.nexmon import mac_to_bytes
        wanted = {}
        for b in beacons:
            try:
                wanted[self.sim.radio(b.router_id).id] = b
            except WirosError:
                continue                       # a router of another scene sharing the directory
        for rid in set(self._beaconing) - set(wanted):
            rate, ch, bw, nss = self._scene_tx[rid]
            self.sim.set_transmit(rid, rate, channel=ch, bw_mhz=bw, nss=nss)
            del self._beaconing[rid]
        rename = {}
        for rid, b in wanted.items():
            if self._generation.get(rid, 0) < b.hw_generation:
                self.sim.impairments.reset(rid)
                self._generation[rid] = b.hw_generation
            if self._beaconing.get(rid) != b:
                spec = decode_chanspec(b.chanspec)
                self.sim.set_transmit(rid, min(1000.0, 1e6 / b.period_us), channel=spec.control_channel,
                                      bw_mhz=spec.bw_mhz, nss=b.nss)
                self._beaconing[rid] = b
            rename[mac_to_bytes(self.sim.radio(rid).mac)] = mac_to_bytes(b.mac)
        return rename

    def datagrams(self, receiver_id: str, params: CsiParams, t0_s: float, t1_s: float,
                  beacons: Sequence[Beacon]) -> list[tuple[float, bytes]]:
        spec = decode_chanspec(params.chanspec)
        with self._lock:
            rename = self._apply_beacons(beacons)
            self.sim.tune(receiver_id, spec.control_channel, spec.bw_mhz, core_mask=params.core_mask,
                          nss_mask=params.nss_mask)
            out = self.sim.datagrams(receiver_id, t0_s, t1_s)
        if rename:
            out = [(t, p[:4] + rename.get(p[4:10], p[4:10]) + p[10:]) for t, p in out]
        return out

    def scan(self, receiver_id: str, band_ghz: float, t_s: float) -> list[ScanEntry]:
        with self._lock:
            results = self.sim.scan(receiver_id, t_s)
        out = []
        for r in results:
            if (r.channel <= 14) == (band_ghz < 3):
                out.append(ScanEntry(r.ssid, r.bssid, encode_chanspec(r.channel, r.bw_mhz), r.rssi_dbm, r.noise_dbm))
        return out

    def redraw_hardware(self, receiver_id: str) -> None:
        with self._lock:
            self.sim.reset(receiver_id)

    def hardware_state(self, receiver_id: str) -> dict:
        with self._lock:
            offsets = self.sim.true_offsets(receiver_id)
            return {"resets": self.sim.impairments.reset_count(self.sim.radio(receiver_id).id),
                    **offsets.to_dict()}


def load_source(spec: str, scene: str | None, seed: int) -> CsiSource:
    """``"simulator"`` -> :class:`SimulatorSource` of ``scene``; ``"MODULE:CALLABLE"`` -> ``callable(scene, seed)``."""
    if spec == "simulator":
        if not scene:
            raise ParameterError("the simulator needs a scene (--scene NAME_OR_YAML)")
        return SimulatorSource(scene, seed)
    module_name, _, attr = spec.partition(":")
    if not attr:
        raise ParameterError(f"CSI source {spec!r} is not 'simulator' or MODULE:CALLABLE")
    import importlib
    return getattr(importlib.import_module(module_name), attr)(scene=scene, seed=seed)


SCAN_AVERAGING_S = 0.5   # scene seconds a scan result stands for (RSSI evaluated at the start of the interval)


# ---------------------------------------------------------------------------------------------------------------
# Shared beacon registry

class BeaconRegistry:
    """A directory of ``<router_id>.json`` files: the beacons running right now, shared by a scene's routers.

    Writes are atomic (temp file + rename). Entries of dead processes are ignored. The directory also holds the
    scene's shared time origin (``epoch.json``, written once), so all routers agree on simulation time.
    """

    def __init__(self, directory: str | os.PathLike) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)

    def epoch(self) -> float:
        path = self.dir / "epoch.json"
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            for _ in range(50):
                try:
                    return float(json.loads(path.read_text())["epoch_unix_s"])
                except (ValueError, KeyError, OSError):
                    time.sleep(0.01)
            raise VirtualRouterError(f"{path}: unreadable time origin")
        now = time.time()
        with os.fdopen(fd, "w") as fh:
            json.dump({"epoch_unix_s": now}, fh)
        return now

    def publish(self, beacon: Beacon) -> None:
        tmp = self.dir / f".{beacon.router_id}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps({**asdict(beacon), "pid": os.getpid()}))
        os.replace(tmp, self.dir / f"{beacon.router_id}.json")

    def withdraw(self, router_id: str) -> None:
        try:
            (self.dir / f"{router_id}.json").unlink()
        except FileNotFoundError:
            pass

    def beacons(self, exclude: str = "") -> list[Beacon]:
        out = []
        for path in sorted(self.dir.glob("*.json")):
            if path.name == "epoch.json" or path.stem == exclude:
                continue
            try:
                entry = json.loads(path.read_text())
                pid = int(entry.pop("pid"))
                if pid != os.getpid():
                    os.kill(pid, 0)
                out.append(Beacon(**entry))
            except (OSError, ValueError, KeyError, TypeError):
                continue
        return out


def default_registry_dir(scene: str | None) -> Path:
    import hashlib
    key = hashlib.sha1(str(Path(scene).resolve() if scene else "no-scene").encode()).hexdigest()[:12]
    return Path(os.environ.get("TMPDIR", "/tmp")) / f"wiros-sim-{os.getuid()}" / key


# ---------------------------------------------------------------------------------------------------------------
# The router

class VirtualRouter:
    """Router state and the operations of its tools (see module docstring). Thread-safe.

    ``on_offline`` / ``on_online`` are called (from the reboot thread) when a reboot takes the router down and when it
    is back; the process uses them to stop and restart its SSH server.
    """

    def __init__(self, router_id: str, source: CsiSource, *, registry: BeaconRegistry | None = None,
                 reboot_s: float = 3.0, clock: Callable[[], float] = time.monotonic) -> None:
        if not 0 <= reboot_s <= 60:
            raise ParameterError(f"reboot duration {reboot_s} s not in 0..60")
        self.router_id = source.canonical_id(router_id)
        self.source = source
        self.registry = registry
        self.reboot_s = float(reboot_s)
        self._clock = clock
        self._lock = threading.RLock()
        self.on_offline: list[Callable[[], None]] = []
        self.on_online: list[Callable[[], None]] = []
        self.online = True
        self.boots = 0
        self.sim_time: Callable[[], float] = self.uptime_s   # the process replaces it by the scene clock
        self._reboot_thread: threading.Thread | None = None
        self._boot()

    # -- boot ------------------------------------------------------------------------------------------------
    def _boot(self) -> None:
        with self._lock:
            self.boots += 1
            self.boot_id = str(uuid.uuid4())
            self.boot_time = self._clock()
            self.firmware_loaded = False
            self.ifaces = {name: InterfaceState(name, band, chanspec=DEFAULT_CHANSPEC[name])
                           for name, band in IFACES.items()}
            self.beacon: Beacon | None = None
            self._beacon_iface = ""
            self.reboots_pending = False

    def _check(self) -> None:
        if not self.online:
            raise RouterOffline(f"router {self.router_id} is rebooting")

    def iface(self, name: str) -> InterfaceState:
        self._check()
        try:
            return self.ifaces[name]
        except KeyError:
            raise CommandError("wl: wl driver adapter not found") from None

    # -- firmware / scripts -----------------------------------------------------------------------------------
    def reload_firmware(self) -> bool:
        """``reload.sh``: stop the beacon; load nexmon once per boot. True if loaded now, False if already loaded."""
        with self._lock:
            self._check()
            self.beacon_stop()
            if self.firmware_loaded:
                return False
            self.firmware_loaded = True
            for st in self.ifaces.values():   # rmmod/insmod restarts the radios with the driver defaults
                st.csi = None
                st.monitor = False
            return True

    # -- wl ----------------------------------------------------------------------------------------------------
    def wl_up(self, iface: str, up: bool = True) -> None:
        with self._lock:
            self.iface(iface).up = bool(up)

    def wl_radio(self, iface: str, on: bool) -> None:
        with self._lock:
            self.iface(iface).radio_on = bool(on)

    def wl_country(self, iface: str, code: str) -> None:
        if not (len(code) == 2 and code.isalpha() and code.isupper()) and code != "ALL":
            raise CommandError("wl: Bad Argument")
        with self._lock:
            self.iface(iface).country = code

    def wl_monitor(self, iface: str, on: bool) -> None:
        with self._lock:
            self.iface(iface).monitor = bool(on)

    def set_chanspec(self, iface: str, chanspec: int) -> int:
        """Tune a radio (``wl chanspec``); the chanspec must be valid and in the radio's band."""
        with self._lock:
            st = self.iface(iface)
            try:
                spec = decode_chanspec(chanspec)
            except BadChanspec:
                raise CommandError("wl: Bad Channel") from None
            if spec.band_ghz != st.band_ghz:
                raise CommandError("wl: Bad Channel")
            st.chanspec = int(chanspec)
            if st.csi is not None:
                st.csi = replace(st.csi, chanspec=int(chanspec))
            self._refresh_beacon()
            return st.chanspec

    def get_chanspec(self, iface: str) -> int:
        with self._lock:
            return self.iface(iface).chanspec

    def ifconfig(self, iface: str, up: bool) -> None:
        with self._lock:
            self._check()
            if iface not in self.ifaces:
                raise CommandError("ifconfig: SIOCGIFFLAGS: No such device")
            self.ifaces[iface].link_up = bool(up)

    def scan(self, iface: str) -> None:
        """``wl scan``: needs the radio up; leaves monitor mode and stops CSI collection (re-apply after)."""
        with self._lock:
            st = self.iface(iface)
            if not (st.up and st.radio_on):
                raise CommandError("wl: Not Up" if not st.up else "wl: Not Ready")
            st.scanned = True
            st.monitor = False
            if st.csi is not None:
                st.csi = replace(st.csi, collect=False)

    def scan_results(self, iface: str) -> list[ScanEntry]:
        with self._lock:
            st = self.iface(iface)
            if not st.scanned:
                return []
            band = st.band_ghz
        # a scan reports what the beacons of the last averaging interval gave: a scene-time grid, so that a scan
        # requested a few ms later (scheduling) reports the same RSSI and the same channel decision follows
        t_s = math.floor(self.sim_time() / SCAN_AVERAGING_S) * SCAN_AVERAGING_S
        return list(self.source.scan(self.router_id, band, t_s))

    # -- nexutil -----------------------------------------------------------------------------------------------
    def set_csi_params(self, iface: str, params: CsiParams) -> None:
        """nexutil ioctl 500: needs the nexmon firmware; tunes the radio to the struct's chanspec."""
        with self._lock:
            st = self.iface(iface)
            if not self.firmware_loaded:
                raise CommandError("nexutil: ioctl 500 failed: Unsupported (nexmon firmware not loaded)")
            self.set_chanspec(iface, params.chanspec)
            st.csi = params

    def get_csi_collect(self, iface: str) -> bool:
        with self._lock:
            if not self.firmware_loaded:
                raise CommandError("nexutil: ioctl 501 failed: Unsupported (nexmon firmware not loaded)")
            st = self.iface(iface)
            return bool(st.csi and st.csi.collect)

    # -- beacon (send.sh) --------------------------------------------------------------------------------------
    def beacon_start(self, iface: str, bw_mhz: int, nss: int, period_us: int, mac: str) -> None:
        if bw_mhz not in (20, 40, 80) or not 1 <= nss <= 4 or period_us < 1000:
            raise CommandError("send.sh: BW must be 20/40/80, NSS 1..4, PERIOD >= 1000 us")
        with self._lock:
            self.iface(iface)
            self.beacon_stop()
            self.beacon = Beacon(self.router_id, mac.lower(), self.ifaces[iface].chanspec, bw_mhz, nss, period_us,
                                 self.boots - 1)
            self._beacon_iface = iface
            self._refresh_beacon()

    def beacon_stop(self) -> int:
        """``killall send.sh``: the number of injector processes stopped (0 or 1)."""
        with self._lock:
            killed = int(self.beacon is not None)
            self.beacon = None
            if self.registry is not None:
                self.registry.withdraw(self.router_id)
            return killed

    def beacon_running(self) -> bool:
        with self._lock:
            return self.beacon is not None

    def _refresh_beacon(self) -> None:
        """Publish the beacon iff it can actually go on air (nexmon loaded for ioctl 505, radio up)."""
        if self.beacon is None or self.registry is None:
            return
        st = self.ifaces[self._beacon_iface]
        self.beacon = replace(self.beacon, chanspec=st.chanspec)
        if self.online and self.firmware_loaded and st.up and st.radio_on:
            self.registry.publish(self.beacon)
        else:
            self.registry.withdraw(self.router_id)

    # -- reboot ------------------------------------------------------------------------------------------------
    def reboot(self, delay_s: float = 0.2) -> None:
        """Go offline after ``delay_s`` (so the command can return), for ``reboot_s``; redraw offsets; boot."""
        with self._lock:
            self._check()
            if self._reboot_thread is not None and self._reboot_thread.is_alive():
                return
            self._reboot_thread = threading.Thread(target=self._do_reboot, args=(delay_s,), daemon=True,
                                                   name=f"reboot-{self.router_id}")
            self._reboot_thread.start()

    def _do_reboot(self, delay_s: float) -> None:
        time.sleep(delay_s)
        with self._lock:
            self.online = False
            self.beacon_stop()
        for cb in self.on_offline:
            cb()
        self.source.redraw_hardware(self.router_id)
        time.sleep(self.reboot_s)
        self._boot()
        with self._lock:
            self.online = True
        for cb in self.on_online:
            cb()

    def wait_online(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            t = self._reboot_thread
            if self.online and (t is None or not t.is_alive()):
                return True
            time.sleep(0.02)
        return False

    # -- misc --------------------------------------------------------------------------------------------------
    def uptime_s(self) -> float:
        self._check()
        return self._clock() - self.boot_time

    def get_boot_id(self) -> str:
        self._check()
        return self.boot_id

    def status(self) -> dict:
        """The whole state as JSON-able data (works while offline, for tests and the control socket)."""
        with self._lock:
            ifaces = {}
            for name, st in self.ifaces.items():
                d = asdict(st)
                d["csi"] = None if st.csi is None else {**asdict(st.csi), "macs": [m.hex(":") for m in st.csi.macs]}
                d["collecting"] = st.collecting
                ifaces[name] = d
            return {"router_id": self.router_id, "online": self.online, "boot_id": self.boot_id, "boots": self.boots,
                    "firmware_loaded": self.firmware_loaded, "ifaces": ifaces,
                    "beacon": None if self.beacon is None else asdict(self.beacon),
                    "hardware": self.source.hardware_state(self.router_id)}

    def emitted_datagrams(self, t0_s: float, t1_s: float, beacons: Sequence[Beacon] = ()) -> list[tuple[float, bytes]]:
        """``(t, payload)`` the firmware sends for what it hears in [t0, t1), over all collecting radios, after the
        WiROS hardware MAC filter (first two bytes of each entry)."""
        with self._lock:
            if not self.online:
                return []
            jobs = [st.csi for st in self.ifaces.values() if st.collecting]
        audible = [b for b in beacons if b.router_id != self.router_id]
        out: list[tuple[float, bytes]] = []
        for params in jobs:
            out.extend((t, p) for t, p in self.source.datagrams(self.router_id, params, t0_s, t1_s, audible)
                       if params.hardware_mac_pass(p[4:10]))
        out.sort(key=lambda x: x[0])
        return out


# ---------------------------------------------------------------------------------------------------------------
# Control socket: JSON lines over a Unix socket

API_METHODS = frozenset({
    "reload_firmware", "wl_up", "wl_radio", "wl_country", "wl_monitor", "set_chanspec", "get_chanspec", "ifconfig",
    "scan", "scan_results", "set_csi_params", "get_csi_collect", "beacon_start", "beacon_stop", "beacon_running",
    "reboot", "uptime_s", "get_boot_id", "status", "exec",
})


def _jsonable(value: Any) -> Any:
    if isinstance(value, list):
        return [_jsonable(v) for v in value]
    if isinstance(value, ScanEntry):
        return {"__scan__": asdict(value)}
    return value


def _from_json(value: Any) -> Any:
    if isinstance(value, list):
        return [_from_json(v) for v in value]
    if isinstance(value, dict) and "__scan__" in value:
        return ScanEntry(**value["__scan__"])
    if isinstance(value, dict) and "__csi_b64__" in value:
        return CsiParams.from_base64(value["__csi_b64__"])
    return value


class ControlServer:
    """Serves :data:`API_METHODS` of a router on a Unix socket: one JSON object per line each way.

    Request ``{"method": "set_chanspec", "params": {"iface": "eth6", "chanspec": 53403}}``; reply
    ``{"result": ...}`` or ``{"error": {"type": "CommandError", "message": "...", "rc": 1}}``. ``exec`` runs a whole
    command string through :mod:`wiros.sim.shell` in this process and returns ``{stdout, stderr, rc}``.
    """

    MAX_LINE = 65536

    def __init__(self, router: VirtualRouter, path: str | os.PathLike) -> None:
        self.router = router
        self.path = str(path)
        if os.path.exists(self.path):
            os.unlink(self.path)
        server = self

        class Handler(socketserver.StreamRequestHandler):
            timeout = 30

            def handle(self) -> None:
                while True:
                    try:
                        line = self.rfile.readline(server.MAX_LINE)
                    except OSError:
                        return
                    if not line:
                        return
                    reply = server.dispatch(line)
                    try:
                        self.wfile.write((json.dumps(reply) + "\n").encode())
                    except OSError:
                        return

        class Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
            daemon_threads = True

        self._server = Server(self.path, Handler)
        os.chmod(self.path, 0o600)
        self._thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.1},
                                        daemon=True, name="control")

    def start(self) -> "ControlServer":
        self._thread.start()
        return self

    def dispatch(self, line: bytes) -> dict:
        try:
            req = json.loads(line)
            method = req["method"]
            params = req.get("params") or {}
            if method not in API_METHODS or not isinstance(params, dict):
                raise ParameterError(f"unknown control method {method!r}")
            params = {str(k): _from_json(v) for k, v in params.items()}
            if method == "exec":
                from wiros.sim.shell import run_command
                res = run_command(str(params["command"]), self.router)
                return {"result": {"stdout": res.stdout, "stderr": res.stderr, "rc": res.rc}}
            return {"result": _jsonable(getattr(self.router, method)(**params))}
        except CommandError as exc:
            return {"error": {"type": "CommandError", "message": exc.message, "rc": exc.rc}}
        except RouterOffline as exc:
            return {"error": {"type": "RouterOffline", "message": str(exc), "rc": 255}}
        except (ValueError, KeyError, TypeError, WirosError) as exc:
            return {"error": {"type": "BadRequest", "message": str(exc), "rc": 2}}
        except Exception as exc:  # never let a request kill the control server
            return {"error": {"type": "InternalError", "message": f"virtual router: internal error: {exc!r}",
                              "rc": 1}}

    def close(self) -> None:
        self._server.shutdown()
        self._server.server_close()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass


# ---------------------------------------------------------------------------------------------------------------
# UDP emitter

EMIT_WINDOW_S = 0.25     # simulation seconds per simulator call: bounds the datagrams held in memory at once
LAG_REPORT_HIGH_S = 0.2  # scene seconds behind at which an emitter on a scene clock asks it to wait ...
LAG_REPORT_LOW_S = 0.05  # ... until it is this close again
MAX_LAG_S = 2.0          # wall seconds the emitter may fall behind the scene clock before it drops the backlog


class Emitter:
    """Sends the router's datagrams in (scaled) real time from ``(address, 5500)`` to a loopback destination.

    Every ``tick_s`` it emits what was heard since the last tick, asking the source for at most ``window_s``
    simulation seconds at a time, so the datagrams held at once stay bounded however far behind it is (issue #8:
    one call for a whole multi-second backlog kept every payload of it alive). A backlog longer than ``max_lag_s``
    wall seconds (a CPU-starved machine) is dropped, like firmware whose host cannot keep up: emission resumes at
    the scene clock and ``skipped_s`` counts the simulation seconds never sent (``skips`` the events).
    """

    def __init__(self, router: VirtualRouter, address: str, dest: tuple[str, int], *, epoch_unix_s: float,
                 time_scale: float = 1.0, tick_s: float = 0.02, registry: BeaconRegistry | None = None,
                 window_s: float = EMIT_WINDOW_S, max_lag_s: float = MAX_LAG_S,
                 sim_clock: SimClock | None = None) -> None:
        self.router = router
        self.address = require_loopback(address, "router address")
        self.dest = (require_loopback(dest[0], "UDP destination"), int(dest[1]))
        if not 0 < time_scale <= 100:
            raise ParameterError(f"time scale {time_scale} not in (0, 100]")
        if not 0 < window_s <= 10 or not 0 < max_lag_s <= 600:
            raise ParameterError(f"emit window {window_s} s not in (0, 10] or max lag {max_lag_s} s not in (0, 600]")
        self.time_scale = float(time_scale)
        self.epoch = float(epoch_unix_s)
        self.tick_s = float(tick_s)
        self.window_s = float(window_s)
        self.max_lag_s = float(max_lag_s)
        self.registry = registry
        self.sim_clock = sim_clock           # a scene clock (the demo's, which can pause) instead of the epoch
        self.sent = 0
        self.skipped_s = 0.0
        self.skips = 0
        self.lag_s = 0.0                     # simulation seconds behind the scene clock at the last tick
        self._behind = False
        self._stop = threading.Event()
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((self.address, NEXMON_PORT))
        self._thread = threading.Thread(target=self._run, daemon=True, name="emitter")

    def sim_time(self) -> float:
        if self.sim_clock is not None:
            return self.sim_clock.now_s()
        return (time.time() - self.epoch) * self.time_scale

    def start(self) -> "Emitter":
        self._thread.start()
        return self

    def _run(self) -> None:
        t0 = self.sim_time()
        beacons: list[Beacon] = []
        next_poll = 0.0
        while not self._stop.wait(self.tick_s):
            now = self.sim_time()
            if self.registry is not None and time.monotonic() >= next_poll:
                beacons = self.registry.beacons(exclude=self.router.router_id)
                next_poll = time.monotonic() + 0.1
            self.lag_s = now - t0
            self._report_lag()
            if self.lag_s > self.max_lag_s * self.time_scale:
                self.skipped_s += self.lag_s
                self.skips += 1
                print(f"virtual_router {self.router.router_id}: {self.lag_s:.1f} s behind the scene clock, "
                      f"dropped that backlog ({self.skips} times, {self.skipped_s:.1f} s so far)", file=sys.stderr)
                t0 = now
            # bounded: (now - t0) / window_s <= max_lag_s * time_scale / window_s calls
            while t0 < now and not self._stop.is_set():
                t1 = min(now, t0 + self.window_s)
                self._emit(t0, t1, beacons)
                t0 = t1

    def _report_lag(self) -> None:
        """On a scene clock, tell it (``<registry>/lag.<router_id>``) while this emitter is behind: the clock pauses
        until it caught up, so frames leave at their scene time (CSI nodes stamp them when they arrive)."""
        if self.sim_clock is None or self.registry is None:
            return
        behind = self.lag_s > LAG_REPORT_HIGH_S or (self._behind and self.lag_s > LAG_REPORT_LOW_S)
        if behind != self._behind:
            self._behind = behind
            path = self.registry.dir / f"lag.{self.router.router_id}"
            if behind:
                tmp = path.with_name(f".{path.name}.tmp")
                tmp.write_text(f"{self.lag_s:.3f}")
                os.replace(tmp, path)
            else:
                path.unlink(missing_ok=True)

    def _emit(self, t0: float, t1: float, beacons: Sequence[Beacon]) -> None:
        try:
            payloads = self.router.emitted_datagrams(t0, t1, beacons)
        except Exception as exc:  # a simulator failure must not kill the router silently
            print(f"virtual_router {self.router.router_id}: simulator error: {exc!r}", file=sys.stderr)
            return
        for _, p in payloads:
            try:
                self.sock.sendto(p, self.dest)
                self.sent += 1
            except OSError:
                pass

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        self.sock.close()


# ---------------------------------------------------------------------------------------------------------------
# The process

@dataclass
class RouterProcessConfig:
    """Everything the ``virtual_router`` process needs (CLI flags or a YAML file with these keys)."""

    router_id: str
    address: str = "127.0.0.2"
    udp_dest: str = "127.0.0.1:5500"
    scene: str | None = None
    seed: int = 0
    time_scale: float = 1.0
    ssh: str = "paramiko"              # "sshd", "paramiko" or "none"
    ssh_port: int = 2222
    ssh_user: str = "admin"
    ssh_password: str | None = None
    control: str | None = None
    state_dir: str | None = None
    registry: str | None = None
    reboot_s: float = 3.0
    source: str = "simulator"
    extra: dict = field(default_factory=dict)

    def validate(self) -> None:
        require_loopback(self.address, "router address")
        parse_hostport(self.udp_dest, "UDP destination")
        if self.ssh not in ("sshd", "paramiko", "none"):
            raise ParameterError(f"ssh mode {self.ssh!r} not one of sshd, paramiko, none")
        if not 0 < int(self.ssh_port) < 65536:
            raise ParameterError(f"SSH port {self.ssh_port} out of range")


class RouterProcess:
    """A running virtual router: state, control socket, UDP emitter and SSH server. ``close()`` stops all."""

    def __init__(self, cfg: RouterProcessConfig) -> None:
        cfg.validate()
        self.cfg = cfg
        import tempfile
        self.state_dir = Path(cfg.state_dir or tempfile.mkdtemp(prefix=f"wiros-router-{cfg.router_id}-"))
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.registry = BeaconRegistry(cfg.registry or default_registry_dir(cfg.scene))
        source = load_source(cfg.source, cfg.scene, cfg.seed)
        self.router = VirtualRouter(cfg.router_id, source, registry=self.registry, reboot_s=cfg.reboot_s)
        self.control_path = cfg.control or str(self.state_dir / "control.sock")
        self._closers: list[Callable[[], None]] = []
        try:
            self.control = ControlServer(self.router, self.control_path).start()
            self._closers.append(self.control.close)
            self.emitter = Emitter(self.router, cfg.address, parse_hostport(cfg.udp_dest, "UDP destination"),
                                   epoch_unix_s=self.registry.epoch(), time_scale=cfg.time_scale,
                                   registry=self.registry, sim_clock=SimClock.find(self.registry.dir)).start()
            self._closers.append(self.emitter.close)
            self.router.sim_time = self.emitter.sim_time
            self.ssh = self._start_ssh()
        except BaseException:
            self.close()
            raise

    def _start_ssh(self):
        cfg = self.cfg
        if cfg.ssh == "none":
            return None
        if cfg.ssh == "sshd":
            from wiros.sim.sshd import SshdServer
            server = SshdServer(self.state_dir / "ssh", cfg.address, cfg.ssh_port, self.control_path)
        else:
            from wiros.sim.ssh_server import ParamikoRouterServer
            server = ParamikoRouterServer(self.router, cfg.address, cfg.ssh_port, self.state_dir / "ssh",
                                          user=cfg.ssh_user, password=cfg.ssh_password)
        server.start()
        self._closers.append(server.stop)
        self.router.on_offline.append(server.stop)
        self.router.on_online.append(server.start)
        return server

    def info(self) -> dict:
        """Connection details (what a test or the CSI node needs), also written to ``state_dir/info.json``."""
        d = {"router_id": self.cfg.router_id, "address": self.cfg.address, "udp_dest": self.cfg.udp_dest,
             "control": self.control_path, "pid": os.getpid(), "ssh": self.cfg.ssh}
        if self.ssh is not None:
            d.update(self.ssh.info())
        return d

    def close(self) -> None:
        self.router.on_online.clear()
        while self._closers:
            try:
                self._closers.pop()()
            except Exception as exc:  # keep closing the rest
                print(f"virtual_router: error while closing: {exc!r}", file=sys.stderr)
        self.registry.withdraw(self.cfg.router_id)


def _load_yaml_config(path: str) -> dict:
    import yaml
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, yaml.YAMLError) as exc:
        from wiros.errors import InputFileError
        raise InputFileError(path, f"cannot read router config: {exc}") from None
    if not isinstance(data, dict):
        from wiros.errors import InputFileError
        raise InputFileError(path, "router config must be a mapping")
    return data


def config_from_args(args: argparse.Namespace) -> RouterProcessConfig:
    data: dict = _load_yaml_config(args.config) if getattr(args, "config", None) else {}
    for key in ("router_id", "scene", "address", "udp_dest", "time_scale", "seed", "ssh", "ssh_port", "ssh_user",
                "ssh_password", "control", "state_dir", "registry", "reboot_s", "source"):
        value = getattr(args, key, None)
        if value is not None:
            data[key] = value
    if not data.get("router_id"):
        raise ParameterError("a router id is needed (--id or router_id in the config)")
    known = set(RouterProcessConfig.__dataclass_fields__) - {"extra"}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ParameterError(f"unknown router option(s): {', '.join(unknown)}")
    return RouterProcessConfig(**data)


def serve(cfg: RouterProcessConfig, ready: Callable[[dict], None] | None = None) -> int:
    """Run a router until SIGTERM/SIGINT; prints one JSON line of :meth:`RouterProcess.info` when ready."""
    stop = threading.Event()

    def on_signal(signum, frame) -> None:
        stop.set()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGTERM, signal.SIGINT)}
    proc = RouterProcess(cfg)
    try:
        info = proc.info()
        (proc.state_dir / "info.json").write_text(json.dumps(info))
        if ready is not None:
            ready(info)
        else:
            print(json.dumps(info), flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        proc.close()
        for s, h in old.items():
            signal.signal(s, h)
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="virtual_router", description="A simulated nexmon RT-AC86U on loopback.")
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return serve(config_from_args(args))
    except WirosError as exc:
        print(f"virtual_router: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
