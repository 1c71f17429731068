"""Group AP-side bearings of several unsynchronised routers into transmissions (one 802.11 frame each).

Every router stamps bearings with its own clock: for the same frame the routers' ``t`` differ by up to a few hundred
ms and drift, so matching bearings by time pairs different frames as soon as the transmitter moves. A frame is
identified instead by its transmitter MAC and 12-bit sequence number (``Bearing.seq >> 4``; the low 4 bits of the
sequence-control field are the fragment number). ``seq == 0`` means "no sequence number" (captures that do not carry
one) and such bearings are not associated by sequence; a real frame with number 0 and fragment 0 is lost with them
(1 frame in 4096).

Modes of :func:`associate`:

- ``"seq"``: key ``(txmac, seq >> 4)``. The number wraps every 4096 frames, so members of a key whose times differ
  by more than ``seq_time_tolerance_s`` (default 10 s) from the key's earliest member start a new transmission. 10 s
  is far more than the router clock offsets (< 0.5 s) and far less than a wrap period at typical rates (4096 frames
  at 100 frames/s = 41 s; a phone sends far fewer frames than that).
- ``"time"``: the solver's snapshot windows (:func:`kidnapped.snapshot.snapshot_batch`); nothing is grouped here.
- ``"auto"``: ``"seq"`` when :func:`choose_mode` finds shared sequence numbers, else ``"time"``.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

from wiros.bearing.types import Bearing
from wiros.errors import ParameterError
from kidnapped.aps import AccessPoint

ASSOCIATIONS = ("auto", "seq", "time")
SEQ_TIME_TOLERANCE_S = 10.0
#: ``auto`` picks ``seq`` when at least this fraction of one receiver's bearings share a key with another receiver
MIN_SHARED_FRACTION = 0.2


@dataclass
class Transmission:
    """One frame heard by one or more APs.

    ``t`` is the reference time: the earliest member's ``t`` (on that router's clock). The routers' clocks disagree by
    up to a few hundred ms, so no member time is "the" time of the frame; the earliest one is deterministic and
    orders transmissions by when they were first heard. ``bearings`` maps AP index (into the AP list) to that AP's
    bearing of the frame (at most one per AP: the newest when a router reported duplicates)."""

    txmac: str
    t: float
    seq12: int
    bearings: dict[int, Bearing] = field(default_factory=dict)

    @property
    def n_aps(self) -> int:
        return len(self.bearings)


def ap_side(bearings: list[Bearing], aps: list[AccessPoint],
            robot_id: str | None = None) -> list[tuple[int, Bearing]]:
    """``(AP index, bearing)`` of the bearings received at an AP of ``aps`` (``rx_id``) from ``robot_id`` (``txmac``,
    case-insensitive; any transmitter when None)."""
    by_rx = {a.rx_id: i for i, a in enumerate(aps)}
    rid = robot_id.lower() if robot_id else None
    return [(by_rx[b.rx_id], b) for b in bearings
            if b.rx_id in by_rx and (rid is None or b.txmac.lower() == rid)]


def _group_seq(rows: list[tuple[int, Bearing]], seq_time_tolerance_s: float) -> list[Transmission]:
    keyed: dict[tuple[str, int], list[tuple[int, Bearing]]] = defaultdict(list)
    for a, b in rows:
        if b.seq != 0:
            keyed[(b.txmac.lower(), (int(b.seq) >> 4) & 0xFFF)].append((a, b))
    out: list[Transmission] = []
    for (mac, seq12), members in keyed.items():
        members.sort(key=lambda r: r[1].t)
        cur: Transmission | None = None
        for a, b in members:
            if cur is None or b.t - cur.t > seq_time_tolerance_s:      # a wrap: the same number, a later frame
                cur = Transmission(mac, float(b.t), seq12)
                out.append(cur)
            cur.bearings[a] = b                                        # sorted by t, so the newest duplicate wins
    out.sort(key=lambda tr: (tr.t, tr.txmac, tr.seq12))
    return out


def shared_fraction(bearings: list[Bearing], aps: list[AccessPoint], robot_id: str | None = None,
                    seq_time_tolerance_s: float = SEQ_TIME_TOLERANCE_S) -> float:
    """The largest fraction, over receivers, of one receiver's AP-side bearings (with or without a sequence number)
    that fall into a transmission heard by at least one other AP under ``"seq"`` association."""
    rows = ap_side(bearings, aps, robot_id)
    total = np.bincount([a for a, _ in rows], minlength=len(aps))
    shared = np.zeros(len(aps))
    for tr in _group_seq(rows, seq_time_tolerance_s):
        if tr.n_aps >= 2:
            for a in tr.bearings:
                shared[a] += 1
    frac = np.divide(shared, total, out=np.zeros(len(aps)), where=total > 0)
    return float(frac.max()) if len(frac) else 0.0


def choose_mode(bearings: list[Bearing], aps: list[AccessPoint], robot_id: str | None = None,
                seq_time_tolerance_s: float = SEQ_TIME_TOLERANCE_S,
                min_shared_fraction: float = MIN_SHARED_FRACTION) -> str:
    """``"seq"`` when at least two receivers carry bearings with the same ``(txmac, seq >> 4)`` (nonzero ``seq``) for
    at least ``min_shared_fraction`` of one receiver's bearings (:func:`shared_fraction`), else ``"time"``."""
    frac = shared_fraction(bearings, aps, robot_id, seq_time_tolerance_s)
    return "seq" if frac > 0 and frac >= min_shared_fraction else "time"


