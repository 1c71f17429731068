"""The state of a virtual nexmon RT-AC86U and the typed operations of its tools.

:class:`VirtualRouter` holds what a real router running WiROS' nexmon build holds: whether the firmware was loaded
this boot, per-interface radio state (``eth6`` 5 GHz, ``eth5`` 2.4 GHz: up, radio, country, monitor, link, chanspec),
the CSI parameters of nexmon ioctl 500 (:class:`CsiParams`, the 34-byte ``makecsiparams`` struct), the beacon
injector of ``send.sh`` and a boot id. Its methods are the typed operations behind the router's command line; the
command strings themselves are interpreted by :mod:`wiros.sim.shell`, which calls these methods either directly
(in-process) or through the control socket (:mod:`wiros.sim.control`).

What the router hears comes from a :class:`CsiSource` (the channel simulator, adapted by
:class:`wiros.sim.router_source.SimulatorSource`); :meth:`VirtualRouter.emitted_datagrams` applies the firmware's
filters (collect flag, the WiROS hardware MAC filter on the first two bytes of each entry, core/stream masks) to it.
"""

from __future__ import annotations

import base64
import binascii
import math
import struct
import threading
import time
import uuid
from dataclasses import asdict, dataclass, replace
from typing import Callable, Protocol, Sequence

from wiros.csi.channels import decode_chanspec, encode_chanspec
from wiros.csi.errors import BadChanspec
from wiros.errors import ParameterError
from wiros.sim.beacons import Beacon, BeaconRegistry
from wiros.sim.errors import CommandError, RouterOffline

IFACES = {"eth6": 5.0, "eth5": 2.4}           # interface -> band (GHz)
DEFAULT_CHANSPEC = {"eth6": encode_chanspec(36, 80), "eth5": encode_chanspec(6, 20)}
CSI_PARAMS_BYTES = 34
MAX_MAC_FILTERS = 4
_CSI_STRUCT = struct.Struct("<HBBBBH24sH")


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
        """The 34 bytes nexutil passes to ioctl 500."""
        macs = b"".join(self.macs).ljust(24, b"\0")
        return _CSI_STRUCT.pack(self.chanspec, int(self.collect), (self.nss_mask << 4) | self.core_mask,
                                int(self.use_pkt_filter), self.first_pkt_byte, len(self.macs), macs, self.delay_us)

    def to_base64(self) -> str:
        """The struct as ``makecsiparams`` prints it (the ``nexutil -v`` argument)."""
        return base64.b64encode(self.pack()).decode("ascii")

    @classmethod
    def unpack(cls, data: bytes) -> "CsiParams":
        """Parse the 34-byte struct; raises :class:`ParameterError` on a bad length or filter count."""
        if len(data) != CSI_PARAMS_BYTES:
            raise ParameterError(f"CSI parameter struct is {CSI_PARAMS_BYTES} bytes, got {len(data)}")
        chanspec, collect, masks, use_filter, first, n_mac, macs, delay = _CSI_STRUCT.unpack(data)
        if n_mac > MAX_MAC_FILTERS:
            raise ParameterError(f"n_mac_addr {n_mac} > {MAX_MAC_FILTERS}")
        entries = tuple(macs[6 * i:6 * i + 6] for i in range(n_mac))
        return cls(chanspec, bool(collect), masks & 0xF, masks >> 4, bool(use_filter), first, entries, delay)

    @classmethod
    def from_base64(cls, text: str) -> "CsiParams":
        """Parse ``makecsiparams`` output; raises :class:`ParameterError`."""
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
# Interface state, scan entries, the CSI source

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


# ---------------------------------------------------------------------------------------------------------------
# The router

SCAN_AVERAGING_S = 0.5   # scene seconds a scan result stands for (RSSI evaluated at the start of the interval)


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
            jobs = [st.csi for st in self.ifaces.values() if st.collecting and st.csi is not None]
        audible = [b for b in beacons if b.router_id != self.router_id]
        out: list[tuple[float, bytes]] = []
        for params in jobs:
            out.extend((t, p) for t, p in self.source.datagrams(self.router_id, params, t0_s, t1_s, audible)
                       if params.hardware_mac_pass(p[4:10]))
        out.sort(key=lambda x: x[0])
        return out

