"""Frame -> clean CSI for the estimators.

Steps (``preprocess``), in order:

1. validate: supported bandwidth, finite CSI, at least 2 usable receive chains (else :class:`BadCsi` with a
   ``reason`` the pipeline counts as a drop);
2. chain selection: the transmit streams with the most valid receive chains, and the receive chains valid for all of
   them. Missing chains are *excluded* (their indices are carried in ``rx_chains``), never used as zeros;
3. Broadcom sub-band rotation correction (:func:`wiros.csi.channels.correct_subband_rotation`);
4. data-subcarrier selection (:func:`subcarrier_layout` ``data_index``);
5. sampling-time-offset removal: one linear phase across subcarriers *common to all chains* (inter-antenna phase and
   therefore AoA is untouched). The slope is the angle of the lag-one autocorrelation over adjacent subcarriers
   summed over all chains (PHY-status positions excluded), so no phase unwrapping is needed and wrapping cannot break
   it; the delay it removes is the
   power-weighted mean delay, so relative path lengths of the direct path can be slightly negative;
6. PHY-status words: the firmware overwrites subcarrier +2 (40/80 MHz) or +28 (20 MHz) with PhyRxStatus. At 40/80
   MHz subcarrier +2 is *interpolated* (complex linear, after step 5 so the phase is nearly flat) from its data
   neighbours −2 and +3; at 20 MHz +28 is the band edge with no upper neighbour, so ±28 are *dropped* (keeping the
   set symmetric: 50 subcarriers, as in the original);
7. calibration: multiply by the unit-modulus correction of the frame's (rx_id, chan, bw) key.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from wiros.bearing.errors import BadCsi, CalibrationMismatch
from wiros.csi.channels import (SUBCARRIER_SPACING_HZ, SUPPORTED_BW_MHZ, channel_frequency_hz,
                                correct_subband_rotation, phy_status_k, subcarrier_layout)
from wiros.errors import ParameterError

MIN_RX_CHAINS = 2


@dataclass(frozen=True)
class SubcarrierPlan:
    """The subcarriers a bandwidth keeps: indices ``k``, their fftshifted raw positions and the PHY-status fix."""

    bw_mhz: int
    k: np.ndarray                  # kept subcarrier numbers (relative to DC)
    raw_index: np.ndarray          # their positions in the fftshifted nfft array
    interp_pos: np.ndarray         # positions (into k) to interpolate ...
    interp_lo: np.ndarray          # ... from these two neighbours (positions into k)
    interp_hi: np.ndarray
    interp_w: np.ndarray           # weight of the upper neighbour

    @property
    def n_sub(self) -> int:
        return int(self.k.size)

    @property
    def baseband_hz(self) -> np.ndarray:
        return self.k * SUBCARRIER_SPACING_HZ


@lru_cache(maxsize=None)
def subcarrier_plan(bw_mhz: int) -> SubcarrierPlan:
    """The kept-subcarrier plan of a bandwidth (234 / 108 / 50 subcarriers at 80 / 40 / 20 MHz)."""
    if bw_mhz not in SUPPORTED_BW_MHZ:
        raise BadCsi(f"unsupported bandwidth {bw_mhz} MHz; supported: {SUPPORTED_BW_MHZ}", "unknown_bw")
    layout = subcarrier_layout(bw_mhz)
    k = np.asarray(layout.data_k)
    status = [s for s in phy_status_k(bw_mhz) if s in set(k.tolist())]
    pos, lo, hi, w = [], [], [], []
    if bw_mhz == 20:
        k = k[np.abs(k) != 28]
    else:
        for s in status:
            i = int(np.flatnonzero(k == s)[0])
            pos.append(i)
            lo.append(i - 1)
            hi.append(i + 1)
            w.append((s - k[i - 1]) / (k[i + 1] - k[i - 1]))
    k = k.copy()
    k.setflags(write=False)
    return SubcarrierPlan(bw_mhz, k, layout.index(k), np.array(pos, int), np.array(lo, int), np.array(hi, int),
                          np.array(w, float))


@dataclass
class Prepared:
    """Preprocessed CSI of one frame: ``csi[n_sub, n_rx_kept, n_tx_kept]`` on the plan's subcarriers."""

    csi: np.ndarray
    rx_chains: np.ndarray          # indices of the kept receive chains (rows of the array geometry)
    tx_chains: np.ndarray          # indices of the kept transmit streams
    chan: int
    bw_mhz: int
    freqs_hz: np.ndarray           # absolute subcarrier frequencies (n_sub,)
    baseband_hz: np.ndarray        # offsets from the centre (n_sub,)
    t: float = 0.0
    calibrated: bool = False
    sto_s: float = 0.0             # delay removed in step 5
    meta: dict = field(default_factory=dict)


