"""The channel simulator as a virtual router's :class:`~wiros.sim.router_state.CsiSource`.

:class:`SimulatorSource` feeds one router the frames of :class:`wiros.sim.engine.Simulator` (every router process
runs its own simulator of the same scene and seed), with other routers' beacons as extra transmitters;
:func:`load_source` picks it, or a ``MODULE:CALLABLE`` source, for the router process.
"""

from __future__ import annotations

import importlib
import threading
from typing import Any, Sequence

from wiros.csi.channels import decode_chanspec, encode_chanspec
from wiros.errors import ParameterError, WirosError
from wiros.sim.beacons import Beacon
from wiros.sim.router_state import CsiParams, CsiSource, ScanEntry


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
    return getattr(importlib.import_module(module_name), attr)(scene=scene, seed=seed)

