"""Simulated verification datasets (for tests, docs and trying ``wiros verify`` without hardware).

- :func:`calibration_resets`: calibration and test runs of the ``calibration`` scene on several channels, with router
  resets in between (``Simulator.reset`` re-draws the per-chain offsets), as pcaps plus poses and a manifest;
- :func:`enterprise_drive`: one pass down the ``enterprise`` corridor with the receiver retuned by
  :class:`wiros.csi.switching.ChannelSwitchPolicy` on simulated scans and frame RSSI, written as a rosbag2 of
  ``rf_msgs/Wifi``; the receiver hears nothing for ``retune_s`` after each switch request (the router's
  reconfiguration).

Both return their ground truth (true offsets, switch times) so that tests can check the report against it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from wiros.csi.frames import Frame
from wiros.csi.pcap import write_pcap
from wiros.sim.engine import Simulator
from wiros.sim.frames import frame_from_sim  # noqa: F401  (used here and re-exported)
from wiros.sim.motion import write_pose_csv
from wiros.sim.scene import Scene

WINDOW_S = 0.5


def _write_capture(sim: Simulator, receiver: str, path: Path, t0: float, t1: float) -> int:
    records = []
    for w0 in np.arange(t0, t1, WINDOW_S):
        records.extend(sim.datagrams(receiver, float(w0), float(min(w0 + WINDOW_S, t1))))
    rx_id = sim.radio(receiver).rx_id
    assert rx_id is not None, f"receiver {receiver} has an rx_id"
    write_pcap(path, records, src_ip=rx_id)
    return len(records)


def calibration_resets(out_dir: str | Path, *, channels: tuple[int, ...] = (36, 52, 100), resets: int = 2,
                       run_s: float = 4.0, rate_hz: float = 25.0, bw_mhz: int = 80, seed: int = 3) -> dict:
    """Calibration then test run (``run_s`` each) per channel and reset; writes ``cal_ch<C>_r<K>.pcap``,
    ``test_ch<C>_r<K>.pcap``, ``poses.csv``, ``array.yaml`` and ``runs.yaml``. Returns the truth dict."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = Scene.load("calibration")
    total = 2 * run_s * len(channels) * resets + 1.0
    sim = Simulator(scene, seed=seed, duration_s=total)
    robot, beacon = "robot", "beacon"
    runs, offsets = [], []
    t = 0.0
    for k in range(resets):
        if k:
            sim.reset(robot)
        for ch in channels:
            sim.tune(robot, ch, bw_mhz)
            sim.set_transmit(beacon, rate_hz, channel=ch, bw_mhz=bw_mhz)
            for role in ("calibration", "test"):
                name = f"{'cal' if role == 'calibration' else 'test'}_ch{ch}_r{k}.pcap"
                _write_capture(sim, robot, out / name, t, t + run_s)
                runs.append({"file": name, "role": role, "reset": k})
                t += run_s
            off = sim.true_offsets(robot, ch, bw_mhz)
            offsets.append({"channel": ch, "centre_channel": sim.tuning(robot).centre_channel, "reset": k,
                            **off.to_dict()})
    traj = sim.trajectory(robot)
    write_pose_csv(out / "poses.csv", traj.t, traj.poses)
    sim.radio(robot).array.to_yaml(out / "array.yaml")
    tx = [float(v) for v in sim.radio(beacon).pose[:2]]
    manifest = {"array": "array.yaml", "poses": "poses.csv", "tx": tx, "mac": sim.radio(beacon).mac, "runs": runs}
    (out / "runs.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    return {"manifest": out / "runs.yaml", "offsets": offsets, "tx": tx, "runs": runs}


def enterprise_drive(out_dir: str | Path, *, duration_s: float = 47.0, retune_s: float = 0.3, scan_period_s: float = 1.5,
                     seed: int = 0, margin_db: float = 4.0, min_dwell_s: float = 2.0) -> dict:
    """One pass down the ``enterprise`` corridor with automatic switching; writes ``drive.mcap``, ``poses.csv``,
    ``aps.yaml``, ``array.yaml``. Returns the truth: the switches made (request time, channels, target AP)."""
    from wiros.csi import bag
    from wiros.csi.scanner import AccessPoint
    from wiros.csi.switching import ChannelSwitchPolicy, SwitchConfig

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    scene = Scene.load("enterprise")
    sim = Simulator(scene, seed=seed, duration_s=duration_s + 1.0)
    robot = "robot"
    policy = ChannelSwitchPolicy(SwitchConfig(margin_db=margin_db, min_dwell_s=min_dwell_s, stale_after_s=6.0))
    frames: list[Frame] = []
    switches = []
    next_scan = 0.0
    t = 0.0
    resume = 0.0                                      # no CSI before this (retuning)
    while t < duration_s:
        if t >= next_scan:
            aps = [AccessPoint(s.bssid.lower(), s.channel, s.bw_mhz, s.rssi_dbm, s.ssid) for s in sim.scan(robot, t)]
            policy.observe_scan(aps, t)
            next_scan = t + scan_period_s
        decision = policy.decide(t)
        if decision is not None:
            policy.commit(decision, t)
            if sim.tuning(robot).channel != decision.to_channel:
                sim.tune(robot, decision.to_channel, decision.bw_mhz)
                resume = t + retune_s
                switches.append({"t_request": t, "from_channel": decision.from_channel,
                                 "to_channel": decision.to_channel, "target_mac": decision.target.mac,
                                 "reason": decision.reason})
        t1 = min(t + WINDOW_S, duration_s)
        if t1 > resume:
            for f in sim.frames(robot, max(t, resume), t1):
                policy.observe_frame(f.tx_mac.lower(), f.rssi_dbm, f.t)
                frames.append(frame_from_sim(f))
        t = t1
    bag.write_frames(out / "drive.mcap", frames, overwrite=True)
    traj = sim.trajectory(robot)
    write_pose_csv(out / "poses.csv", traj.t, traj.poses)
    sim.radio(robot).array.to_yaml(out / "array.yaml")
    aps_doc = [{"id": a.id, "mac": a.mac, "position": [a.pose[0], a.pose[1]], "channel": a.channel}
               for a in scene.aps]
    (out / "aps.yaml").write_text(yaml.safe_dump({"aps": aps_doc}, sort_keys=False))
    return {"bag": out / "drive.mcap", "switches": switches, "n_frames": len(frames),
            "frame_t": np.array([f.t for f in frames]), "frame_chan": np.array([f.chan for f in frames])}


__all__ = ["calibration_resets", "enterprise_drive", "frame_from_sim"]