def select_chains(valid: np.ndarray, csi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Receive chains and transmit streams to keep (see module docstring, step 2). Zero chains count as invalid."""
    valid = np.asarray(valid, bool) & np.any(csi != 0, axis=0)
    counts = valid.sum(axis=0)
    if counts.max(initial=0) < MIN_RX_CHAINS:
        raise BadCsi(f"only {int(counts.max(initial=0))} valid receive chain(s)", "missing_chains")
    tx = np.flatnonzero(counts == counts.max())
    rx = np.flatnonzero(valid[:, tx].all(axis=1))
    return rx, tx


def remove_sto(csi: np.ndarray, k: np.ndarray, exclude: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """Remove the common linear phase across subcarriers; returns (csi, removed delay in seconds).
    ``exclude``: positions (into k) not to use, e.g. the PHY-status words (arbitrary values that would otherwise
    dominate the lag product)."""
    adjacent = np.flatnonzero(np.diff(k) == 1)
    if exclude is not None and np.size(exclude):
        bad = np.isin(adjacent, exclude) | np.isin(adjacent + 1, exclude)
        adjacent = adjacent[~bad]
    lag = np.vdot(csi[adjacent].ravel(), csi[adjacent + 1].ravel())   # Σ conj(h_k) h_{k+1}
    if lag == 0:
        return csi, 0.0
    tau_s = -np.angle(lag) / (2.0 * np.pi * SUBCARRIER_SPACING_HZ)
    ramp = np.exp(2j * np.pi * k * SUBCARRIER_SPACING_HZ * tau_s)
    return csi * ramp[:, None, None], float(tau_s)


def preprocess(frame, calibration=None, apply_sto: bool = True, rx_allowed: np.ndarray | None = None) -> Prepared:
    """Preprocess a :class:`wiros.csi.frames.Frame` (or any object with csi/valid/chan/bw_mhz/t/rx_id).

    ``calibration``: a :class:`wiros.bearing.calibration.Calibration` for this frame's key, or None.
    ``rx_allowed``: boolean mask over the CSI chain slots that may be used (the chains the array has antennas for,
    :meth:`wiros.arrays.ArrayGeometry.usable_chains`); other chains are ignored as if they were not received.
    Raises :class:`BadCsi` (with ``reason``) or :class:`CalibrationMismatch`.
    """
    plan = subcarrier_plan(int(frame.bw_mhz))
    raw = np.asarray(frame.csi)
    nfft = subcarrier_layout(plan.bw_mhz).nfft
    if raw.ndim != 3 or raw.shape[0] != nfft:
        raise BadCsi(f"CSI shape {raw.shape} does not match {plan.bw_mhz} MHz ({nfft} subcarriers)", "bad_shape")
    valid = np.asarray(getattr(frame, "valid", np.ones(raw.shape[1:], bool)), bool)
    if rx_allowed is not None:
        allowed = np.zeros(valid.shape[0], bool)
        n = min(valid.shape[0], np.size(rx_allowed))
        allowed[:n] = np.asarray(rx_allowed, bool)[:n]
        valid = valid & allowed[:, None]
    selected = raw[plan.raw_index]
    finite = np.isfinite(selected).all(axis=0)
    if not finite.all():
        if not (finite | ~valid).all():
            raise BadCsi("CSI contains NaN or infinite values on a valid chain", "nan_csi")
        selected = np.where(np.isfinite(selected), selected, 0)
    if not np.any(selected[:, valid] != 0):
        raise BadCsi("CSI is all zero", "zero_csi")
    rx, tx = select_chains(valid, selected)
    try:
        freqs = channel_frequency_hz(int(frame.chan)) + plan.baseband_hz
    except ParameterError as exc:
        raise BadCsi(str(exc), "bad_channel") from None
    csi = correct_subband_rotation(raw, plan.bw_mhz)[np.ix_(plan.raw_index, rx, tx)]
    sto = 0.0
    if apply_sto:
        csi, sto = remove_sto(csi, plan.k, plan.interp_pos)
    if plan.interp_pos.size:
        w = plan.interp_w[:, None, None]
        csi[plan.interp_pos] = (1 - w) * csi[plan.interp_lo] + w * csi[plan.interp_hi]
    prepared = Prepared(csi, rx, tx, int(frame.chan), plan.bw_mhz, freqs, plan.baseband_hz,
                        float(getattr(frame, "t", 0.0)), False, sto)
    if calibration is not None:
        apply_calibration(prepared, calibration, rx_id=str(getattr(frame, "rx_id", "")))
    return prepared


def apply_calibration(prepared: Prepared, calibration, rx_id: str | None = None) -> Prepared:
    """Multiply the prepared CSI by a calibration's corrections, in place; checks the key and shape."""
    key = (prepared.chan, prepared.bw_mhz)
    if (calibration.chan, calibration.bw_mhz) != key or (rx_id is not None and calibration.rx_id
                                                         and rx_id and calibration.rx_id != rx_id):
        raise CalibrationMismatch(f"calibration for {calibration.key} applied to a frame of "
                                  f"({rx_id!r}, {prepared.chan}, {prepared.bw_mhz})")
    corr = np.asarray(calibration.correction)
    if corr.shape[0] != prepared.csi.shape[0] or corr.shape[1] <= int(prepared.rx_chains.max()):
        raise CalibrationMismatch(f"calibration shape {corr.shape} does not fit CSI {prepared.csi.shape}")
    prepared.csi = prepared.csi * corr[:, prepared.rx_chains][:, :, None]
    prepared.calibrated = True
    return prepared


__all__ = ["Prepared", "SubcarrierPlan", "apply_calibration", "preprocess", "remove_sto", "select_chains",
           "subcarrier_plan"]
