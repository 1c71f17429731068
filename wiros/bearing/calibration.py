"""Receive-chain calibration: per-(rx_id, channel, bw) unit-modulus corrections ``correction[n_sub, n_rx]``.

The CSI of chain m carries an unknown hardware factor ``F[k, m] = exp(j φ_m − j 2π f_k δ_m)`` (phase offset and
cable delay; re-drawn at every router reboot). A calibration is ``correction ≈ conj(F)`` up to a factor common to all
chains, applied as ``csi *= correction`` after preprocessing (:func:`wiros.bearing.preprocess.apply_calibration`).

**Wireless (on-robot) calibration** (:func:`calibrate_wireless`, the WiROS paper's method): a static transmitter at a
known map position, the receiver's poses over time and its array geometry give the expected AoA of each frame;

1. de-rotate every frame by its expected steering, ``y = csi ∘ conj(a(θ_exp, f_k))``, leaving ≈ F × common terms;
2. principal component ``u0`` of all frames' unit-normalised (K·M) column vectors (power iteration on the stacked
   matrix; never a K·M x K·M SVD), with robust reweighting: columns whose energy off ``u0`` is large (reflections,
   wrong poses, interference) get Cauchy weights, three passes;
3. projection onto unit modulus: either the **closed form** ``exp(−j∠u0)`` (the exact minimiser of the paper's
   objective ``φᴴ(I − u0u0ᴴ)φ`` over ``|φ_i| = 1``) or the paper's **Levenberg–Marquardt** fine-tune of that same
   objective from per-chain constant-phase starts (``method="lm"``);
4. optionally (``model="linear"``, default) a fit of the physical model per chain (phase + delay relative to chain 0),
   which averages out per-subcarrier noise and residual multipath.

Measured on simulated multipath (tests/test_calibration.py, bench): the closed form reaches the LM optimum's loss or
better in one step and is the default.

**Splitter calibration** (:func:`calibrate_splitter`): a cabled, equal-length splitter feeds the same signal to all
chains, so the expected AoA-induced phase is zero; the same steps apply with no de-rotation.

Files (:func:`save_calibration` / :func:`load_calibration`): one ``.npz`` with a JSON header (format name, version,
key, shape, array geometry, provenance, SHA-256 of the correction), written atomically (temp + rename) and validated
on load. :class:`CalibrationStore` resolves a frame's key and reports missing keys (never a silent 1.0).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from wiros.arrays import ArrayGeometry
from wiros.bearing.errors import CalibrationError, CalibrationFileError
from wiros.bearing.preprocess import Prepared
from wiros.convention import local_bearing, steering_vector
from wiros.poses import interpolate_poses, read_pose_csv

FORMAT_NAME = "wiros-calibration"
FORMAT_VERSION = 1
FILE_SUFFIX = ".wcal.npz"


@dataclass
class Calibration:
    """Corrections of one (rx_id, chan, bw): ``correction`` complex (n_sub, n_rx), unit modulus."""

    rx_id: str
    chan: int
    bw_mhz: int
    correction: np.ndarray
    array: ArrayGeometry | None = None
    method: str = ""
    created_unix: float = field(default_factory=time.time)
    stats: dict = field(default_factory=dict)

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.rx_id, int(self.chan), int(self.bw_mhz))

    @property
    def n_sub(self) -> int:
        return int(self.correction.shape[0])

    @property
    def n_rx(self) -> int:
        return int(self.correction.shape[1])

    def relative_phase_rad(self) -> np.ndarray:
        """Correction phase of each chain relative to chain 0, (n_sub, n_rx), wrapped."""
        return np.angle(self.correction * np.conj(self.correction[:, :1]))


# --------------------------------------------------------------------------------------------------------------
# expected bearings from poses


def read_poses_csv(path: str | Path) -> np.ndarray:
    """Poses CSV ``t,x,y,yaw`` -> (N, 4) sorted by t, at least two rows (:func:`wiros.poses.read_pose_csv`)."""
    return read_pose_csv(path, min_rows=2)


def expected_aoa(poses: np.ndarray, t: np.ndarray, tx_xy: Sequence[float], mount_yaw_rad: float = 0.0,
                 mount_xy_m: Sequence[float] = (0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Expected AoA (rad, array frame) of a transmitter at ``tx_xy`` at times t; array yaw = robot yaw + mount yaw,
    array position = robot position + R(yaw)·mount_xy. Returns (aoa_rad, inside_pose_range)."""
    pose, inside = interpolate_poses(poses, t)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    mx, my = mount_xy_m
    xy = pose[:, :2] + np.stack([c * mx - s * my, s * mx + c * my], axis=1)
    return np.asarray(local_bearing(xy, pose[:, 2] + mount_yaw_rad, np.asarray(tx_xy, float))), inside


