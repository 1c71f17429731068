"""Batched :func:`~wiros.bearing.preprocess.preprocess`: the same steps, vectorised over a stack of frames.

Frames are stacked when they share what makes their arrays stack: bandwidth, CSI shape and dtype and the
chain-validity mask. Every check of the per-frame path (finite CSI, zero CSI, at least two usable chains, a known
channel, a calibration that fits) then runs over the stack; a frame that fails one of them, or that the stack does
not take (odd shape or dtype, a missing ``valid``), goes through the per-frame :func:`preprocess` instead, which
raises its exact error (reason and message). The others are sub-grouped by selected chains, channel and
calibration, and the remaining steps run as numpy operations over the frame axis:

- the checks: one sum of squares per chain (finite and positive settles "finite and not all zero"; only a frame
  with a valid chain it does not settle gets the exact element-wise checks);
- sub-band rotation: only the subcarriers whose factor is not 1, in place;
- STO lag: the lag-1 product over the whole band minus the few pairs across gaps (the PHY-status subcarriers,
  replaced by the interpolation anyway, are zeroed first);
- ramp ``exp(j·α·k)``: as ``exp(j·α·(k0 + 16q))·exp(j·α·r)``, 32 complex exponentials per frame instead of one
  per subcarrier;
- PHY-status interpolation on the unramped CSI with the neighbours' phase offsets, then ramp and calibration as one
  multiplication per frame, which also gives every frame its own array (a window must not pin the whole chunk).

The results equal the per-frame path up to rounding (a few ulp of the CSI; tests/test_bearing_batch_preprocess.py).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Sequence

import numpy as np

from wiros.bearing.preprocess import MIN_RX_CHAINS, Prepared, preprocess, subcarrier_plan
from wiros.csi.channels import (SUBCARRIER_SPACING_HZ, SUPPORTED_BW_MHZ, channel_frequency_hz, subband_rotation,
                                subcarrier_layout)
from wiros.errors import ParameterError

CHUNK_FRAMES = 96       # frames stacked at once (~6 MB of raw CSI at 80 MHz 4x4; measured: 16 -> 100 frames, 30% less)


@dataclass(frozen=True)
class _BwPlan:
    """The per-bandwidth constants of the batched steps (see module docstring)."""

    rotation: tuple                 # (slice of kept subcarriers, conjugated sub-band factor) where the factor is not 1
    gaps: np.ndarray                # lag pairs (i, i+1) of kept positions whose subcarriers are not adjacent
    k_base: np.ndarray              # ramp: k = k_base[q] + r, as indices q_of_k, r_of_k
    q_of_k: np.ndarray
    r_of_k: np.ndarray
    interp_dk: tuple                # (k_lo − k_pos, k_hi − k_pos) of the interpolated positions


RAMP_BLOCK = 16


@lru_cache(maxsize=None)
def _bw_plan(bw_mhz: int) -> _BwPlan:
    plan = subcarrier_plan(bw_mhz)
    factor = np.conj(subband_rotation(bw_mhz))[plan.raw_index]
    rotation = []
    edges = np.flatnonzero(np.diff(factor) != 0) + 1
    for lo, hi in zip(np.r_[0, edges], np.r_[edges, factor.size]):
        if factor[lo] != 1:
            rotation.append((slice(int(lo), int(hi)), complex(factor[lo])))
    gaps = np.flatnonzero(np.diff(plan.k) != 1)
    k = np.asarray(plan.k, int)
    q_of_k, r_of_k = np.divmod(k - k.min(), RAMP_BLOCK)
    k_base = k.min() + RAMP_BLOCK * np.arange(int(q_of_k.max()) + 1)
    interp_dk = (k[plan.interp_lo] - k[plan.interp_pos], k[plan.interp_hi] - k[plan.interp_pos])
    for arr in (gaps, k_base, q_of_k, r_of_k, *interp_dk):
        arr.setflags(write=False)
    return _BwPlan(tuple(rotation), gaps, k_base, q_of_k, r_of_k, interp_dk)


def _stack_key(frame: Any) -> tuple | None:
    """The stacking key of a frame (bandwidth, CSI shape and dtype, validity mask), or None when the batched path
    does not take it (then the per-frame path decides, error included)."""
    try:
        bw = int(frame.bw_mhz)
        raw = frame.csi
        valid = frame.valid
    except (AttributeError, TypeError, ValueError):
        return None
    if bw not in SUPPORTED_BW_MHZ or not isinstance(raw, np.ndarray) or not isinstance(valid, np.ndarray):
        return None
    if raw.ndim != 3 or raw.shape[0] != subcarrier_layout(bw).nfft or raw.dtype.kind not in "fc" \
            or valid.shape != raw.shape[1:] or valid.dtype != bool:
        return None
    return bw, raw.shape, raw.dtype.str, valid.tobytes()


def _calibration_fits(cal: Any, frame: Any, chan: int, bw_mhz: int) -> bool:
    """The key check of :func:`~wiros.bearing.preprocess.apply_calibration` (the shape check is per sub-group)."""
    rx_id = str(getattr(frame, "rx_id", ""))
    return (cal.chan, cal.bw_mhz) == (chan, bw_mhz) and not (cal.rx_id and rx_id and cal.rx_id != rx_id)


def preprocess_batch(frames: Sequence[Any], calibrations: Sequence[Any] | None = None,
                     rx_allowed: np.ndarray | None = None) -> list[Prepared | Exception]:
    """:func:`~wiros.bearing.preprocess.preprocess` of each frame (with ``calibrations[i]``, None: uncalibrated,
    and the same ``rx_allowed`` chain mask), vectorised over frames that stack. One result per frame, in order: its
    :class:`Prepared`, or the exception the per-frame call raised (a :class:`BearingError` for bad input, to be
    counted as a drop; anything else is the caller's to raise)."""
    n = len(frames)
    cals = list(calibrations) if calibrations is not None else [None] * n
    if len(cals) != n:
        raise ValueError(f"preprocess_batch: {n} frames but {len(cals)} calibrations")
    out: list[Prepared | Exception | None] = [None] * n
    fallback: list[int] = []
    groups: dict[tuple, list[int]] = {}
    for i, frame in enumerate(frames):
        key = _stack_key(frame)
        if key is None:
            fallback.append(i)
        else:
            groups.setdefault(key, []).append(i)
    for (bw, shape, _, _), idx in groups.items():
        for start in range(0, len(idx), CHUNK_FRAMES):
            part = idx[start:start + CHUNK_FRAMES]
            fallback += _stack_chunk([frames[i] for i in part], [cals[i] for i in part], part, bw, shape,
                                     rx_allowed, out)
    for i in fallback:
        try:
            out[i] = preprocess(frames[i], cals[i], rx_allowed=rx_allowed)
        except Exception as exc:        # noqa: BLE001  (returned in the frame's slot; the caller decides)
            out[i] = exc
    return out      # type: ignore[return-value]  # every slot is filled above


def _stack_chunk(frames: list, cals: list, slots: list[int], bw_mhz: int, shape: tuple, rx_allowed,
                 out: list) -> list[int]:
    """Preprocess one chunk of stackable frames into ``out[slots[i]]``; returns the slots left to the per-frame
    path (a failed check, an odd channel/time/calibration)."""
    plan = subcarrier_plan(bw_mhz)
    n_f, (_, n_rx, n_tx), n_sub = len(frames), shape, plan.n_sub
    valid = np.array(frames[0].valid, bool)
    if rx_allowed is not None:
        allowed = np.zeros(n_rx, bool)
        m = min(n_rx, np.size(rx_allowed))
        allowed[:m] = np.asarray(rx_allowed, bool)[:m]
        valid &= allowed[:, None]
    selected = np.empty((n_f, n_sub) + shape[1:], frames[0].csi.dtype)
    for f, frame in enumerate(frames):
        np.take(frame.csi, plan.raw_index, axis=0, out=selected[f], mode="clip")
    ok, nonzero = _check(selected, valid)
    counts = nonzero.sum(axis=1)                                                         # (F, T)
    top = counts.max(axis=1)
    ok &= top >= MIN_RX_CHAINS                                                           # else zero/missing chains
    tx_mask = counts == top[:, None]
    rx_mask = (nonzero | ~tx_mask[:, None, :]).all(axis=2)                               # (F, R)
    codes = (rx_mask @ (1 << np.arange(n_rx))) * (1 << n_tx) + tx_mask @ (1 << np.arange(n_tx))
    left: list[int] = []
    times = [0.0] * n_f
    subgroups: dict[tuple, list[int]] = {}
    for f, frame in enumerate(frames):
        if not ok[f]:
            left.append(slots[f])
            continue
        try:
            chan, t = int(frame.chan), float(getattr(frame, "t", 0.0))
        except (TypeError, ValueError):
            left.append(slots[f])
            continue
        cal = cals[f]
        if cal is not None and not _calibration_fits(cal, frame, chan, bw_mhz):
            left.append(slots[f])
            continue
        times[f] = t
        subgroups.setdefault((int(codes[f]), chan, id(cal)), []).append(f)
    for (_, chan, _), members in subgroups.items():
        f0 = members[0]
        rx, tx = _chains(rx_mask[f0]), _chains(tx_mask[f0])
        cal = cals[f0]
        try:
            freqs = channel_frequency_hz(chan) + plan.baseband_hz
        except ParameterError:
            left += [slots[f] for f in members]
            continue
        corr = None
        if cal is not None:
            corr = np.asarray(cal.correction)
            if corr.ndim != 2 or corr.shape[0] != n_sub or corr.shape[1] <= int(rx.max()):
                left += [slots[f] for f in members]
                continue
            corr = corr[:, rx][:, :, None]
        x = selected if len(members) == n_f else np.take(selected, members, axis=0)
        if rx.size != x.shape[2]:
            x = np.take(x, rx, axis=2)
        if tx.size != x.shape[3]:
            x = np.take(x, tx, axis=3)
        if x.dtype != np.complex128:                # as the per-frame rotation promotes it
            x = x.astype(np.complex128)
        factor, sto = _clean(x, bw_mhz, plan)                                                # x: in place
        if corr is not None:
            factor = factor * corr                                                           # (F, K, M, 1)
        for g, f in enumerate(members):
            out[slots[f]] = Prepared(x[g] * factor[g], rx, tx, chan, bw_mhz, freqs, plan.baseband_hz, times[f],
                                     corr is not None, sto[g])
    return left


def _check(selected: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(frames the batched path takes (F,), their valid chains that are not all zero (F, R, T)) of the stacked kept
    subcarriers ``selected`` (F, K, R, T). A valid chain's sum of squares settles it when finite and positive, and
    an exactly zero chain is simply not usable; a frame with a valid chain that is non-finite, or whose squares
    overflow or underflow, goes to the per-frame path (which then finds nan_csi or handles the odd scale)."""
    n_f, n_sub = selected.shape[:2]
    v = selected.view(selected.real.dtype).reshape(n_f, n_sub, -1) if np.iscomplexobj(selected) \
        else selected.reshape(n_f, n_sub, -1)
    with np.errstate(over="ignore", invalid="ignore", under="ignore"):
        power = np.einsum("fkj,fkj->fj", v, v).reshape((n_f,) + selected.shape[2:] + (-1,)).sum(axis=-1)
    settled = np.isfinite(power) & (power > 0)
    ok = np.ones(n_f, bool)
    nonzero = settled & valid
    odd = np.flatnonzero((valid & ~settled).any(axis=(1, 2)))
    if odd.size:
        sub = selected[odd]
        exact_zero = ~(sub != 0).any(axis=1)                                             # (F', R, T)
        ok[odd] = ~(valid & ~settled[odd] & ~exact_zero).any(axis=(1, 2))
    return ok, nonzero


@lru_cache(maxsize=256)
def _chains_of(mask: bytes) -> np.ndarray:
    idx = np.flatnonzero(np.frombuffer(mask, bool))
    idx.setflags(write=False)
    return idx


def _chains(mask: np.ndarray) -> np.ndarray:
    """The indices of a chain mask, one shared read-only array per mask (so that windows compare chains by
    identity)."""
    return _chains_of(np.ascontiguousarray(mask, bool).tobytes())


def _clean(csi: np.ndarray, bw_mhz: int, plan) -> tuple[np.ndarray, list[float]]:
    """Steps 3-6 of :func:`preprocess` on ``csi`` (F, K, M, C), complex128, in place except for the last
    multiplication: rotation, the STO lag, the PHY-status interpolation (on the unramped CSI). Returns (the factor
    (F, K, 1, 1) that applies the STO ramp, the removed delays in s)."""
    bp = _bw_plan(bw_mhz)
    n = csi.shape[0]
    for part, factor in bp.rotation:
        csi[:, part] *= factor
    if plan.interp_pos.size:
        csi[:, plan.interp_pos] = 0                       # PHY-status words: out of the lag, interpolated below
    lag = np.vecdot(csi[:, :-1].reshape(n, -1), csi[:, 1:].reshape(n, -1))                  # Σ conj(h_k) h_{k+1}
    if bp.gaps.size:
        lag -= np.vecdot(np.take(csi, bp.gaps, axis=1).reshape(n, -1), np.take(csi, bp.gaps + 1, axis=1).reshape(n, -1))
    moved = lag != 0
    alpha = np.where(moved, -np.angle(lag), 0.0)                                  # ramp phase per subcarrier step
    tau = alpha / (2.0 * np.pi * SUBCARRIER_SPACING_HZ)
    if plan.interp_pos.size:
        w = plan.interp_w[None, :, None, None]
        e_lo, e_hi = (np.exp(1j * alpha[:, None] * dk[None, :])[:, :, None, None] for dk in bp.interp_dk)
        csi[:, plan.interp_pos] = (1 - w) * csi[:, plan.interp_lo] * e_lo + w * csi[:, plan.interp_hi] * e_hi
    blocks = np.exp(1j * alpha[:, None] * bp.k_base[None, :])                              # (F, Q)
    steps = np.exp(1j * alpha[:, None] * np.arange(RAMP_BLOCK)[None, :])                  # (F, 16)
    ramp = np.take(blocks, bp.q_of_k, axis=1) * np.take(steps, bp.r_of_k, axis=1)
    return ramp[:, :, None, None], tau.tolist()


__all__ = ["CHUNK_FRAMES", "RAMP_BLOCK", "preprocess_batch"]
