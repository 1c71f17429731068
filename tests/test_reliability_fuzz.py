"""One million fuzzed and mutated datagrams through the receive path: zero crashes, every datagram either decoded or
counted under a drop reason (``sum(drops) + decoded == sent``), at three levels:

1. 10^6 through the batched decoder (:func:`wiros.csi.nexmon_batch.decode_batch`, what the capture readers use) with every
   decoded datagram pushed through a :class:`~wiros.csi.frames.FrameAssembler`;
2. 10^5 of them through :meth:`UdpSource._handle` (the live receive loop's per-datagram processing: source filter,
   decode, MAC filter, assembly), whose per-reason counters must equal the batched decoder's on the same input
   (a differential check of the two decoders);
3. 10^4 through a real loopback socket into :class:`UdpSource` (from the router address and from a foreign one),
   accounting for kernel drops from ``/proc/net/udp``.

Seeds: datagrams of the real nexmon captures (``../shared/data/nexmon``, each skipped when absent) and simulated
4x4 datagrams at 20/40/80 MHz from the channel simulator.
"""

from __future__ import annotations

import random
import socket
import time
from collections import Counter

import numpy as np
import pytest

from conftest import data_dir
from wiros.csi.frames import FrameAssembler
from wiros.csi.nexmon import MAX_PAYLOAD_BYTES
from wiros.csi.nexmon_batch import decode_batch
from wiros.csi.pcap import read_udp
from wiros.csi.source import UdpSource

ROUTER, FOREIGN = "127.0.0.2", "127.0.0.9"
N_TOTAL = 1_000_000
N_HANDLE = 100_000
N_SOCKET = 10_000
CHUNK = 50_000
REAL = ["nexmon/example_4339.pcap", "nexmon/example_43455c0.pcap", "nexmon/example_4358.pcap"]
REASONS = {"truncated", "oversized", "bad_magic", "bad_chanspec", "length_mismatch", "unknown_chip",
           "bad_core_stream"}


def _simulated_seeds() -> list[bytes]:
    from wiros.sim.engine import Simulator
    from wiros.sim.scene import Scene
    out: list[bytes] = []
    for bw, ch in ((20, 36), (40, 36), (80, 36)):
        scene = Scene.from_dict({
            "name": f"fuzz-{bw}", "walls": [{"polygon": [[0, 0], [6, 0], [6, 5], [0, 5]], "reflection": -0.3}],
            "aps": [{"id": "ap", "mac": "02:00:00:00:01:01", "position": [1, 1], "array": "square_0019",
                     "channel": ch, "bw_mhz": bw, "rate_hz": 50}],
            "robots": [{"id": "r", "mac": "02:00:00:00:00:01", "array": "rtac86u_ula", "rx_id": ROUTER,
                        "trajectory": {"type": "static", "pose": [3, 2, 0]}}]})
        sim = Simulator(scene, seed=bw)
        sim.tune("r", ch, bw)
        out += [p for _, p in sim.datagrams("r", 0.0, 0.1)]
    return out


@pytest.fixture(scope="module")
def seeds() -> dict[str, list[bytes]]:
    real: list[bytes] = []
    for rel in REAL:
        path = data_dir() / rel
        if path.is_file():
            real += read_udp(path).payloads[:2000]
    sim = _simulated_seeds()
    assert len(sim) >= 3 * 16
    return {"real": real, "sim": sim}