# --------------------------------------------------------------------------------------------------------------
# the estimation core


def _derotated_columns(frames: Sequence[Prepared], aoa_rad: np.ndarray | None, array: ArrayGeometry) -> np.ndarray:
    """(K·M, C) unit-norm columns: every stream of every frame, de-rotated by its expected steering."""
    cols = []
    for i, f in enumerate(frames):
        y = f.csi
        if aoa_rad is not None:
            a = steering_vector(array.positions_for(f.rx_chains), float(aoa_rad[i]), f.freqs_hz)   # (K, M)
            y = y * np.conj(a)[:, :, None]
        cols.append(y.reshape(-1, y.shape[2]))
    y = np.concatenate(cols, axis=1)
    norm = np.linalg.norm(y, axis=0)
    keep = norm > 0
    return y[:, keep] / norm[keep]


def _principal(y: np.ndarray, weights: np.ndarray, iters: int = 60) -> np.ndarray:
    """Top eigenvector of ``Σ_c w_c y_c y_cᴴ`` by power iteration (start: weighted mean after phase alignment)."""
    u = y[:, int(np.argmax(weights))].copy()
    for _ in range(iters):
        nxt = y @ (weights * (y.conj().T @ u))
        nrm = np.linalg.norm(nxt)
        if nrm == 0:
            break
        nxt /= nrm
        if np.linalg.norm(nxt - u * np.vdot(u, nxt) / max(abs(np.vdot(u, nxt)), 1e-300)) < 1e-10:
            u = nxt
            break
        u = nxt
    return u


