"""The bearing convention of wiros. It is defined here and nowhere else.

**Angles are counter-clockwise from the array frame's +x axis, pointing toward the other end of the link.**

- Angle of arrival (AoA) at a receiver: the direction from the receiving array toward the transmitter, in the
  receiver's array frame.
- Angle of departure (AoD) at a transmitter: the direction from the transmitting array toward the receiver, in the
  transmitter's array frame.
- World bearing = array yaw + local bearing (``world_bearing``), where the array yaw is the yaw of the array frame in
  the world (map) frame, including any mounting offset.

The narrowband plane-wave model that links the convention to CSI phase is (``steering_vector``)::

    h[k, m] ∝ exp(+j · 2π f_k / c · (r_m · u(θ))) · exp(−j · 2π f_k · τ)

with ``r_m`` the position of chain m in the array frame, ``u(θ) = (cos θ, sin θ)`` and ``τ`` the path delay: an antenna
closer to the far end of the link sees the wave earlier and therefore a larger phase. For a transmitting array the same
expression holds with ``θ`` the AoD (reciprocity).

A linear array on the y axis (the presets in :mod:`wiros.arrays`) cannot tell ``θ`` from ``π − θ``; it resolves the
half-plane ``θ ∈ [−π/2, π/2]`` (its front, +x) and reports angles there (``fold_to_front``).
"""

from __future__ import annotations

from typing import overload

import numpy as np

SPEED_OF_LIGHT_M_S = 299_792_458.0


@overload
def wrap_angle(angle_rad: float) -> float: ...
@overload
def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float: ...
def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Wrap angles to ``[−π, π)`` (a scalar or a 0-d array gives a float)."""
    wrapped = (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


def wrap_angle_array(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``[−π, π)``, always as an array (for array arithmetic, where a float would not do)."""
    return (np.asarray(angle_rad, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def world_bearing(array_yaw_rad: np.ndarray | float, local_bearing_rad: np.ndarray | float) -> np.ndarray | float:
    """Bearing in the world frame of a local bearing measured by an array whose frame has yaw ``array_yaw_rad``."""
    return wrap_angle(np.asarray(array_yaw_rad) + np.asarray(local_bearing_rad))


def local_bearing(array_xy: np.ndarray, array_yaw_rad: np.ndarray | float, target_xy: np.ndarray
                  ) -> np.ndarray | float:
    """Geometric local bearing from an array at ``array_xy`` with yaw ``array_yaw_rad`` toward ``target_xy``.

    ``target_xy`` may be (2,) or (N, 2); the result is a float or an (N,) array, wrapped to ``[−π, π)``.
    """
    d = np.asarray(target_xy, dtype=float) - np.asarray(array_xy, dtype=float)
    return wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - array_yaw_rad)


@overload
def fold_to_front(angle_rad: float) -> float: ...
@overload
def fold_to_front(angle_rad: np.ndarray | float) -> np.ndarray | float: ...
def fold_to_front(angle_rad: np.ndarray | float) -> np.ndarray | float:
    """Map ``θ`` to the twin in ``[−π/2, π/2]`` that a y-axis linear array reports (``θ ≡ π − θ``)."""
    a = np.asarray(wrap_angle(angle_rad), dtype=float)
    folded = np.where(a > np.pi / 2, np.pi - a, np.where(a < -np.pi / 2, -np.pi - a, a))
    return float(folded) if np.ndim(folded) == 0 else folded


def unit_vector(angle_rad: np.ndarray | float) -> np.ndarray:
    """``u(θ) = (cos θ, sin θ)``; shape ``(..., 2)``."""
    a = np.asarray(angle_rad, dtype=float)
    return np.stack([np.cos(a), np.sin(a)], axis=-1)


def steering_vector(positions_m: np.ndarray, angle_rad: np.ndarray | float, freq_hz: np.ndarray | float) -> np.ndarray:
    """Array response ``exp(+j 2π f/c r_m·u(θ))`` of the convention above.

    Shapes broadcast as ``angle (...A)``, ``freq (...F)`` -> result ``(*A, *F, n_antennas)``; scalars drop their axes.
    """
    pos = np.asarray(positions_m, dtype=float)
    u = unit_vector(angle_rad)                                   # (*A, 2)
    proj = u @ pos.T                                             # (*A, M): r_m · u(θ)
    f = np.asarray(freq_hz, dtype=float)
    k = 2.0 * np.pi * f / SPEED_OF_LIGHT_M_S                     # (*F)
    phase = proj[..., *([None] * f.ndim), :] * k[..., None]
    return np.exp(1j * phase)