def resolve_mode(mode: str, bearings: list[Bearing], aps: list[AccessPoint], robot_id: str | None = None,
                 seq_time_tolerance_s: float = SEQ_TIME_TOLERANCE_S) -> str:
    """``mode`` itself, or for ``"auto"`` the result of :func:`choose_mode`."""
    if mode not in ASSOCIATIONS:
        raise ParameterError(f"association must be one of {ASSOCIATIONS}, got {mode!r}")
    return choose_mode(bearings, aps, robot_id, seq_time_tolerance_s) if mode == "auto" else mode


def associate(bearings: list[Bearing], aps: list[AccessPoint], robot_id: str | None = None, mode: str = "auto",
              seq_time_tolerance_s: float = SEQ_TIME_TOLERANCE_S) -> list[Transmission]:
    """AP-side bearings grouped into transmissions, sorted by reference time (see the module docstring).

    Only ``"seq"`` groups: for ``"time"`` (and ``"auto"`` resolving to it) the result is empty because time
    association is the solver's snapshot windows; use :func:`resolve_mode` to tell which one applies. Bearings
    without a sequence number (``seq == 0``) are left out. Transmissions heard by a single AP are kept."""
    if not seq_time_tolerance_s > 0:
        raise ParameterError(f"seq_time_tolerance_s must be positive, got {seq_time_tolerance_s!r}")
    if resolve_mode(mode, bearings, aps, robot_id, seq_time_tolerance_s) != "seq":
        return []
    return _group_seq(ap_side(bearings, aps, robot_id), seq_time_tolerance_s)


def transmission_arrays(transmissions: list[Transmission], n_aps: int
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Padded rows for :func:`kidnapped.snapshot.snapshot_rows`: ``t (N,)``, ``aoa_rad``, ``sigma_rad``, ``valid``
    ``(N, n_aps)`` with column ``a`` = AP ``a``."""
    N = len(transmissions)
    t = np.array([tr.t for tr in transmissions], dtype=float)
    aoa = np.zeros((N, n_aps))
    sigma = np.ones((N, n_aps))
    valid = np.zeros((N, n_aps), dtype=bool)
    for i, tr in enumerate(transmissions):
        for a, b in tr.bearings.items():
            aoa[i, a], sigma[i, a], valid[i, a] = b.aoa_rad, b.sigma_aoa_rad, True
    return t, aoa, sigma, valid


__all__ = ["ASSOCIATIONS", "MIN_SHARED_FRACTION", "SEQ_TIME_TOLERANCE_S", "Transmission", "ap_side", "associate",
           "choose_mode", "resolve_mode", "shared_fraction", "transmission_arrays"]