def robust_principal(y: np.ndarray, passes: int = 3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Principal vector with Cauchy reweighting of columns by their off-component energy.
    Returns (u0, weights, residual fraction per column)."""
    w = np.ones(y.shape[1])
    u = _principal(y, w)
    resid = 1.0 - np.abs(u.conj() @ y) ** 2
    for _ in range(passes):
        scale = max(2.0 * float(np.median(resid)), 1e-6)
        w = 1.0 / (1.0 + (resid / scale) ** 2)
        u = _principal(y, w)
        resid = 1.0 - np.abs(u.conj() @ y) ** 2
    return u, w, resid


def loss(phi: np.ndarray, u0: np.ndarray) -> float:
    """The paper's objective ``φᴴ(I − u0u0ᴴ)φ / ‖φ‖²`` (0 = φ fully inside the principal direction)."""
    return float((np.vdot(phi, phi).real - abs(np.vdot(u0, phi)) ** 2) / np.vdot(phi, phi).real)


def closed_form(u0: np.ndarray) -> np.ndarray:
    """Unit-modulus ``φ = exp(j∠u0)``: the exact minimiser of :func:`loss` over unit-modulus vectors."""
    return np.exp(1j * np.angle(u0))


def levenberg_marquardt(u0: np.ndarray, c0: np.ndarray, max_iter: int = 200, lam0: float = 1.0,
                        tol: float = 1e-12) -> tuple[np.ndarray, float, int]:
    """Minimise ``‖(I − u0u0ᴴ) exp(jc)‖²`` over real c by LM (the paper's fine-tune). The normal matrix is identity
    minus a rank-2 term, so each step is solved in O(n) with Woodbury. Returns (φ, loss, iterations)."""
    c = np.asarray(c0, float).copy()
    n = c.size

    def resid(cv):
        phi = np.exp(1j * cv)
        return phi, phi - u0 * np.vdot(u0, phi)

    phi, r = resid(c)
    f = float(np.vdot(r, r).real)
    lam = lam0
    it = 0
    for it in range(1, max_iter + 1):
        g = np.imag(np.conj(phi) * r)                                   # Jᵀ r
        v = np.conj(phi) * u0
        b = np.stack([v.real, v.imag], axis=1)                          # JᵀJ = I − B Bᵀ
        s = 1.0 + lam
        small = s * np.eye(2) - b.T @ b
        step = -(g + b @ np.linalg.solve(small, b.T @ g)) / s
        phi_new, r_new = resid(c + step)
        f_new = float(np.vdot(r_new, r_new).real)
        if f_new < f:
            c, phi, r = c + step, phi_new, r_new
            done = f - f_new < tol * max(f, 1e-300)
            f = f_new
            lam *= 0.3
            if done:
                break
        else:
            lam *= 10.0
            if lam > 1e16:
                break
    return phi, f / n, it


def _fit_linear(corr: np.ndarray, k: np.ndarray, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per chain, relative to chain 0: phase φ_m and slope per subcarrier s_m of ``corr·conj(corr[:,0])``.
    A coarse slope from the adjacent-subcarrier lag product (no unwrapping needed), then a least-squares line through
    the (now small, unwrapped) residual phase: the lag product alone telescopes to the band edges and is ~10x noisier."""
    rel = corr * np.conj(corr[:, :1])
    adj = np.flatnonzero(np.diff(k) == 1)
    coarse = np.angle(np.sum(np.conj(rel[adj]) * rel[adj + 1], axis=0))          # rad per subcarrier
    deslope = rel * np.exp(-1j * np.outer(k, coarse))
    phase0 = np.angle(np.sum(deslope, axis=0))
    resid = np.angle(deslope * np.exp(-1j * phase0)[None, :])                    # (K, M), small
    kc = k - k.mean()
    fine = (kc @ resid) / float(kc @ kc)
    offset = resid.mean(axis=0) - fine * k.mean()
    return wrap_phase(phase0 + offset), coarse + fine


def wrap_phase(x: np.ndarray) -> np.ndarray:
    return np.angle(np.exp(1j * np.asarray(x)))


@dataclass
class CalibrationReport:
    """Diagnostics of one calibration run."""

    n_frames: int
    n_columns: int
    loss_closed_form: float
    loss_lm: float | None
    lm_iterations: int | None
    median_residual: float
    downweighted_fraction: float
    chain_phase_rad: np.ndarray
    chain_delay_s: np.ndarray


def _solve(frames: Sequence[Prepared], aoa_rad: np.ndarray | None, array: ArrayGeometry, rx_id: str,
           method: str, model: str, lm_starts: int) -> tuple[Calibration, CalibrationReport]:
    if not frames:
        raise CalibrationError("no usable frames for calibration")
    ref = frames[0]
    frames = [f for f in frames if np.array_equal(f.rx_chains, ref.rx_chains) and f.bw_mhz == ref.bw_mhz
              and f.chan == ref.chan]
    if ref.rx_chains.size < 2:
        raise CalibrationError("calibration needs at least two receive chains")
    if aoa_rad is not None:
        aoa_rad = np.asarray(aoa_rad)[:len(frames)]
    y = _derotated_columns(frames, aoa_rad, array)
    if y.shape[1] < 2:
        raise CalibrationError("fewer than two usable CSI columns")
    k_sub, m = ref.csi.shape[:2]
    u0, w, resid = robust_principal(y)
    phi_cf = closed_form(u0)
    loss_cf = loss(phi_cf, u0)
    loss_lm, lm_it = None, None
    phi = phi_cf
    if method == "lm":
        rng = np.random.default_rng(0)
        best: tuple[np.ndarray, float, int] | None = None
        for s in range(lm_starts):
            per_chain = np.concatenate([[0.0], rng.uniform(-np.pi, np.pi, m - 1)]) if s else np.zeros(m)
            c0 = np.tile(per_chain, k_sub)                                     # index q·M + m
            cand, f, it = levenberg_marquardt(u0, c0)
            if best is None or f < best[1]:
                best = (cand, f, it)
        assert best is not None, "lm_starts >= 1"
        phi, _, lm_it = best
        loss_lm = loss(phi, u0)
    elif method != "closed_form":
        raise CalibrationError(f"unknown calibration method {method!r} (closed_form, lm)")
    corr = np.conj(phi).reshape(k_sub, m)                                       # correction = conj(F)
    k_idx = np.round(ref.baseband_hz / 312_500.0).astype(int)
    phase, slope = _fit_linear(corr, k_idx)
    if model == "linear":
        corr = np.exp(1j * (phase[None, :] + np.outer(k_idx, slope)))
    elif model != "per_subcarrier":
        raise CalibrationError(f"unknown calibration model {model!r} (linear, per_subcarrier)")
    corr = corr * np.conj(corr[:, :1]) / np.abs(corr[:, :1])                   # chain 0 is the phase reference
    full = np.ones((k_sub, max(array.n_chain_slots, int(ref.rx_chains.max()) + 1)), dtype=complex)
    full[:, ref.rx_chains] = corr
    # the correction is conj(F): chain phase offset φ_m = −phase, cable delay δ_m from the slope
    report = CalibrationReport(len(frames), y.shape[1], loss_cf, loss_lm, lm_it, float(np.median(resid)),
                               float(np.mean(w < 0.5)), -phase, slope / (2 * np.pi * 312_500.0))
    cal = Calibration(rx_id, ref.chan, ref.bw_mhz, full, array, f"{'wireless' if aoa_rad is not None else 'splitter'}"
                      f"/{method}/{model}", stats={"n_frames": len(frames), "n_columns": int(y.shape[1]),
                                                    "loss_closed_form": loss_cf, "loss_lm": loss_lm,
                                                    "median_residual": report.median_residual,
                                                    "downweighted_fraction": report.downweighted_fraction})
    return cal, report


def calibrate_wireless(frames: Sequence[Prepared], expected_aoa_rad: np.ndarray, array: ArrayGeometry,
                       rx_id: str = "", method: str = "closed_form", model: str = "linear",
                       lm_starts: int = 4) -> tuple[Calibration, CalibrationReport]:
    """On-robot calibration from uncalibrated prepared frames of one static transmitter and their expected AoAs."""
    if len(expected_aoa_rad) != len(frames):
        raise CalibrationError(f"{len(frames)} frames but {len(expected_aoa_rad)} expected bearings")
    return _solve(frames, np.asarray(expected_aoa_rad, float), array, rx_id, method, model, lm_starts)


def calibrate_splitter(frames: Sequence[Prepared], array: ArrayGeometry, rx_id: str = "",
                       method: str = "closed_form", model: str = "per_subcarrier") -> tuple[Calibration,
                                                                                            CalibrationReport]:
    """Static calibration from frames received through an equal-length cabled splitter (no AoA phase)."""
    return _solve(frames, None, array, rx_id, method, model, 4)


# --------------------------------------------------------------------------------------------------------------
# files


def _checksum(corr: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(corr, dtype=np.complex128).tobytes()).hexdigest()


def calibration_filename(rx_id: str, chan: int, bw_mhz: int) -> str:
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", rx_id) or "any"
    return f"{safe}-{int(chan)}-{int(bw_mhz)}{FILE_SUFFIX}"


def save_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write ``cal`` atomically to ``path`` (a directory gets the standard file name). Returns the file path."""
    path = Path(path)
    if path.is_dir():
        path = path / calibration_filename(*cal.key)
    path.parent.mkdir(parents=True, exist_ok=True)
    corr = np.ascontiguousarray(cal.correction, dtype=np.complex128)
    header = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "rx_id": cal.rx_id, "chan": int(cal.chan),
              "bw_mhz": int(cal.bw_mhz), "n_sub": corr.shape[0], "n_rx": corr.shape[1],
              "array": cal.array.to_dict() if cal.array is not None else None, "method": cal.method,
              "created_unix": cal.created_unix, "stats": cal.stats, "sha256": _checksum(corr)}
    blob = np.frombuffer(json.dumps(header, default=float).encode(), dtype=np.uint8)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, header=blob, correction=corr)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load_calibration(path: str | Path, expect_key: tuple[str, int, int] | None = None) -> Calibration:
    """Load and validate a calibration file (format, version, shape, bandwidth, checksum, optional key)."""
    from wiros.bearing.preprocess import subcarrier_plan

    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(bytes(z["header"]).decode())
            corr = np.array(z["correction"])
    except FileNotFoundError:
        raise CalibrationFileError(path, "file not found") from None
    except (OSError, ValueError, KeyError, UnicodeDecodeError, EOFError, zipfile.BadZipFile) as exc:
        raise CalibrationFileError(path, f"not a wiros calibration file: {exc}") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        raise CalibrationFileError(path, "not a wiros calibration file (format name)")
    if header.get("version") != FORMAT_VERSION:
        raise CalibrationFileError(path, f"unsupported calibration version {header.get('version')}")
    try:
        bw = int(header["bw_mhz"])
        n_sub = subcarrier_plan(bw).n_sub
    except Exception as exc:  # noqa: BLE001 - any bad bandwidth is a file problem here
        raise CalibrationFileError(path, f"bad bandwidth in header: {exc}") from None
    if corr.dtype != np.complex128 or corr.ndim != 2 or corr.shape != (n_sub, int(header.get("n_rx", -1))):
        raise CalibrationFileError(path, f"correction shape {corr.shape} does not match {bw} MHz "
                                         f"({n_sub} subcarriers x {header.get('n_rx')} chains)")
    if _checksum(corr) != header.get("sha256"):
        raise CalibrationFileError(path, "checksum mismatch (file corrupted)")
    if not np.allclose(np.abs(corr), 1.0, atol=1e-6):
        raise CalibrationFileError(path, "correction is not unit modulus")
    array = ArrayGeometry.from_dict(header["array"], str(path)) if header.get("array") else None
    if array is not None and array.n_chain_slots != corr.shape[1]:
        raise CalibrationFileError(path, "array geometry and correction disagree on the number of chains")
    cal = Calibration(str(header["rx_id"]), int(header["chan"]), bw, corr, array, str(header.get("method", "")),
                      float(header.get("created_unix", 0.0)), dict(header.get("stats") or {}))
    if expect_key is not None:
        rx, ch, b = expect_key
        if (ch, b) != (cal.chan, cal.bw_mhz) or (rx and cal.rx_id and rx != cal.rx_id):
            raise CalibrationFileError(path, f"calibration is for {cal.key}, expected {expect_key}")
    return cal


