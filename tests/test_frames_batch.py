"""``FrameAssembler.push_batch`` against ``push`` datagram by datagram: the same frames (CSI bit for bit, metadata
and its types, order), the same pending state and drops, on randomised streams with losses, duplicates,
reordering, retransmissions, interleaved transmitters and routers, bandwidth/chanspec changes, the pending bound,
learned and fixed chain sets, row selections (the MAC filter) and timeouts across batch boundaries."""

from __future__ import annotations

import dataclasses
import random

import numpy as np
import pytest

from wiros.csi.channels import decode_chanspec, encode_chanspec
from wiros.csi.frames import FrameAssembler
from wiros.csi.nexmon_batch import DatagramBatch

ALL = [(c, s) for c in range(4) for s in range(4)]
CHANSPECS = [encode_chanspec(36, 80), encode_chanspec(36, 20), encode_chanspec(40, 20), encode_chanspec(36, 40)]


def frame_fields(f) -> tuple:
    """Every field of a frame with its type, the arrays as dtype, shape and bytes."""
    out = []
    for field in dataclasses.fields(f):
        v = getattr(f, field.name)
        out.append((field.name, v.dtype.str, v.shape, v.tobytes()) if isinstance(v, np.ndarray) else
                   (field.name, type(v).__name__, v))
    return tuple(out)


def stream(r: random.Random, n_frames: int, macs: list[str], srcs: list[str], chains: list[tuple[int, int]],
           p_loss: float, p_dup: float, p_swap: float, p_cs: float) -> list[dict]:
    """Datagram descriptions (dicts of header fields) in arrival order."""
    rows: list[dict] = []
    seq = {m: r.randrange(4096) for m in macs}
    cs = {m: CHANSPECS[0] for m in macs}
    for _ in range(n_frames):
        mac, src = r.choice(macs), r.choice(srcs)
        if r.random() > 0.1:                       # else: a retransmission reusing the sequence number
            seq[mac] = (seq[mac] + r.choice((1, 1, 1, 2, 7))) % 4096
        if r.random() < p_cs:
            cs[mac] = r.choice(CHANSPECS)
        own = list(chains) if r.random() > 0.1 else r.sample(ALL, r.randint(1, 16))
        if r.random() < 0.3:
            r.shuffle(own)                         # out-of-order cores
        rssi = r.choice((-40.0, -71.0, float("nan")))
        fc = r.randrange(256)
        for core, nss in own:
            if r.random() < p_loss:
                continue
            d = dict(src=src, mac=mac, seq=seq[mac] << 4, core=core, nss=nss, chanspec=cs[mac], rssi=rssi, fc=fc)
            rows.append(d)
            if r.random() < p_dup:
                rows.append(dict(d))
    for i in range(len(rows) - 1):
        if r.random() < p_swap:                   # reordering across frames and transmitters
            rows[i], rows[i + 1] = rows[i + 1], rows[i]
    return rows


def as_batches(rows: list[dict], t: np.ndarray, rng: np.random.Generator) -> list[tuple[DatagramBatch, np.ndarray]]:
    """Rows as one DatagramBatch per nfft plus, per row, (batch number, row in it) in arrival order."""
    out, where = {}, []
    for i, d in enumerate(rows):
        nfft = decode_chanspec(d["chanspec"]).nfft
        out.setdefault(nfft, []).append((i, d))
        where.append((nfft, len(out[nfft]) - 1))
    batches = {}
    for nfft, items in out.items():
        cs = [decode_chanspec(d["chanspec"]) for _, d in items]
        col = (lambda name, dtype: np.array([d[name] for _, d in items], dtype=dtype))  # noqa: E731
        csi = rng.normal(size=(len(items), nfft)) + 1j * rng.normal(size=(len(items), nfft))
        batches[nfft] = DatagramBatch(
            t[[i for i, _ in items]], col("src", object), col("mac", object), col("seq", np.int64),
            col("core", np.int64), col("nss", np.int64), col("chanspec", np.int64),
            np.array([c.centre_channel for c in cs], np.int64), np.array([c.bw_mhz for c in cs], np.int64),
            np.array(["4366c0"] * len(items), dtype=object), col("rssi", float), col("fc", np.int64), csi)
    return [(batches[nfft], row) for nfft, row in where]


