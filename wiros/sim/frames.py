"""Simulated frames as the rest of wiros sees recorded ones: :func:`frame_from_sim` turns a
:class:`~wiros.sim.engine_types.SimFrame` into a :class:`~wiros.csi.frames.Frame` (4 x 4 chain slots, validity mask)."""

from __future__ import annotations

import numpy as np

from wiros.csi.frames import N_CHAINS, Frame
from wiros.sim.engine_types import SimFrame


def frame_from_sim(f: SimFrame) -> Frame:
    """A :class:`~wiros.csi.frames.Frame` of a simulated frame: its chains fill the first slots and are valid."""
    nfft, n_rx, n_tx = f.csi.shape
    csi = np.zeros((nfft, N_CHAINS, N_CHAINS), dtype=complex)
    csi[:, :n_rx, :n_tx] = f.csi
    valid = np.zeros((N_CHAINS, N_CHAINS), bool)
    valid[:n_rx, :n_tx] = True
    return Frame(csi, valid, f.tx_mac.lower(), int(f.seq), int(f.chan), int(f.bw_mhz), int(f.rssi_dbm), float(f.t),
                 f.rx_id, int(f.chanspec))


__all__ = ["frame_from_sim"]
