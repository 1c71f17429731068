"""``wiros sim`` output: run a scene for a duration and write captures, poses, odometry, arrays and ground truth.

Output directory layout:

- ``capture_<rx_id>.pcap`` per recorded receiver (its datagrams, source IP = rx_id) and ``capture.pcap`` (a copy of
  the first recorded receiver's, normally the robot's); ``captures.yaml`` lists them with receiver id and tuning;
- ``poses.csv`` / ``odom.csv``: ``t,x,y,yaw`` ground truth and wheel odometry of the first robot (yaw in rad);
- ``array_<radio id>.yaml`` per receiver (``ArrayGeometry.to_yaml``);
- ``aps.yaml``: ``aps: [{id, rx_id, mac, position: [x, y], yaw_deg, array}]``;
- ``truth.yaml``: every radio (kind, mac, rx_id, position or trajectory, channel) and the true per-chain offsets
  ``offsets: [{rx_id, radio, channel, bw_mhz, phase_rad, delay_s, drift_rad_s}]`` of every recorded tuning;
- ``truth_<rx_id>.csv``: per frame ``t,tx_mac,seq,aoa_rad,aod_rad,distance_m`` (LoS geometry);
- ``bearings_model_<rx_id>.csv`` (only with ``bearing_errors``): the truth AoAs with a real-data bearing error model's
  errors, in the bearings CSV format (:func:`wiros.sim.model_bearings.write_model_bearings`).

rx_id mapping (loopback virtual routers): AP i -> 127.0.1.i, robot j -> 127.0.0.(j+2), unless the scene says otherwise.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from wiros.csi.pcap import write_pcap
from wiros.errors import ParameterError
from wiros.sim.engine import Simulator
from wiros.sim.motion import write_pose_csv
from wiros.sim.scene import Scene

WINDOW_S = 0.5


def generate(scene: Scene | str, out_dir: str | Path, *, duration_s: float = 20.0, seed: int = 0,
             progress: bool = False, bearing_errors: str | Path | None = None) -> dict:
    """Simulate ``scene`` for ``duration_s`` and write the output directory; returns a summary dict.

    ``bearing_errors``: ``'wiros_real'`` or a model YAML path; also writes ``bearings_model_<rx_id>.csv``."""
    if not 0 < duration_s <= 24 * 3600:
        raise ParameterError(f"duration must be in (0, 86400] s, got {duration_s}")
    if not isinstance(scene, Scene):
        scene = Scene.load(scene)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    error_model = None
    if bearing_errors is not None:
        from wiros.sim.bearing_errors import BearingErrorModel
        from wiros.sim.model_bearings import write_model_bearings
        error_model = BearingErrorModel.resolve(bearing_errors)
    sim = Simulator(scene, seed=seed, duration_s=duration_s)
    cap = scene.capture or {}
    receivers = [sim.radio(r) for r in cap.get("receivers", [r.id for r in scene.receivers])]
    for rid, tun in (cap.get("tuning") or {}).items():
        sim.tune(rid, int(tun["channel"]), int(tun["bw_mhz"]))
    windows = np.arange(0.0, duration_s, WINDOW_S)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(windows) * len(receivers), desc=f"sim {scene.name}", unit="win")
    captures: list[dict[str, Any]] = []
    offsets: list[dict[str, Any]] = []
    n_frames: dict[str, int] = {}
    for r in receivers:
        records: list[tuple[float, bytes]] = []
        truth_rows = []
        for w0 in windows:
            w1 = min(w0 + WINDOW_S, duration_s)
            records.extend(sim.datagrams(r.id, w0, w1))
            for t, tx_id, seq in sim.transmissions(w0, w1):
                if sim.hears(r.id, tx_id):
                    g = sim.ground_truth(r.id, tx_id, t)
                    truth_rows.append((t, sim.radio(tx_id).mac, seq, g.aoa_rad, g.aod_rad, g.distance_m))
            if bar is not None:
                bar.update(1)
        assert r.rx_id is not None, f"capture receiver {r.id} has an rx_id"
        name = f"capture_{r.rx_id}.pcap"
        write_pcap(out / name, records, src_ip=r.rx_id)
        with (out / f"truth_{r.rx_id}.csv").open("w") as f:
            f.write("t,tx_mac,seq,aoa_rad,aod_rad,distance_m\n")
            for row in truth_rows:
                f.write(f"{row[0]:.6f},{row[1]},{row[2]},{row[3]:.9f},{row[4]:.9f},{row[5]:.6f}\n")
        tun = sim.tuning(r.id)
        if error_model is not None:
            tracks = {b.mac: (sim.trajectory(b.id).t, sim.trajectory(b.id).poses[:, :2]) for b in scene.robots}
            write_model_bearings(out / f"bearings_model_{r.rx_id}.csv", truth_rows, rx_id=r.rx_id,
                                 chan=tun.centre_channel, bw_mhz=tun.bw_mhz, linear=r.array.is_y_axis_linear,
                                 model=error_model, seed=seed, trajectories=tracks,
                                 receiver_trajectory=tracks.get(r.mac))
        captures.append({"rx_id": r.rx_id, "radio": r.id, "file": name, "channel": tun.channel,
                         "bw_mhz": tun.bw_mhz, "centre_channel": tun.centre_channel, "datagrams": len(records),
                         "frames": len(truth_rows)})
        n_frames[r.rx_id] = len(truth_rows)
        off = sim.true_offsets(r.id, tun.channel, tun.bw_mhz)
        offsets.append({"rx_id": r.rx_id, "radio": r.id, "channel": tun.channel, "bw_mhz": tun.bw_mhz,
                        **off.to_dict()})
        r.array.to_yaml(out / f"array_{r.id}.yaml")
    if bar is not None:
        bar.close()
    if captures:
        shutil.copyfile(out / captures[0]["file"], out / "capture.pcap")
    (out / "captures.yaml").write_text(yaml.safe_dump({"scene": scene.name, "seed": seed, "duration_s": duration_s,
                                                       "captures": captures}, sort_keys=False))
    if scene.robots:
        robot = scene.robots[0]
        traj, odom = sim.trajectory(robot.id), sim.odometry(robot.id)
        write_pose_csv(out / "poses.csv", traj.t, traj.poses)
        write_pose_csv(out / "odom.csv", odom.t, odom.poses)
    aps = [{"id": a.id, "rx_id": a.rx_id, "mac": a.mac, "position": [a.pose[0], a.pose[1]], "yaw_deg": a.pose[2],
            "array": a.array.name} for a in scene.aps]
    (out / "aps.yaml").write_text(yaml.safe_dump({"aps": aps}, sort_keys=False))
    radios = []
    for r in scene.radios:
        entry: dict[str, Any] = {"id": r.id, "kind": r.kind, "mac": r.mac, "rx_id": r.rx_id, "array": r.array.name,
                 "channel": r.channel, "bw_mhz": r.bw_mhz, "tx_power_dbm": r.tx_power_dbm, "rate_hz": r.rate_hz}
        if r.is_mobile:
            entry["trajectory"] = "poses.csv" if r is scene.robots[0] else None
        else:
            entry["position"] = [r.pose[0], r.pose[1]]
            entry["yaw_deg"] = r.pose[2]
        radios.append(entry)
    (out / "truth.yaml").write_text(yaml.safe_dump({"scene": scene.name, "seed": seed, "radios": radios,
                                                    "offsets": offsets}, sort_keys=False))
    return {"scene": scene.name, "out": str(out), "frames": n_frames}


__all__ = ["generate"]