def run_both(seed: int, expected, max_pending: int, n_frames: int = 60, *, mixed_calls: bool = True) -> int:
    r = random.Random(seed)
    rng = np.random.default_rng(seed)
    macs = [f"02:00:00:00:00:{k:02x}" for k in range(r.randint(1, 4))]
    srcs = ["127.0.0.2", "127.0.0.3"][:r.randint(1, 2)]
    chains = [c for c in expected if c in ALL] if expected else ALL[:r.choice((4, 16))]
    rows = stream(r, n_frames, macs, srcs, chains, p_loss=r.choice((0, 0.05, 0.3)), p_dup=r.choice((0, 0.05)),
                  p_swap=r.choice((0, 0.02, 0.2)), p_cs=r.choice((0, 0.05)))
    t = np.cumsum(rng.exponential(0.004, size=len(rows))) + 1000.0
    where = as_batches(rows, t, rng)
    keep = [r.random() > 0.05 for _ in rows]       # a MAC filter's verdicts
    one = FrameAssembler(expected, timeout_s=0.05, rx_id="" if seed % 3 else "rx", max_pending=max_pending)
    many = FrameAssembler(expected, timeout_s=0.05, rx_id="" if seed % 3 else "rx", max_pending=max_pending)
    frames_one, frames_many = [], []
    i = checked = 0
    while i < len(rows):
        n = r.choice((1, 2, 5, 16, 17, 40, 200))  # chunks cut through frames: assembly spans batches
        chunk = [k for k in range(i, min(i + n, len(rows))) if keep[k]]
        for k in chunk:
            b, row = where[k]
            frames_one += one.push(b.datagram(row))
        if mixed_calls and r.random() < 0.2:      # datagram-wise pushes between batches share the state
            for k in chunk:
                b, row = where[k]
                frames_many += many.push(b.datagram(row))
        else:
            k0 = 0
            while k0 < len(chunk):                # runs of one batch, as UdpSource hands them over
                b = where[chunk[k0]][0]
                k1 = k0
                while k1 < len(chunk) and where[chunk[k1]][0] is b:
                    k1 += 1
                frames_many += many.push_batch(b, np.array([where[k][1] for k in chunk[k0:k1]], dtype=np.intp))
                k0 = k1
        i += n
        now = float(t[min(i, len(rows)) - 1]) + r.choice((0.0, 0.01, 0.06))
        frames_one += one.poll(now)
        frames_many += many.poll(now)
        assert list(one._pending) == list(many._pending)
        assert len(frames_many) == len(frames_one)
        assert [frame_fields(f) for f in frames_many[checked:]] == [frame_fields(f) for f in frames_one[checked:]]
        checked = len(frames_one)
    frames_one += one.flush()
    frames_many += many.flush()
    assert [frame_fields(f) for f in frames_many[checked:]] == [frame_fields(f) for f in frames_one[checked:]]
    assert dict(one._learned) == dict(many._learned)
    return len(frames_one)


@pytest.mark.parametrize("expected", [ALL, [(c, 0) for c in range(4)], [(0, 0), (1, 1), (5, 0)], [], None],
                         ids=["4x4", "4x1", "unreachable", "empty", "learned"])
def test_push_batch_equals_push_on_random_streams(expected):
    total = sum(run_both(seed, expected, max_pending=1024) for seed in range(40))
    assert total > 40 * 20


@pytest.mark.parametrize("expected", [ALL, None], ids=["4x4", "learned"])
def test_push_batch_equals_push_at_the_pending_bound(expected):
    """Two pending transmitters at most: the oldest is evicted inside batches."""
    for seed in range(40):
        run_both(100 + seed, expected, max_pending=2, n_frames=80)


def test_push_batch_only_batches():
    for seed in range(20):
        run_both(200 + seed, ALL, max_pending=1024, mixed_calls=False)


def test_a_clean_4x4_stream_takes_whole_runs_and_completes_each_frame():
    """The node's case: every frame complete, in order; a frame cut by the batch end completes in the next."""
    rows = [dict(src="127.0.0.2", mac="02:00:00:00:00:01", seq=k << 4, core=c, nss=s, chanspec=CHANSPECS[0],
                 rssi=-50.0, fc=8) for k in range(10) for c, s in ALL]
    rng = np.random.default_rng(0)
    t = 1000.0 + np.arange(len(rows)) * 1e-4
    (batch, _), = {id(b): (b, 0) for b, _ in as_batches(rows, t, rng)}.values()
    asm = FrameAssembler(ALL)
    first = asm.push_batch(batch, np.arange(40))
    assert [f.seq >> 4 for f in first] == [0, 1] and asm.n_pending == 1
    rest = asm.push_batch(batch, np.arange(40, 160))
    assert [f.seq >> 4 for f in rest] == list(range(2, 10)) and asm.n_pending == 0
    f = rest[0]
    assert f.valid.all() and f.n_datagrams == 16 and f.t == t[32] and f.rssi_dbm == -50 and f.fc == 8
    np.testing.assert_array_equal(f.csi[:, 2, 3], np.fft.fftshift(batch.csi[32 + 2 * 4 + 3]))
    assert np.array_equal(first[0].csi[:, 1, 1], np.fft.fftshift(batch.csi[5]))
