"""The floor plan and ground truth of a simulated scene, for the view (:class:`wiros.view.state.Truth`).

Message stamps are ``epoch + simulated time`` in the demo; the epoch comes from ``--epoch`` or from the demo's
registry (``epoch.json``, written when the scene clock starts), read lazily until it appears. The demo's kidnap
(``ROBOT,AT_S,SHIFT_S``) is applied like the routers and the odometry publisher apply it, so the truth jumps with it.
"""

from __future__ import annotations

import math
from pathlib import Path

from wiros.errors import ParameterError


class EpochSource:
    """The epoch of the scene's stamps: a fixed value, or read from a demo registry once it exists."""

    def __init__(self, epoch_s: float | None = None, registry: str | Path | None = None) -> None:
        self._epoch = epoch_s
        self._registry = Path(registry) if registry is not None else None

    def __call__(self) -> float | None:
        if self._epoch is None and self._registry is not None:
            from wiros.demo.clock import read_epoch
            self._epoch = read_epoch(self._registry)
        return self._epoch


class SceneTruth:
    """A scene's walls, true AP/device positions and robot trajectory (``robot``: the first robot by default)."""

    def __init__(self, scene: str | Path, *, seed: int = 0, epoch: EpochSource | None = None,
                 kidnap: str | None = None, robot: str | None = None) -> None:
        from wiros.demo.scenario import KidnapSpec, apply_kidnap
        from wiros.sim import Scene, Simulator

        self.scene = Scene.load(scene)
        if not self.scene.robots and robot is None:
            self.robot = None
        else:
            self.robot = robot or self.scene.robots[0].id
        self.sim = Simulator(self.scene, seed=seed)
        if kidnap:
            try:
                spec = KidnapSpec.from_env(kidnap)
            except ValueError as exc:
                raise ParameterError(f"--kidnap {kidnap!r}: expected ROBOT,AT_S,SHIFT_S") from exc
            apply_kidnap(self.sim, spec)
        self.epoch = epoch or EpochSource()

    def floor(self) -> dict:
        """Walls and obstacles as segments, the true APs (pose) and devices (position), the robots' ids."""
        seg = [[round(float(v), 3) for v in (*w.p0, *w.p1)] for w in self.scene.walls]
        obs = [[round(float(v), 3) for v in (*w.p0, *w.p1)] for w in self.scene.obstacles]
        return {"name": self.scene.name, "walls": seg, "obstacles": obs,
                "aps": [{"id": r.id, "rx_id": r.rx_id, "x": float(r.pose[0]), "y": float(r.pose[1]),
                         "yaw": math.radians(float(r.pose[2]))} for r in self.scene.aps],
                "devices": [{"id": r.id, "mac": r.mac, "x": float(r.pose[0]), "y": float(r.pose[1])}
                            for r in self.scene.devices],
                "robots": [r.id for r in self.scene.robots]}

    def robot_pose(self, t_stamp_s: float) -> tuple[float, float, float] | None:
        """The true pose of the robot at a stamp (None before the epoch is known or without a robot)."""
        epoch = self.epoch()
        if epoch is None or self.robot is None:
            return None
        p = self.sim.trajectory(self.robot).pose_at(t_stamp_s - epoch)
        return float(p[0]), float(p[1]), float(p[2])

    def receiver(self, rx_id: str) -> tuple[str, float, float, float] | None:
        """A receiver by rx_id or id: ``("ap", x, y, yaw)`` or ``("robot", 0, 0, mount_yaw)``; None if unknown."""
        try:
            r = self.scene.radio(rx_id)
        except Exception:  # noqa: BLE001 - any lookup failure means "not a radio of this scene"
            return None
        if r.is_mobile:
            return "robot", 0.0, 0.0, math.radians(float(r.mount_yaw_deg))
        return "ap", float(r.pose[0]), float(r.pose[1]), math.radians(float(r.pose[2]))


__all__ = ["EpochSource", "SceneTruth"]
