"""The bearings CSV: one row per :class:`~wiros.bearing.types.Bearing`.

Columns ``t,rx_id,txmac,chan,bw,rssi,aoa_deg,aod_deg,sigma_deg`` (header row required):

- ``t``: seconds (capture time of the frame), ``rx_id``: receiver id, ``txmac``: transmitter MAC,
- ``chan``: centre channel, ``bw``: bandwidth in MHz, ``rssi``: dBm; empty or ``nan`` when the capture carries
  none (old nexmon headers have no RSSI),
- ``aoa_deg``: degrees, counter-clockwise from the receive array's +x axis toward the transmitter,
- ``aod_deg``: degrees in the transmit array frame toward the receiver; empty when there is none,
- ``sigma_deg``: 1-sigma AoA uncertainty in degrees; empty means unknown and reads as :data:`DEFAULT_SIGMA_DEG`
  (a typical real-room 20 MHz error, bench/RESULTS.md "Real captures").

Optional trailing columns written by :func:`write_bearings_csv` and accepted by the reader: ``sigma_aod_deg``,
``algorithm``, ``calibrated`` (0/1), ``seq``. Unknown extra columns are ignored.
"""

from __future__ import annotations

import csv
import math
import os
import tempfile
from pathlib import Path
from typing import Iterable, Literal, overload

import numpy as np

from wiros.bearing.types import Bearing
from wiros.errors import InputFileError

REQUIRED_COLUMNS = ("t", "rx_id", "txmac", "chan", "bw", "rssi", "aoa_deg", "aod_deg", "sigma_deg")
OPTIONAL_COLUMNS = ("sigma_aod_deg", "algorithm", "calibrated", "seq")
DEFAULT_SIGMA_DEG = 10.0


def _fmt(x: float | None, digits: int = 6) -> str:
    return "" if x is None else f"{x:.{digits}f}"


def write_bearings_csv(path: str | Path, bearings: Iterable[Bearing]) -> int:
    """Write bearings to ``path`` atomically (temp file + rename). Returns the number of rows written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    n = 0
    try:
        with os.fdopen(fd, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
            for b in bearings:
                w.writerow([f"{b.t:.6f}", b.rx_id, b.txmac, int(b.chan), int(b.bw_mhz), _fmt(b.rssi_dbm, 1),
                            _fmt(b.aoa_deg), _fmt(b.aod_deg), _fmt(b.sigma_aoa_deg),
                            _fmt(None if b.sigma_aod_rad is None else math.degrees(b.sigma_aod_rad)),
                            b.algorithm, int(bool(b.calibrated)), int(b.seq)])
                n += 1
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return n


@overload
def _float(row: dict, key: str, path: Path, line: int, allow_empty: Literal[False] = False,
           allow_nan: bool = False) -> float: ...
@overload
def _float(row: dict, key: str, path: Path, line: int, allow_empty: bool = False,
           allow_nan: bool = False) -> float | None: ...
def _float(row: dict, key: str, path: Path, line: int, allow_empty: bool = False,
           allow_nan: bool = False) -> float | None:
    raw = (row.get(key) or "").strip()
    if raw == "":
        if allow_empty:
            return None
        raise InputFileError(path, f"line {line}: column {key!r} is empty")
    try:
        value = float(raw)
    except ValueError:
        raise InputFileError(path, f"line {line}: column {key!r} is not a number: {raw!r}") from None
    if allow_nan and math.isnan(value):
        return value
    if not math.isfinite(value):
        raise InputFileError(path, f"line {line}: column {key!r} is not finite: {raw!r}")
    return value


def _rssi(row: dict, path: Path, line: int) -> float:
    value = _float(row, "rssi", path, line, allow_empty=True, allow_nan=True)
    return float("nan") if value is None else value


def read_bearings_csv(path: str | Path) -> list[Bearing]:
    """Read a bearings CSV (see module docstring). Raises :class:`InputFileError` naming the file and line."""
    path = Path(path)
    try:
        fh = open(path, newline="")
    except FileNotFoundError:
        raise InputFileError(path, "file not found") from None
    except OSError as exc:
        raise InputFileError(path, f"cannot open: {exc}") from None
    out: list[Bearing] = []
    with fh:
        try:
            reader = csv.DictReader(fh)
            header = reader.fieldnames
            if header is None:
                raise InputFileError(path, "line 1: empty file (expected a header row)")
            missing = [c for c in REQUIRED_COLUMNS if c not in [h.strip() for h in header]]
            if missing:
                raise InputFileError(path, f"line 1: header lacks columns {missing}")
            reader.fieldnames = [h.strip() for h in header]
            for row in reader:
                line = reader.line_num
                if None in row or any(row.get(c) is None for c in REQUIRED_COLUMNS):
                    raise InputFileError(path, f"line {line}: wrong number of fields")
                chan = _float(row, "chan", path, line)
                bw = _float(row, "bw", path, line)
                if chan != int(chan) or bw != int(bw):
                    raise InputFileError(path, f"line {line}: chan and bw must be integers")
                sigma = _float(row, "sigma_deg", path, line, allow_empty=True)
                sigma = DEFAULT_SIGMA_DEG if sigma is None else sigma
                if sigma <= 0:
                    raise InputFileError(path, f"line {line}: sigma_deg must be positive, got {sigma}")
                aod = _float(row, "aod_deg", path, line, allow_empty=True)
                sigma_aod = _float(row, "sigma_aod_deg", path, line, allow_empty=True) \
                    if "sigma_aod_deg" in row else None
                calibrated = (row.get("calibrated") or "0").strip() in ("1", "true", "True")
                seq_raw = (row.get("seq") or "0").strip() or "0"
                try:
                    seq = int(seq_raw)
                except ValueError:
                    raise InputFileError(path, f"line {line}: column 'seq' is not an integer: {seq_raw!r}") from None
                out.append(Bearing(
                    t=_float(row, "t", path, line), rx_id=row["rx_id"].strip(), txmac=row["txmac"].strip().lower(),
                    chan=int(chan), bw_mhz=int(bw), rssi_dbm=_rssi(row, path, line),
                    aoa_rad=float(np.deg2rad(_float(row, "aoa_deg", path, line))),
                    aod_rad=None if aod is None else float(np.deg2rad(aod)),
                    sigma_aoa_rad=float(np.deg2rad(sigma)),
                    sigma_aod_rad=None if sigma_aod is None else float(np.deg2rad(sigma_aod)),
                    algorithm=(row.get("algorithm") or "").strip(), calibrated=calibrated, seq=seq))
        except csv.Error as exc:
            raise InputFileError(path, f"line {reader.line_num}: malformed CSV: {exc}") from None
        except UnicodeDecodeError as exc:
            raise InputFileError(path, f"not a text CSV file: {exc}") from None
    return out


__all__ = ["DEFAULT_SIGMA_DEG", "OPTIONAL_COLUMNS", "REQUIRED_COLUMNS", "read_bearings_csv", "write_bearings_csv"]
