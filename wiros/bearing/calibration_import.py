"""Calibrations measured elsewhere, as wiros calibrations (:class:`~wiros.bearing.calibration.Calibration`).

Three sources, each written as the usual keyed, versioned ``.wcal.npz`` by ``wiros calibrate``:

- **per-chain phase offsets and cable delays** (a splitter measurement, a vendor table, another tool's output):
  chain ``m`` carries ``exp(j φ_m − j 2π f_k δ_m)``, removed as ``csi[k, m] *= exp(−j φ_m + j 2π f_k δ_m)`` with
  ``f_k`` the subcarrier's offset from the centre frequency (:func:`calibration_from_offsets`);
- **the original WiROS static compensation file** ``<rx_ip>-<chan>.npy`` (``generate_static_compensation.py``):
  complex ``(n_sub, n_rx, 1)``, unit modulus, on the processing node's kept subcarriers (20 MHz: −27…27 without 0,
  ±7, ±21, ascending; 40 MHz: −58…58 without ±53, ±25, ±11, 0, ±1; 80 MHz: −122…122 without ±103, ±75, ±39, ±11,
  0, ±1), which are exactly the subcarriers of :func:`wiros.bearing.preprocess.subcarrier_plan`, in the same order.
  The node multiplies it *as stored* into the CSI after its delay removal (``csi *= comp``), as wiros applies a
  correction after its own; so the file's ``[:, :, 0]`` is the correction (:func:`calibration_from_wiros_comp`);
- **pairwise splitter captures**: one transmitter split into chain 0 and chain k, one capture per k
  (:func:`splitter_offsets_from_pairs`): the offset of chain k is the phase of ``Σ h_k conj(h_0)`` per subcarrier
  over all frames, fitted by a phase + delay line.

Every check fails with a :class:`CalibrationImportError` naming the source and the mismatch; nothing is written
then.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.bearing.calibration import Calibration
from wiros.bearing.errors import BadCsi, CalibrationError
from wiros.bearing.preprocess import Prepared, subcarrier_plan
from wiros.csi.channels import SUBCARRIER_SPACING_HZ


class CalibrationImportError(CalibrationError):
    """An imported calibration does not fit the receiver, channel, bandwidth or array it is declared for."""


def parse_chain_values(text: str, what: str = "value") -> dict[int, float]:
    """``"0:0,1:2.8312,3:2.7790"`` -> ``{0: 0.0, 1: 2.8312, 3: 2.779}``; typed error on anything else."""
    out: dict[int, float] = {}
    for item in (s.strip() for s in str(text).split(",")):
        if not item:
            continue
        chain_s, sep, value_s = item.partition(":")
        try:
            chain, value = int(chain_s), float(value_s)
        except ValueError:
            raise CalibrationImportError(f"bad {what} entry {item!r}: expected CHAIN:{what.upper()}") from None
        if not sep or chain < 0 or not np.isfinite(value):
            raise CalibrationImportError(f"bad {what} entry {item!r}: expected CHAIN:{what.upper()}")
        if chain in out:
            raise CalibrationImportError(f"chain {chain} given twice in the {what} list")
        out[chain] = value
    if not out:
        raise CalibrationImportError(f"empty {what} list")
    return out


def _check_chains(given: Sequence[int], array: ArrayGeometry, source: str, need_all: bool = True) -> None:
    extra = sorted(set(given) - set(array.chains))
    if extra:
        raise CalibrationImportError(f"{source}: chain(s) {extra} not in array {array.name!r} "
                                     f"(chains {list(array.chains)})")
    missing = sorted(set(array.chains) - set(given))
    if need_all and missing:
        raise CalibrationImportError(f"{source}: no value for chain(s) {missing} of array {array.name!r}")


def calibration_from_offsets(rx_id: str, chan: int, bw_mhz: int, array: ArrayGeometry,
                             phase_rad: dict[int, float], delay_s: dict[int, float] | None = None,
                             source: str = "phase list") -> Calibration:
    """A calibration removing per-chain phase offsets (rad) and, optionally, cable delays (s) on every chain of
    ``array`` (each chain of the array needs a phase; delays default to 0)."""
    _check_chains(list(phase_rad), array, source)
    if delay_s:
        _check_chains(list(delay_s), array, f"{source} (delays)", need_all=False)
    try:
        plan = subcarrier_plan(int(bw_mhz))
    except BadCsi as exc:
        raise CalibrationImportError(f"{source}: {exc}") from None
    f_k = plan.k * SUBCARRIER_SPACING_HZ
    corr = np.ones((plan.n_sub, array.n_chain_slots), dtype=complex)
    for chain, phase in phase_rad.items():
        delay = (delay_s or {}).get(chain, 0.0)
        corr[:, chain] = np.exp(-1j * phase + 2j * np.pi * f_k * delay)
    corr *= np.conj(corr[:, :1]) if 0 in phase_rad else 1.0    # chain 0 the phase reference, as calibrate writes
    return Calibration(rx_id, int(chan), int(bw_mhz), corr, array, "import/offsets",
                       stats={"source": source, "phase_rad": {str(k): v for k, v in phase_rad.items()},
                              "delay_s": {str(k): v for k, v in (delay_s or {}).items()}})


def calibration_from_wiros_comp(path: str | Path, rx_id: str, chan: int, bw_mhz: int,
                                array: ArrayGeometry) -> Calibration:
    """The original WiROS static compensation ``.npy`` (see module docstring) as a wiros calibration."""
    path = Path(path)
    try:
        comp = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise CalibrationImportError(f"{path}: file not found") from None
    except (OSError, ValueError, EOFError) as exc:
        raise CalibrationImportError(f"{path}: not a .npy array: {exc}") from None
    try:
        n_sub = subcarrier_plan(int(bw_mhz)).n_sub
    except BadCsi as exc:
        raise CalibrationImportError(f"{path}: {exc}") from None
    if comp.ndim == 3 and comp.shape[2] == 1:
        comp = comp[:, :, 0]
    if not np.iscomplexobj(comp) or comp.ndim != 2 or comp.shape[0] != n_sub:
        raise CalibrationImportError(f"{path}: shape {comp.shape} ({comp.dtype}) is not a WiROS compensation for "
                                     f"{bw_mhz} MHz: expected complex ({n_sub}, n_rx, 1)")
    if comp.shape[1] < array.n_chain_slots:
        raise CalibrationImportError(f"{path}: {comp.shape[1]} chains, but array {array.name!r} uses chain "
                                     f"{max(array.chains)}")
    if not np.all(np.isfinite(comp)) or not np.allclose(np.abs(comp), 1.0, atol=1e-6):
        raise CalibrationImportError(f"{path}: not unit modulus (a WiROS compensation is exp(-j angle))")
    return Calibration(rx_id, int(chan), int(bw_mhz), np.ascontiguousarray(comp, dtype=np.complex128), array,
                       "import/wiros_comp", stats={"source": str(path.name)})


@dataclass
class PairOffset:
    """One pairwise splitter capture's result: ``chain`` fed with chain 0, its phase at the band centre (rad),
    delay (s), the magnitude ratio |h_k|/|h_0| that identified it, phase coherence over frames (0..1), frames used."""

    chain: int
    phase_rad: float
    delay_s: float
    magnitude_ratio: float
    coherence: float
    n_frames: int


def pair_offset(frames: Sequence[Prepared], chain: int | None = None, source: str = "capture") -> PairOffset:
    """Phase offset of the chain fed together with chain 0 by a splitter. ``chain=None``: the non-reference chain
    whose magnitude is closest to chain 0's (the fed one; unfed chains only pick up leakage)."""
    frames = [f for f in frames if 0 in f.rx_chains.tolist() and f.rx_chains.size >= 2]
    if len(frames) < 10:
        raise CalibrationImportError(f"{source}: {len(frames)} usable frames with chain 0; need at least 10")
    chains = sorted(set.intersection(*(set(f.rx_chains.tolist()) for f in frames)) - {0})
    if not chains:
        raise CalibrationImportError(f"{source}: no chain besides chain 0 in every frame")
    def col(f: Prepared, c: int) -> np.ndarray:                                   # (K, n_tx) of CSI chain c
        return f.csi[:, int(np.flatnonzero(f.rx_chains == c)[0])]

    ratios = {c: float(np.median([np.linalg.norm(col(f, c)) / max(float(np.linalg.norm(col(f, 0))), 1e-300)
                                  for f in frames])) for c in chains}
    if chain is None:
        chain = min(chains, key=lambda c: abs(np.log(max(ratios[c], 1e-12))))
    elif chain not in chains:
        raise CalibrationImportError(f"{source}: chain {chain} is not in every frame (chains {chains})")
    cross = np.stack([np.sum(col(f, chain) * np.conj(col(f, 0)), axis=-1) for f in frames])      # (N, K)
    per_sub = (cross / np.maximum(np.abs(cross), 1e-300)).mean(axis=0)                         # (K,)
    coherence = float(np.mean(np.abs(per_sub)))
    k = np.round(frames[0].baseband_hz / SUBCARRIER_SPACING_HZ).astype(int)
    ref = per_sub[np.argmin(np.abs(k))]                                                       # the band centre
    phase = np.unwrap(np.angle(per_sub * np.conj(ref)))
    slope, intercept = np.polyfit(k, phase, 1, w=np.abs(per_sub))
    centre = float(np.angle(ref * np.exp(1j * intercept)))
    return PairOffset(int(chain), centre, float(-slope / (2 * np.pi * SUBCARRIER_SPACING_HZ)), ratios[chain],
                      coherence, len(frames))


def splitter_offsets_from_pairs(captures: Sequence[tuple[str, Sequence[Prepared], int | None]]) -> list[PairOffset]:
    """Offsets of every chain from pairwise splitter captures ``(name, prepared frames, chain or None)``; each chain
    at most once."""
    out: list[PairOffset] = []
    for name, frames, chain in captures:
        res = pair_offset(frames, chain, name)
        if any(o.chain == res.chain for o in out):
            raise CalibrationImportError(f"{name}: chain {res.chain} was already measured by another capture; "
                                         f"name the chain as CHAIN=CAPTURE")
        out.append(res)
    return out


__all__ = ["CalibrationImportError", "PairOffset", "calibration_from_offsets", "calibration_from_wiros_comp",
           "pair_offset", "parse_chain_values", "splitter_offsets_from_pairs"]