class Mutator:
    """Structure-aware mutations of nexmon datagrams (header fields, lengths, splices, random bytes)."""

    def __init__(self, corpus: list[bytes], seed: int) -> None:
        self.corpus = corpus
        self.r = random.Random(seed)

    def one(self) -> bytes:
        r = self.r
        d = bytearray(r.choice(self.corpus))
        op = r.randrange(11)
        if op == 0:                                           # unmodified
            pass
        elif op == 1:                                         # bit flips in the 18-byte header
            for _ in range(r.randrange(1, 4)):
                i = r.randrange(18)
                d[i] ^= 1 << r.randrange(8)
        elif op == 2:                                         # random bytes anywhere
            for _ in range(r.randrange(1, 8)):
                d[r.randrange(len(d))] = r.getrandbits(8)
        elif op == 3:                                         # truncation
            d = d[:r.randrange(len(d))]
        elif op == 4:                                         # extension, sometimes oversized
            d += r.randbytes(r.choice((1, 3, 4, 256, MAX_PAYLOAD_BYTES, 3000)))
        elif op == 5:                                         # header of one, body of another
            d = d[:18] + bytearray(r.choice(self.corpus)[18:])
        elif op == 6:                                         # pure noise
            d = bytearray(r.randbytes(r.choice((0, 1, 17, 18, 274, 530, 1042, r.randrange(2000)))))
        elif op == 7:                                         # random chanspec
            d[14:16] = r.getrandbits(16).to_bytes(2, "little")
        elif op == 8:                                         # random chip id
            d[16:18] = r.getrandbits(16).to_bytes(2, "little")
        elif op == 9:                                         # random core/stream config
            d[12:14] = r.getrandbits(16).to_bytes(2, "little")
        else:                                                 # extreme CSI words (NaN/inf-prone exponents)
            for i in range(18, len(d) - 3, 4 * r.randrange(1, 64)):
                d[i:i + 4] = r.choice((b"\xff\xff\xff\xff", b"\x00\x00\x00\x80", r.randbytes(4)))
        return bytes(d)

    def many(self, n: int) -> list[bytes]:
        return [self.one() for _ in range(n)]


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_one_million_mutated_datagrams_all_accounted(seeds):
    corpus = seeds["real"] + seeds["sim"]
    mut = Mutator(corpus, seed=1)
    asm = FrameAssembler(timeout_s=0.05, rx_id=ROUTER)
    totals: Counter = Counter()
    decoded = frames = 0
    src = [ROUTER] * CHUNK
    for k in range(N_TOTAL // CHUNK):
        chunk = mut.many(CHUNK)
        t = 1000.0 + k + np.arange(CHUNK) * 1e-5
        batches, drops = decode_batch(chunk, t, src)
        n_ok = sum(len(b) for b in batches.values())
        assert sum(drops.values()) + n_ok == CHUNK, (k, drops, n_ok)
        assert set(drops) <= REASONS, drops
        totals.update(drops)
        decoded += n_ok
        for nfft, b in batches.items():
            assert b.csi.shape[1] == nfft
            for i in range(len(b)):
                frames += len(asm.push(b.datagram(i)))
        frames += len(asm.poll(1e12))
    assert sum(totals.values()) + decoded == N_TOTAL
    assert decoded > 0.2 * N_TOTAL and frames > 0
    assert len(totals) >= 6, totals               # the mutations reach most drop reasons
    assert asm.n_pending == 0


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_receive_loop_processing_matches_batched_decoder(seeds):
    corpus = seeds["real"] + seeds["sim"]
    mut = Mutator(corpus, seed=2)
    data = mut.many(N_HANDLE)
    # (the real captures were sent by 10.10.10.10; here every datagram is handed in as coming from the router)
    source = UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0.05)
    try:
        out = 0
        for i, d in enumerate(data):
            out += len(source._handle(d, ROUTER, 2000.0 + i * 1e-5))
            if i % 5000 == 0:
                out += len(source.assembler.poll(2000.0 + i * 1e-5))
        out += len(source.flush())
        assert source.datagrams_received == N_HANDLE
        assert sum(source.drops.values()) + source.datagrams_decoded == N_HANDLE
        assert "decode_exception" not in source.drops       # no decoder bug surfaced as a generic exception
        _, batch_drops = decode_batch(data, np.zeros(len(data)), [ROUTER] * len(data))
        assert dict(source.drops) == batch_drops
        assert out > 0
    finally:
        source.close()


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_ten_thousand_through_the_socket_with_foreign_senders(seeds):
    corpus = seeds["real"] + seeds["sim"]
    mut = Mutator(corpus, seed=3)
    r = random.Random(4)
    plan = [(FOREIGN if r.random() < 0.1 else ROUTER, d) for d in mut.many(N_SOCKET)]
    valid_from_foreign = seeds["sim"][:16]
    plan += [(FOREIGN, d) for d in valid_from_foreign]
    source = UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0.05, rcvbuf_bytes=8 << 20)
    frames = []
    socks = {a: socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for a in (ROUTER, FOREIGN)}
    try:
        for a, s in socks.items():
            s.bind((a, 0))
        dest = source.address
        for i in range(0, len(plan), 200):              # bursts well inside the receive buffer
            for a, d in plan[i:i + 200]:
                socks[a].sendto(d, dest)
            frames += source.read(0.0)
        end = time.monotonic() + 10
        while source.datagrams_received + (source.kernel_drops() or 0) < len(plan) and time.monotonic() < end:
            frames += source.read(0.05)
        frames += source.flush()
        kdrops = source.kernel_drops() or 0
        assert source.datagrams_received + kdrops == len(plan)
        assert sum(source.drops.values()) + source.datagrams_decoded == source.datagrams_received
        n_foreign = sum(1 for a, _ in plan if a == FOREIGN)
        if kdrops == 0:
            assert source.drops["foreign_source"] == n_foreign
        assert all(f.rx_id == ROUTER for f in frames)     # nothing from the foreign sender was assembled
        assert frames and set(source.drops) <= REASONS | {"foreign_source"}
    finally:
        for s in socks.values():
            s.close()
        source.close()


def _frame_key(f) -> tuple:
    return (f.rx_id, f.txmac, f.seq, f.t, f.chanspec, f.rssi_dbm, f.fc, f.n_datagrams, f.csi.tobytes(),
            f.valid.tobytes())


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_batched_receive_path_equals_per_datagram_path(seeds):
    """A backlog drained in one wake-up goes through ``_handle_batch``; it must count and assemble exactly as the
    per-datagram ``_handle`` does, foreign senders, mutations, mixed bandwidths and MAC filter included."""
    corpus = seeds["real"] + seeds["sim"]
    mut = Mutator(corpus, seed=5)
    r = random.Random(6)
    items = [(d, FOREIGN if r.random() < 0.05 else ROUTER, 3000.0 + i * 1e-5) for i, d in enumerate(mut.many(20_000))]
    reject = lambda d: d.seq % 7 != 3  # noqa: E731 - a deterministic stand-in for the receiver's MAC filter
    one = UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0.05, accept=reject)
    many = UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0.05, accept=reject)
    try:
        frames_one, frames_many = [], []
        for item in items:
            frames_one += one._handle(*item)
        i = 0
        while i < len(items):
            n = r.randint(16, 700)
            frames_many += many._handle_batch(items[i:i + n])
            i += n
        frames_one += one.flush()
        frames_many += many.flush()
        assert many.datagrams_received == one.datagrams_received == len(items)
        assert many.datagrams_decoded == one.datagrams_decoded > 0
        assert dict(many.drops) == dict(one.drops)
        assert {"foreign_source", "mac_filter"} <= set(one.drops)
        assert len(frames_one) > 100
        assert [_frame_key(f) for f in frames_many] == [_frame_key(f) for f in frames_one]
    finally:
        one.close()
        many.close()
