"""The batched receive path of ``UdpSource`` (receive slots, batch decode, MAC filter per distinct transmitter,
``FrameAssembler.push_batch``) against the per-datagram path: the same stamps, counters and frames."""

from __future__ import annotations

import random
import socket
import time

import numpy as np
import pytest

from test_frames_batch import frame_fields
from wiros.csi.channels import encode_chanspec
from wiros.csi.macfilter import MacFilter
from wiros.csi.nexmon import encode_datagram_4366c0
from wiros.csi.receiver import CsiReceiver
from wiros.csi.source import UdpSource
from wiros.csi.udp_slots import SO_TIMESTAMPNS, TIMESPEC, ReceiveSlots, timespec_s

ROUTER, FOREIGN = "127.0.0.1", "127.0.0.2"
ALL = [(c, s) for c in range(4) for s in range(4)]


def frame_payloads(mac: str, seq: int, bw: int, rng: np.random.Generator, chains=ALL) -> list[bytes]:
    nfft = int(bw * 3.2)
    return [encode_datagram_4366c0((rng.normal(size=nfft) + 1j * rng.normal(size=nfft)) * 1000.0, mac=mac,
                                   seq=seq << 4, core=c, nss=s, chanspec=encode_chanspec(36, bw),
                                   rssi_dbm=-30 - seq % 40) for c, s in chains]


def mutated_stream(seed: int, n_frames: int = 150) -> list[tuple[bytes, str]]:
    """(payload, sender) of frames from 3 transmitters, 20/80 MHz, with losses, duplicates, swaps, bad datagrams
    and a foreign sender."""
    r, rng = random.Random(seed), np.random.default_rng(seed)
    out: list[tuple[bytes, str]] = []
    for k in range(n_frames):
        mac = f"aa:bb:00:00:00:0{r.randrange(3)}" if r.random() > 0.2 else "cc:dd:00:00:00:01"
        payloads = frame_payloads(mac, k, 80 if r.random() > 0.2 else 20, rng)
        for p in payloads:
            if r.random() < 0.05:
                continue
            x = r.random()
            if x < 0.02:
                p = p[:r.randrange(len(p))]                  # truncated
            elif x < 0.03:
                p = p + bytes(r.choice((1, 2000, 5000)))     # oversized, also beyond the old 4096 B read
            elif x < 0.04:
                p = b"\x22" + p[1:]                          # bad magic
            out.append((p, FOREIGN if r.random() < 0.03 else ROUTER))
            if r.random() < 0.02:
                out.append((p, ROUTER))                      # duplicate
    for i in range(len(out) - 1):
        if r.random() < 0.03:
            out[i], out[i + 1] = out[i + 1], out[i]
    return out