MAX_MISSING_KEYS = 256


class CalibrationStore:
    """Calibrations by (rx_id, chan, bw), from files and/or directories. ``resolve`` returns None for a missing
    key and records it in ``missing`` (for the status topic); a calibration with an empty rx_id matches any rx."""

    def __init__(self, calibrations: Iterable[Calibration] = ()) -> None:
        self._by_key: dict[tuple[str, int, int], Calibration] = {}
        # keys asked for but not loaded (for the status topic); bounded, most recent kept
        self.missing: dict[tuple[str, int, int], None] = {}
        for c in calibrations:
            self.add(c)

    @classmethod
    def from_paths(cls, paths: Iterable[str | Path]) -> "CalibrationStore":
        store = cls()
        for p in paths:
            p = Path(p)
            if p.is_dir():
                for f in sorted(p.glob(f"*{FILE_SUFFIX}")):
                    store.add(load_calibration(f))
            else:
                store.add(load_calibration(p))
        return store

    def add(self, cal: Calibration) -> None:
        self._by_key[cal.key] = cal

    def __len__(self) -> int:
        return len(self._by_key)

    def keys(self) -> list[tuple[str, int, int]]:
        return sorted(self._by_key)

    def resolve(self, rx_id: str, chan: int, bw_mhz: int) -> Calibration | None:
        cal = self._by_key.get((rx_id, int(chan), int(bw_mhz))) or self._by_key.get(("", int(chan), int(bw_mhz)))
        if cal is None:
            key = (rx_id, int(chan), int(bw_mhz))
            self.missing.pop(key, None)
            self.missing[key] = None
            while len(self.missing) > MAX_MISSING_KEYS:
                del self.missing[next(iter(self.missing))]
        return cal


__all__ = ["Calibration", "CalibrationReport", "CalibrationStore", "calibrate_splitter", "calibrate_wireless",
           "calibration_filename", "closed_form", "expected_aoa", "interpolate_poses", "levenberg_marquardt",
           "load_calibration", "loss", "read_poses_csv", "robust_principal", "save_calibration"]
