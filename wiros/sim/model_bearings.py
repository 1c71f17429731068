"""Bearings CSVs from the simulator's ground truth with the errors of a
:class:`~wiros.sim.bearing_errors.BearingErrorModel` (``wiros sim ... --bearing-errors``): one seeded link per
(receiver, transmitter), drawn along the distance the moving radio travelled."""

from __future__ import annotations

import math
import zlib
from pathlib import Path
from typing import Sequence

import numpy as np

from wiros.sim.bearing_errors import BearingErrorModel

NOMINAL_SPEED_MPS = 0.236    # the recording's mean robot speed; distance proxy for links with no moving radio


def link_rng(seed: int, rx_id: str, tx_mac: str) -> np.random.Generator:
    """The generator of one link's model errors: the same (seed, receiver, transmitter) gives the same draw
    wherever the model is replayed (``wiros sim --bearing-errors``, the demo report, the synthetic app runs)."""
    return np.random.default_rng([int(seed), 15, zlib.crc32(rx_id.encode()), zlib.crc32(tx_mac.encode())])


def path_distance_m(t_s: np.ndarray, trajectory_t_s: np.ndarray | None = None,
                    trajectory_xy_m: np.ndarray | None = None,
                    nominal_speed_mps: float = NOMINAL_SPEED_MPS) -> np.ndarray:
    """Cumulative distance travelled at times ``t_s``: along the trajectory if given (interpolated), else
    ``t · nominal_speed_mps`` (a static link: its multipath still changes as people and doors move, so time stands
    in for travel at the recording's mean speed)."""
    t = np.asarray(t_s, dtype=float)
    if trajectory_t_s is None or trajectory_xy_m is None:
        return np.maximum(t, 0.0) * nominal_speed_mps
    xy = np.asarray(trajectory_xy_m, dtype=float)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    return np.interp(t, np.asarray(trajectory_t_s, dtype=float), cum)


def write_model_bearings(path: str | Path, truth_rows: Sequence[tuple], *, rx_id: str, chan: int, bw_mhz: int,
                         linear: bool, model: BearingErrorModel, seed: int,
                         trajectories: dict[str, tuple[np.ndarray, np.ndarray]] | None = None,
                         receiver_trajectory: tuple[np.ndarray, np.ndarray] | None = None) -> int:
    """Write ``bearings_model_<rx_id>.csv`` content to ``path`` from the simulator's LoS truth rows
    ``(t, tx_mac, seq, aoa_rad, aod_rad, distance_m)`` with the model's errors; returns the rows written.

    Each transmitter is one link with its own seeded draw (``seed``, rx_id, MAC). Distance travelled comes from the
    moving radio: the receiver's trajectory if it moves, else the transmitter's (``trajectories[tx_mac] = (t, xy)``),
    else time × :data:`NOMINAL_SPEED_MPS`. ``sigma_deg`` is the model's robust 1-sigma
    (:meth:`BearingErrorModel.sigma_deg`); AoD is left empty (the model covers AoA only).
    """
    from wiros.bearing.io import write_bearings_csv
    from wiros.bearing.types import Bearing

    sigma_rad = math.radians(model.sigma_deg("robust"))
    by_tx: dict[str, list[int]] = {}
    for k, row in enumerate(truth_rows):
        by_tx.setdefault(row[1], []).append(k)
    meas = np.empty(len(truth_rows))
    for mac, idx in by_tx.items():
        t = np.array([truth_rows[k][0] for k in idx], dtype=float)
        traj = receiver_trajectory or (trajectories or {}).get(mac)
        dist = path_distance_m(t, *(traj or (None, None)))
        order = np.argsort(t, kind="stable")
        m = np.empty(len(idx))
        m[order] = model.measure(link_rng(seed, rx_id, mac), dist[order],
                                 np.array([truth_rows[k][3] for k in idx], dtype=float)[order], linear)
        meas[idx] = m
    bearings = (Bearing(t=float(row[0]), rx_id=rx_id, txmac=row[1], chan=int(chan), bw_mhz=int(bw_mhz),
                        rssi_dbm=float("nan"), aoa_rad=float(meas[k]), sigma_aoa_rad=sigma_rad,
                        algorithm="error_model", seq=int(row[2])) for k, row in enumerate(truth_rows))
    return write_bearings_csv(path, bearings)


__all__ = ["NOMINAL_SPEED_MPS", "link_rng", "path_distance_m", "write_model_bearings"]
