"""``wiros localize`` for transmitters heard by several unsynchronised routers (synthetic, no data files).

Three APs at known poses hear every frame of a phone; each router stamps with its own clock (offsets 0 / +0.2 /
−0.35 s plus a small drift), so the same frame carries different ``t`` at each router but the same 802.11 sequence
number. Association by sequence number must recover the frames; association by time must not be trusted when the
transmitter moves.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from kidnapped.associate import associate, choose_mode, resolve_mode, transmission_arrays
from kidnapped.aps import AccessPoint, write_aps
from kidnapped.config import LocalizerConfig
from kidnapped.solver import (FIX_COLUMNS, SUMMARY_COLUMNS, Fix, localize, localize_report, read_fixes,
                              read_fixes_csv, summarize, write_fixes_csv)
from wiros.bearing.io import write_bearings_csv
from wiros.bearing.types import Bearing
from wiros.cli import main as wiros_main

APS = [AccessPoint("ap1", "r1", "02:00:00:00:00:01", (0.0, 0.0), math.radians(45.0)),
       AccessPoint("ap2", "r2", "02:00:00:00:00:02", (10.0, 0.0), math.radians(135.0)),
       AccessPoint("ap3", "r3", "02:00:00:00:00:03", (5.0, 9.0), math.radians(-90.0))]
OFFSETS_S = (0.0, 0.2, -0.35)
DRIFT_S_PER_S = (0.0, 2e-4, -3e-4)
PHONE = "aa:bb:cc:00:00:01"
STILL = np.array([4.0, 3.5])


def _frames(path, n: int, rate_hz: float, *, noise_deg: float = 2.0, bias_deg=(0.0, 0.0, 0.0), seq0: int = 1,
            txmac: str = PHONE, seed: int = 0, with_seq: bool = True, jitter_s: float = 0.002) -> list[Bearing]:
    """Bearings of ``n`` frames sent at ``rate_hz`` from ``path(t_true) -> (n, 2)``, heard by every AP."""
    rng = np.random.default_rng(seed)
    t_true = np.arange(n) / rate_hz
    xy = path(t_true)
    out = []
    for a, (ap, off, drift, bias) in enumerate(zip(APS, OFFSETS_S, DRIFT_S_PER_S, bias_deg)):
        world = np.arctan2(xy[:, 1] - ap.xy_m[1], xy[:, 0] - ap.xy_m[0])
        aoa = world - ap.yaw_rad + np.radians(bias) + rng.normal(0.0, math.radians(noise_deg), n)
        t_rx = t_true * (1.0 + drift) + off + rng.uniform(0.0, jitter_s, n)
        for k in range(n):
            seq = (((seq0 + k) % 4096) << 4) if with_seq else 0
            out.append(Bearing(float(t_rx[k]), ap.rx_id, txmac, 36, 80, float("nan"),
                               float(math.remainder(aoa[k], 2 * math.pi)),
                               sigma_aoa_rad=math.radians(max(noise_deg, 1.0)), seq=seq))
    out.sort(key=lambda b: b.t)
    return out


def _still(t):
    return np.broadcast_to(STILL, (len(t), 2))


def _moving(t):                                  # 2 m/s around a circle of radius 2.5 m
    w = 2.0 / 2.5
    return np.c_[5.0 + 2.5 * np.cos(w * t), 3.5 + 2.5 * np.sin(w * t)]


def test_seq_association_groups_each_frame_across_routers():
    bearings = _frames(_still, 200, 10.0)
    trs = associate(bearings, APS, mode="seq")
    assert len(trs) == 200
    for tr in trs:
        assert tr.n_aps == 3 and tr.txmac == PHONE
        assert len({b.seq >> 4 for b in tr.bearings.values()}) == 1
        assert tr.t == min(b.t for b in tr.bearings.values())          # the reference time: the earliest member
        # the members are one frame: their router times differ by the clock offsets, not by a frame period
        t_true = [(tr.bearings[a].t - OFFSETS_S[a]) for a in range(3)]
        assert max(t_true) - min(t_true) < 0.02
    rep = localize_report(APS, bearings, association="auto")
    assert rep.association == "seq" and rep.n_groups == 200 and len(rep.fixes) == 200
    err = [math.hypot(f.x - STILL[0], f.y - STILL[1]) for f in rep.fixes]
    assert np.median(err) < 0.3                          # 2° at ~5 m is 0.17 m per bearing
    assert all(f.n_aps == 3 and f.txmac == PHONE for f in rep.fixes)


def test_seq_beats_time_for_a_moving_transmitter():
    bearings = _frames(_moving, 400, 20.0, noise_deg=1.0)
    cfg = LocalizerConfig(window_s=0.1)
    t_dense = np.arange(-1.0, 21.0, 0.005)
    path = _moving(t_dense)

    def path_error(f: Fix) -> float:
        # distance to the path within ±0.6 s of the fix: generous to time association, whose t is ambiguous
        near = np.abs(t_dense - f.t) <= 0.6
        return float(np.min(np.hypot(*(path[near] - [f.x, f.y]).T)))

    seq = localize(APS, bearings, config=cfg, association="seq")
    tim = localize(APS, bearings, config=cfg, association="time")
    e_seq = np.array([path_error(f) for f in seq])
    e_tim = np.array([path_error(f) for f in tim])
    assert len(seq) == 400 and len(tim) > 400
    assert np.median(e_seq) < 0.1
    assert np.median(e_tim) > 3 * np.median(e_seq)
    assert np.percentile(e_tim, 90) > 0.3


def test_sequence_number_wrap_splits_transmissions():
    # 5000 frames at 200 frames/s: the 12-bit number wraps after 4096 frames (20.5 s > the 10 s tolerance)
    bearings = _frames(_still, 5000, 200.0, seq0=4000)
    numbers = (4000 + np.arange(5000)) % 4096
    # number 0 with fragment 0 is a raw field of 0, which reads as "no sequence number": those frames are lost
    heard = numbers[numbers != 0]
    trs = associate(bearings, APS, mode="seq")
    assert len(trs) == len(heard) and all(tr.n_aps == 3 for tr in trs)
    by_key: dict[int, list[float]] = {}
    for tr in trs:
        by_key.setdefault(tr.seq12, []).append(tr.t)
    twice = [ts for ts in by_key.values() if len(ts) == 2]
    assert len(twice) == len(heard) - len(set(heard)) > 800
    assert all(19.0 < ts[1] - ts[0] < 22.0 for ts in twice)
    merged = associate(bearings, APS, mode="seq", seq_time_tolerance_s=100.0)   # too lax: wraps merge
    assert len(merged) == len(set(heard))


def test_duplicate_keeps_the_newest_and_seq_zero_is_no_sequence_number():
    bearings = _frames(_still, 20, 10.0)
    first = next(b for b in bearings if b.rx_id == "r2")
    dup = Bearing(first.t + 0.01, "r2", PHONE, 36, 80, -60.0, first.aoa_rad + 0.5, seq=first.seq)
    none = Bearing(first.t, "r1", PHONE, 36, 80, -60.0, 0.0, seq=0)
    trs = associate(bearings + [dup, none], APS, mode="seq")
    assert len(trs) == 20
    tr = next(tr for tr in trs if tr.seq12 == first.seq >> 4)
    assert tr.bearings[1] is dup
    assert none not in tr.bearings.values()


def test_auto_mode_selection_both_ways():
    with_seq = _frames(_still, 100, 10.0)
    assert choose_mode(with_seq, APS) == "seq" and resolve_mode("auto", with_seq, APS) == "seq"
    no_seq = _frames(_still, 100, 10.0, with_seq=False)
    assert choose_mode(no_seq, APS) == "time"
    assert associate(no_seq, APS, mode="auto") == []
    rep = localize_report(APS, no_seq, association="auto")
    assert rep.association == "time" and len(rep.fixes) > 0
    # only one router reports sequence numbers: nothing is shared, so time
    one = [b if b.rx_id == "r1" else Bearing(b.t, b.rx_id, b.txmac, 36, 80, b.rssi_dbm, b.aoa_rad, seq=0)
           for b in with_seq]
    assert choose_mode(one, APS) == "time"
    # unrelated per-router counters: keys rarely coincide (well below 20 % of a receiver's bearings)
    rng = np.random.default_rng(3)
    scrambled = [Bearing(b.t, b.rx_id, b.txmac, 36, 80, b.rssi_dbm, b.aoa_rad, seq=int(rng.integers(1, 4096)) << 4)
                 for b in with_seq]
    assert choose_mode(scrambled, APS) == "time"


def test_fix_covariance_columns_and_csv_formats(tmp_path):
    fixes = localize(APS, _frames(_still, 50, 10.0), association="seq")
    for f in fixes:
        cov = np.array([[f.cov_xx, f.cov_xy], [f.cov_xy, f.cov_yy]])
        assert np.all(np.linalg.eigvalsh(cov) > 0)
        assert f.sigma_xy == pytest.approx(math.sqrt((f.cov_xx + f.cov_yy) / 2), rel=1e-9)
    path = tmp_path / "fixes.csv"
    assert write_fixes_csv(path, fixes) == 50
    with open(path, newline="") as fh:
        assert tuple(next(csv.reader(fh))) == FIX_COLUMNS
    back = read_fixes(path)
    assert back[0].txmac == PHONE and back[0].n_aps == 3
    assert back[0].cov_xy == pytest.approx(fixes[0].cov_xy, rel=1e-4)
    full = read_fixes_csv(path, full=True)
    assert full.shape == (50, 9) and read_fixes_csv(path).shape == (50, 5)
    old = tmp_path / "old.csv"
    old.write_text("t,x,y,yaw,sigma_xy\n1.000000,2.0000,3.0000,,0.5000\n2.000000,2.1000,3.1000,0.10000,0.4000\n")
    arr = read_fixes_csv(old)
    assert arr.shape == (2, 5) and np.isnan(arr[0, 3]) and arr[1, 3] == pytest.approx(0.1)
    assert np.all(np.isnan(read_fixes_csv(old, full=True)[:, 5:8]))
    # a fix without covariance is summarised with sigma_xy² I
    s = summarize(read_fixes(old))[0]
    assert s.n_fixes == 2 and s.cov_xx > 0.4**2


def _inside_2_sigma(s, truth) -> bool:
    d = np.asarray(truth) - [s.x, s.y]
    cov = np.array([[s.cov_xx, s.cov_xy], [s.cov_xy, s.cov_yy]])
    return float(d @ np.linalg.solve(cov, d)) <= 4.0


def test_summary_ellipse_of_a_static_transmitter_contains_the_truth():
    # the same multipath every frame: a constant bias per AP on top of the noise; averaging must not hide it
    bearings = _frames(_still, 300, 10.0, noise_deg=3.0, bias_deg=(2.0, -1.5, 1.0))
    other = _frames(lambda t: np.broadcast_to([7.0, 5.0], (len(t), 2)), 100, 10.0, txmac="aa:bb:cc:00:00:02", seed=1)
    fixes = localize(APS, bearings + other, association="seq")
    sums = {s.txmac: s for s in summarize(fixes)}
    assert set(sums) == {PHONE, "aa:bb:cc:00:00:02"}
    s = sums[PHONE]
    assert s.n_fixes == 300 and _inside_2_sigma(s, STILL) and _inside_2_sigma(sums["aa:bb:cc:00:00:02"], [7.0, 5.0])
    mine = [f for f in fixes if f.txmac == PHONE]
    mean_trace = np.mean([f.cov_xx + f.cov_yy for f in mine])
    assert s.cov_xx + s.cov_yy >= mean_trace                        # not divided by the number of fixes
    lam = np.linalg.eigvalsh([[s.cov_xx, s.cov_xy], [s.cov_xy, s.cov_yy]])
    assert s.ellipse_a_m == pytest.approx(2 * math.sqrt(lam[1]))
    assert s.ellipse_b_m == pytest.approx(2 * math.sqrt(lam[0]))
    assert -90.0 < s.ellipse_angle_deg <= 90.0
    # outlier fixes (10 %) barely move the median and do not blow up the ellipse
    bad = [Fix(f.t, f.x + 8.0, f.y - 6.0, None, f.sigma_xy, f.cov_xx, f.cov_xy, f.cov_yy, PHONE, 3) for f in mine[:30]]
    s2 = summarize(mine + bad)[0]
    assert math.hypot(s2.x - s.x, s2.y - s.y) < 0.1 and s2.ellipse_a_m < 2 * s.ellipse_a_m


def _split_files(tmp_path, bearings):
    f1, f2 = tmp_path / "router1.csv", tmp_path / "routers23.csv"
    write_bearings_csv(f1, [b for b in bearings if b.rx_id == "r1"])
    write_bearings_csv(f2, [b for b in bearings if b.rx_id != "r1"])
    aps_yaml = tmp_path / "aps.yaml"
    write_aps(aps_yaml, APS)
    return aps_yaml, f1, f2


def test_cli_round_trip_two_bearings_files_and_summary(tmp_path, capsys):
    aps_yaml, f1, f2 = _split_files(tmp_path, _frames(_still, 120, 10.0))
    out, summary = tmp_path / "fixes.csv", tmp_path / "summary.csv"
    rc = wiros_main(["localize", "--aps", str(aps_yaml), "--bearings", str(f1), "--bearings", str(f2),
                     "--out", str(out), "--summary", str(summary)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "association seq (auto): 120 transmissions" in text
    fixes = read_fixes(out)
    assert len(fixes) == 120 and all(f.n_aps == 3 for f in fixes)
    with open(summary, newline="") as fh:
        rows = list(csv.DictReader(fh))
        assert tuple(rows[0]) == SUMMARY_COLUMNS
    assert len(rows) == 1 and rows[0]["txmac"] == PHONE and int(rows[0]["n_fixes"]) == 120
    assert math.hypot(float(rows[0]["x"]) - STILL[0], float(rows[0]["y"]) - STILL[1]) < 0.2
    # one file still works; time association on one router alone cannot fix
    rc = wiros_main(["localize", "--aps", str(aps_yaml), "--bearings", str(f2), "--out", str(out),
                     "--associate", "time"])
    assert rc == 0 and "association time (time)" in capsys.readouterr().out
    assert len(read_fixes(out)) > 0


def test_cli_error_exits(tmp_path, capsys):
    bearings = _frames(_still, 30, 10.0)
    aps_yaml, f1, f2 = _split_files(tmp_path, bearings)
    out = tmp_path / "fixes.csv"
    # one router only: every transmission has a single AP
    assert wiros_main(["localize", "--aps", str(aps_yaml), "--bearings", str(f1), "--out", str(out),
                       "--associate", "seq"]) == 2
    assert "no transmission heard by >= 2 APs" in capsys.readouterr().err
    # rx_ids that match no AP
    stray = tmp_path / "stray.csv"
    write_bearings_csv(stray, [Bearing(b.t, "router-x", b.txmac, 36, 80, b.rssi_dbm, b.aoa_rad, seq=b.seq)
                               for b in bearings])
    assert wiros_main(["localize", "--aps", str(aps_yaml), "--bearings", str(stray), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "no bearing's rx_id matches an AP in the APS file" in err and "router-x" in err and "r1" in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_transmission_arrays_one_column_per_ap():
    trs = associate(_frames(_still, 5, 10.0), APS, mode="seq")
    del trs[0].bearings[2]
    t, aoa, sigma, valid = transmission_arrays(trs, len(APS))
    assert t.shape == (5,) and aoa.shape == sigma.shape == valid.shape == (5, 3)
    assert valid.sum() == 14 and not valid[0, 2] and sigma[0, 2] > 0
    assert aoa[1, 0] == trs[1].bearings[0].aoa_rad