@pytest.mark.parametrize("stamp", [None, lambda wall: 2.0 * wall - 1e9], ids=["wall", "mapped"])
def test_drain_gives_the_per_datagram_reads_stamps_and_lengths(udp_sockets, stamp):
    """Each datagram is first peeked as the old per-datagram read did (recvmsg, SO_TIMESTAMPNS parsed in Python),
    then drained: the same source, the same stamp bit for bit, the length capped one past the largest payload."""
    rx, tx = udp_sockets(rx=True), udp_sockets()
    slots = ReceiveSlots(4)
    for size in (274, 1042, 1043, 2000, 5000, 18):
        tx.sendto(bytes(range(256)) * (size // 256) + bytes(size % 256), rx.getsockname())
        time.sleep(0.002)
        data, anc, flags, addr = rx.recvmsg(8192, socket.CMSG_SPACE(TIMESPEC.size), socket.MSG_PEEK)
        ((level, kind, blob),) = anc
        assert (level, kind) == (socket.SOL_SOCKET, SO_TIMESTAMPNS)
        sec, nsec = TIMESPEC.unpack_from(blob)
        wall = sec + nsec * 1e-9
        got = slots.drain(rx, stamp)
        assert len(got) == 1 and got.src == [addr[0]]
        assert got.t[0] == (wall if stamp is None else stamp(wall))
        assert got.length[0] == min(size, 1043)
        assert got.payload(0) == data[:1043]


def test_stamps_converted_as_python_does():
    rng = np.random.default_rng(0)
    spec = np.stack([rng.integers(0, 2**34, 100_000) >> rng.integers(0, 35, 100_000), rng.integers(0, 10**9, 100_000)],
                    axis=1)
    spec[:3] = [[1_700_000_000, 999_999_999], [0, 1], [1_766_000_000, 123_456_789]]
    expected = [sec + nsec * 1e-9 for sec, nsec in spec.tolist()]
    assert timespec_s(spec).tolist() == expected


def test_drain_stops_at_the_slot_count_and_keeps_the_rest(udp_sockets):
    rx, tx = udp_sockets(rx=True), udp_sockets()
    for i in range(10):
        tx.sendto(bytes([i]) * 300, rx.getsockname())
    time.sleep(0.01)
    slots = ReceiveSlots(4)
    first, second = slots.drain(rx), None
    assert [first.payload(i)[0] for i in range(len(first))] == [0, 1, 2, 3]
    assert np.all(np.diff(first.t) >= 0)
    second = slots.drain(rx)                                 # reuses the slots: the first drain is consumed
    assert [second.payload(i)[0] for i in range(len(second))] == [4, 5, 6, 7]
    assert len(slots.drain(rx)) == 2 and len(slots.drain(rx)) == 0


def _sources(expected, n: int = 2) -> list[UdpSource]:
    out = []
    for _ in range(n):
        src = UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=10.0, expected_chains=expected)
        src.accept_mac = MacFilter.parse("aa:bb:*:*:*:*").matches
        out.append(src)
    return out


@pytest.mark.parametrize("expected", [ALL, None], ids=["4x4", "learned"])
def test_handle_batch_equals_per_datagram_handle(expected):
    """Chunks of a mutated stream through ``_handle_batch`` vs ``_handle`` one by one (with the node's MAC filter as
    ``accept_mac``): the same counters and frames."""
    for seed in range(3):
        items = [(p, s, 5000.0 + i * 1e-4) for i, (p, s) in enumerate(mutated_stream(seed))]
        one, many = _sources(expected)
        r = random.Random(seed)
        try:
            frames_one = [f for item in items for f in one._handle(*item)] + one.flush()
            frames_many, i = [], 0
            while i < len(items):
                n = r.choice((16, 17, 40, 320, 700))
                frames_many += many._handle_batch(items[i:i + n])
                i += n
            frames_many += many.flush()
            assert many.datagrams_received == one.datagrams_received == len(items)
            assert many.datagrams_decoded == one.datagrams_decoded > 0
            assert dict(many.drops) == dict(one.drops)
            assert {"foreign_source", "mac_filter", "truncated", "oversized", "bad_magic"} <= set(one.drops)
            assert len(frames_one) > 100
            assert [frame_fields(f) for f in frames_many] == [frame_fields(f) for f in frames_one]
        finally:
            one.close()
            many.close()


def test_socket_reads_equal_per_datagram_handling_of_what_was_read(udp_sockets):
    """Through a real socket (small and large wake-ups): ``read`` gives what ``_handle`` gives on the datagrams it
    drained, stamps included."""
    live, reference = _sources(ALL)
    drained: list[tuple[bytes, str, float]] = []
    drain = live._slots.drain

    def recording_drain(sock, stamp=None):
        got = drain(sock, stamp)
        drained.extend((got.payload(i), got.src[i], float(got.t[i])) for i in range(len(got)))
        return got
    live._slots.drain = recording_drain
    senders = {ROUTER: udp_sockets(ROUTER), FOREIGN: udp_sockets(FOREIGN)}
    plan = mutated_stream(7, n_frames=120)
    try:
        frames = []
        i = 0
        r = random.Random(8)
        while i < len(plan):
            n = r.choice((1, 3, 16, 100, 300))
            for p, s in plan[i:i + n]:
                senders[s].sendto(p, live.address)
            frames += live.read(0.05)
            i += n
        end = time.monotonic() + 5
        while len(drained) + (live.kernel_drops() or 0) < len(plan) and time.monotonic() < end:
            frames += live.read(0.05)
        frames += live.flush()
        assert len(drained) == len(plan) and live.kernel_drops() == 0
        expected = [f for item in drained for f in reference._handle(*item)] + reference.flush()
        assert live.datagrams_received == reference.datagrams_received == len(plan)
        assert dict(live.drops) == dict(reference.drops) and live.datagrams_decoded == reference.datagrams_decoded
        assert len(frames) > 50
        assert [frame_fields(f) for f in frames] == [frame_fields(f) for f in expected]
    finally:
        live.close()
        reference.close()


def test_receiver_mac_filter_applies_per_transmitter_and_follows_changes():
    """``CsiReceiver`` filters through ``accept_mac``; a new filter applies to the next batch."""
    src = UdpSource("127.0.0.1", 0, [ROUTER], expected_chains=ALL)
    rx = CsiReceiver(src, "aa:bb")
    rng = np.random.default_rng(1)
    try:
        items = [(p, ROUTER, 1.0 + i * 1e-4) for i, p in enumerate(
            frame_payloads("aa:bb:00:00:00:01", 1, 80, rng) + frame_payloads("cc:dd:00:00:00:01", 2, 80, rng))]
        assert [f.txmac for f in src._handle_batch(items)] == ["aa:bb:00:00:00:01"]
        assert src.drops == {"mac_filter": 16} and src.datagrams_decoded == 16
        rx.set_mac_filter("cc:dd:00:00:00:01")
        items = [(p, ROUTER, 2.0 + i * 1e-4) for i, p in enumerate(
            frame_payloads("aa:bb:00:00:00:01", 3, 80, rng) + frame_payloads("cc:dd:00:00:00:01", 4, 80, rng))]
        assert [f.txmac for f in src._handle_batch(items)] == ["cc:dd:00:00:00:01"]
        assert src.drops == {"mac_filter": 32}
    finally:
        rx.close()
