"""Live UDP source and receiver core over loopback: assembly, source filtering, fuzzed input, MAC filter."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wiros.csi.channels import encode_chanspec
from wiros.csi.macfilter import MacFilter
from wiros.csi.nexmon import encode_datagram_4366c0
from wiros.csi.receiver import CsiReceiver
from wiros.csi.source import UdpSource, kernel_drops
from wiros.errors import ParameterError

ROUTER = "127.0.0.1"
OTHER = "127.0.0.2"   # a second loopback address: a "foreign" sender


def frame_datagrams(mac: str, seq: int, chan: int = 157, bw: int = 20, rssi: int = -40, chains=None):
    rng = np.random.default_rng(seq)
    nfft = int(bw * 3.2)
    chains = chains or [(c, s) for c in range(4) for s in range(4)]
    csi = {}
    out = []
    for core, nss in chains:
        x = (rng.normal(size=nfft) + 1j * rng.normal(size=nfft)) * 1000.0
        csi[(core, nss)] = x
        out.append(encode_datagram_4366c0(x, mac=mac, seq=seq, core=core, nss=nss,
                                          chanspec=encode_chanspec(chan, bw), rssi_dbm=rssi))
    return out, csi


def collect(rx, n_frames: int, deadline_s: float = 3.0):
    frames = []
    end = time.monotonic() + deadline_s
    while len(frames) < n_frames and time.monotonic() < end:
        frames += rx.poll(0.05)
    return frames


@pytest.fixture
def sender():
    socks = []

    def make(addr: str = ROUTER):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((addr, 0))
        socks.append(s)
        return s
    yield make
    for s in socks:
        s.close()


@pytest.fixture
def receiver():
    src = UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0.05, rcvbuf_bytes=1 << 20)
    rx = CsiReceiver(src)
    yield rx
    rx.close()


def test_frames_assembled_and_last_frame_not_lost(receiver, sender):
    s = sender()
    dest = receiver.source.address
    sent = {}
    for seq in (16, 32, 48):
        dgs, csi = frame_datagrams("aa:bb:cc:00:00:01", seq)
        sent[seq] = csi
        for d in dgs:
            s.sendto(d, dest)
    frames = collect(receiver, 3)
    assert [f.seq for f in frames] == [16, 32, 48]     # the third (last) frame came out by timeout/completion
    f = frames[-1]
    assert f.valid.all() and f.txmac == "aa:bb:cc:00:00:01" and f.chan == 157 and f.bw_mhz == 20
    assert f.rssi_dbm == -40 and f.rx_id == ROUTER
    np.testing.assert_allclose(f.csi[:, 2, 1], np.fft.fftshift(sent[48][(2, 1)]), rtol=2e-3, atol=1.0)
    assert abs(f.t - time.time()) < 5.0                 # a wall-clock receive stamp
    st_ = receiver.stats()
    assert st_.datagrams_received == 48 and st_.frames_emitted == 3 and st_.drops == {}
    assert st_.rcvbuf_bytes >= 1 << 20                  # granted size reported (Linux doubles the request)
    assert st_.kernel_drops == 0


def test_partial_frame_emitted_on_timeout(receiver, sender):
    s = sender()
    dgs, _ = frame_datagrams("aa:bb:cc:00:00:02", 64, chains=[(0, 0), (1, 0)])
    for d in dgs:
        s.sendto(d, receiver.source.address)
    frames = collect(receiver, 1)
    assert len(frames) == 1
    assert frames[0].valid.sum() == 2 and frames[0].valid[1, 0] and not frames[0].valid[3, 3]


def test_foreign_source_dropped_and_counted(receiver, sender):
    foreign = sender(OTHER)
    dgs, _ = frame_datagrams("aa:bb:cc:00:00:03", 80)
    for d in dgs:
        foreign.sendto(d, receiver.source.address)
    good = sender()
    dgs2, _ = frame_datagrams("aa:bb:cc:00:00:04", 96)
    for d in dgs2:
        good.sendto(d, receiver.source.address)
    frames = collect(receiver, 1)
    time.sleep(0.1)
    frames += receiver.poll(0.1)
    assert [f.txmac for f in frames] == ["aa:bb:cc:00:00:04"]
    assert receiver.stats().drops == {"foreign_source": 16}


def test_mac_filter_prefix_applied(receiver, sender):
    receiver.set_mac_filter("aa:bb:*:*:*:*")
    s = sender()
    for mac, seq in (("aa:bb:00:00:00:01", 16), ("cc:bb:00:00:00:01", 32), ("aa:bb:ff:00:00:02", 48)):
        for d in frame_datagrams(mac, seq)[0]:
            s.sendto(d, receiver.source.address)
    frames = collect(receiver, 2)
    time.sleep(0.1)
    frames += receiver.poll(0.1)
    assert sorted(f.txmac for f in frames) == ["aa:bb:00:00:00:01", "aa:bb:ff:00:00:02"]
    assert receiver.stats().drops == {"mac_filter": 16}
    with pytest.raises(ParameterError):
        receiver.set_mac_filter("aa:zz")
    assert str(receiver.mac_filter) == "aa:bb:*:*:*:*"   # a bad filter leaves the old one active


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.binary(min_size=0, max_size=1500), min_size=1, max_size=8))
def test_fuzzed_datagrams_counted_never_raise(receiver, sender, blobs):
    s = sender()
    before = receiver.stats()
    decoded_before = receiver.source.datagrams_decoded
    for b in blobs:
        s.sendto(b, receiver.source.address)
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        receiver.poll(0.02)
        now = receiver.stats()
        if now.datagrams_received - before.datagrams_received >= len(blobs):
            break
    after = receiver.stats()
    assert after.datagrams_received - before.datagrams_received == len(blobs)
    dropped = sum(after.drops.values()) - sum(before.drops.values())
    accepted = receiver.source.datagrams_decoded - decoded_before
    assert dropped + accepted == len(blobs)            # every datagram is either decoded or counted as a drop
    assert "decode_exception" not in after.drops


def test_mutated_valid_datagrams_counted_by_reason(receiver, sender):
    s = sender()
    good = frame_datagrams("aa:bb:cc:00:00:05", 16)[0][0]
    bad = [good[:100], good + b"\0" * 4, b"\x22\x22" + good[2:], good[:14] + b"\x00\x70" + good[16:],
           good + b"\0" * 3000]
    for b in bad:
        s.sendto(b, receiver.source.address)
    end = time.monotonic() + 2.0
    while receiver.stats().datagrams_received < len(bad) and time.monotonic() < end:
        receiver.poll(0.05)
    drops = receiver.stats().drops
    assert drops.get("truncated") == 1 and drops.get("bad_magic") == 1 and drops.get("bad_chanspec") == 1
    assert drops.get("length_mismatch", 0) + drops.get("oversized", 0) == 2
    assert receiver.stats().frames_emitted == 0


def test_bad_parameters_rejected():
    with pytest.raises(ParameterError):
        UdpSource("127.0.0.1", 70000, [ROUTER])
    with pytest.raises(ParameterError):
        UdpSource("127.0.0.1", 0, [])
    with pytest.raises(ParameterError):
        UdpSource("127.0.0.1", 0, ["no-such-host.invalid"])
    with pytest.raises(ParameterError):
        UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0)


def test_kernel_drops_reads_proc_for_socket():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 2048)
    s.bind(("127.0.0.1", 0))
    t = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for _ in range(200):
            t.sendto(b"x" * 1000, s.getsockname())
        drops = kernel_drops(s)
        assert drops is not None and drops > 0          # the tiny buffer overflowed
    finally:
        s.close()
        t.close()


@pytest.mark.parametrize("text,prefix", [("", b""), ("*:*:*:*:*:*", b""), ("aa:bb:*:*:*:*", b"\xaa\xbb"),
                                         ("AA:bb:cc", b"\xaa\xbb\xcc"), ("01:02:03:04:05:06", bytes(range(1, 7)))])
def test_mac_filter_syntax(text, prefix):
    f = MacFilter.parse(text)
    assert f.prefix == prefix
    assert f.matches(":".join(f"{b:02x}" for b in prefix.ljust(6, b"\x77")))
    assert MacFilter.parse(str(f)) == f


@pytest.mark.parametrize("text", ["aa:*:cc:*:*:*", "aa:bb:*", "aa:bb:cc:dd:ee:ff:00", "zz", "aa;rm -rf /",
                                  "a:b:c:d:e:f", "aa:bb:cc:dd:ee:f", "$(touch x)"])
def test_mac_filter_invalid(text):
    with pytest.raises(ParameterError):
        MacFilter.parse(text)
