"""How an antenna array is mounted on its carrier (robot body or AP).

An :class:`ArrayMount` is the pose of the array frame in the carrier's body frame: a yaw offset (the array's +x axis
relative to the body +x axis) and a lever arm (array centre in the body frame). Local bearings are measured in the
array frame (:mod:`wiros.convention`); factors relate them to body poses through this mount.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np


@dataclass(frozen=True)
class ArrayMount:
    """Array frame in the body frame: ``yaw_offset_rad`` and ``lever_arm_m = (x, y)`` metres."""

    yaw_offset_rad: float = 0.0
    lever_arm_m: tuple[float, float] = (0.0, 0.0)

    @property
    def has_lever_arm(self) -> bool:
        return bool(np.hypot(*self.lever_arm_m) > 0.0)

    def pose2(self) -> gtsam.Pose2:
        """The mount as a Pose2 (body_T_array)."""
        return gtsam.Pose2(float(self.lever_arm_m[0]), float(self.lever_arm_m[1]), float(self.yaw_offset_rad))

    @classmethod
    def from_dict(cls, data: dict | None) -> "ArrayMount":
        """``{yaw_offset_deg: .., lever_arm_m: [x, y]}`` (both optional) -> ArrayMount."""
        data = data or {}
        lever = data.get("lever_arm_m", (0.0, 0.0))
        return cls(float(np.deg2rad(float(data.get("yaw_offset_deg", 0.0)))), (float(lever[0]), float(lever[1])))


CENTRED = ArrayMount()

__all__ = ["ArrayMount", "CENTRED"]
