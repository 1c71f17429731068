"""Channel simulator and virtual routers: scenes, image-source multipath, hardware impairments, nexmon encoding.

The core API (no ROS needed)::

    from wiros.sim import Scene, Simulator
    sim = Simulator(Scene.load("kidnapped"), seed=1)
    frames = sim.frames("robot", 0.0, 1.0)           # SimFrame list: t, tx_mac, csi[nfft, n_rx, n_streams], rssi, seq
    payloads = sim.datagrams("127.0.0.2", 0.0, 1.0)  # (t, nexmon bcm4366c0 payload) for a virtual router
    truth = sim.ground_truth("robot", "ap1", 0.5)     # true AoA/AoD/poses/paths

Modules: :mod:`~wiros.sim.channel` (paths -> CSI), :mod:`~wiros.sim.multipath` (image-source tracing),
:mod:`~wiros.sim.scene`, :mod:`~wiros.sim.impairments`, :mod:`~wiros.sim.motion`, :mod:`~wiros.sim.encoding`,
:mod:`~wiros.sim.engine` (with its value types in :mod:`~wiros.sim.engine_types`), :mod:`~wiros.sim.crb`,
:mod:`~wiros.sim.scenarios` (``wiros sim`` output); the real-error bearing model :mod:`~wiros.sim.bearing_errors`
(its recording :mod:`~wiros.sim.wiros_recording`, fit :mod:`~wiros.sim.error_model_fit` and CSV writer
:mod:`~wiros.sim.model_bearings`).

The virtual router (a simulated nexmon RT-AC86U on loopback): :mod:`~wiros.sim.router` (the process and its
emitter), :mod:`~wiros.sim.router_state`, :mod:`~wiros.sim.router_source`, :mod:`~wiros.sim.beacons`,
:mod:`~wiros.sim.control`, :mod:`~wiros.sim.shell`, and SSH in :mod:`~wiros.sim.sshd` / :mod:`~wiros.sim.ssh_server`.
"""

import importlib

# exported lazily (PEP 562): importing a leaf such as wiros.sim.router_args must not load the simulator
_EXPORTS = {
    "PathArrays": "channel", "PropagationPath": "channel", "channel_matrix": "channel", "csi_from_paths": "channel",
    "GroundTruth": "engine_types", "ScanResult": "engine_types", "SimFrame": "engine_types", "Simulator": "engine",
    "Tuning": "engine_types",
    "SceneError": "errors", "SimError": "errors", "UnknownNode": "errors",
    "ChainOffsets": "impairments", "ImpairmentConfig": "impairments", "Impairments": "impairments",
    "Radio": "scene", "Scene": "scene", "Wall": "scene", "available_scenes": "scene",
}


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'wiros.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(f"wiros.sim.{module}"), name)


__all__ = ["ChainOffsets", "GroundTruth", "ImpairmentConfig", "Impairments", "PathArrays", "PropagationPath", "Radio",
           "ScanResult", "Scene", "SceneError", "SimError", "SimFrame", "Simulator", "Tuning", "UnknownNode", "Wall",
           "available_scenes", "channel_matrix", "csi_from_paths"]
