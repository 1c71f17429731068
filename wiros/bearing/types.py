"""Core bearing types: :class:`Bearing` (one published measurement), :class:`Profile` (its spectrum) and
:class:`Drop` (why a frame gave no bearing).

Angles follow :mod:`wiros.convention`: radians, counter-clockwise from the array frame's +x axis, toward the other end
of the link (AoA toward the transmitter in the receiver's frame, AoD toward the receiver in the transmitter's frame).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Profile:
    """A bearing spectrum: ``power`` of shape (n_theta,) or (n_theta, n_range) on the grids below (linear power).

    ``kind`` is ``"aoa"`` (1-D), ``"aoa_range"`` (2-D AoA x relative path length) or ``"aod"``.
    """

    power: np.ndarray
    theta_rad: np.ndarray
    range_m: np.ndarray | None = None
    kind: str = "aoa"


@dataclass
class Bearing:
    """One bearing measurement of one transmitter at one receiver.

    ``aod_rad`` is None when the transmitter has a single antenna (or AoD was not estimated). ``sigma_*`` are 1-sigma
    uncertainties in radians for a factor graph. ``calibrated`` is False when no calibration was applied.
    """

    t: float
    rx_id: str
    txmac: str
    chan: int
    bw_mhz: int
    rssi_dbm: float
    aoa_rad: float
    aod_rad: float | None = None
    sigma_aoa_rad: float = float(np.deg2rad(5.0))
    sigma_aod_rad: float | None = None
    algorithm: str = ""
    calibrated: bool = False
    seq: int = 0
    profile: Profile | None = field(default=None, repr=False, compare=False)

    @property
    def aoa_deg(self) -> float:
        return float(np.rad2deg(self.aoa_rad))

    @property
    def aod_deg(self) -> float | None:
        return None if self.aod_rad is None else float(np.rad2deg(self.aod_rad))

    @property
    def sigma_aoa_deg(self) -> float:
        return float(np.rad2deg(self.sigma_aoa_rad))


@dataclass(frozen=True)
class Drop:
    """A frame that gave no bearing: ``reason`` is the counted drop reason (e.g. ``low_rssi``, ``missing_chains``,
    ``array_mismatch``, ``no_calibration``), ``message`` the human-readable detail."""

    reason: str
    message: str = ""
    t: float = 0.0
    rx_id: str = ""
    txmac: str = ""


__all__ = ["Bearing", "Drop", "Profile"]
