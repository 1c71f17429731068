""":class:`wiros.csi.udp_slots.ReceiveSlots` drains with one ``recvmmsg`` call on Linux: the same datagrams,
lengths, sources and stamps as one ``recvmsg_into`` per datagram (the path kept for other platforms)."""

from __future__ import annotations

import socket
import sys
import time

import numpy as np
import pytest

from wiros.csi.udp_slots import ReceiveSlots

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="recvmmsg is Linux only")
SENDERS = ("127.0.0.1", "127.0.0.3")


def _send(txs: list[socket.socket], rxs: list[socket.socket], n: int) -> list[tuple[bytes, str]]:
    """``n`` datagrams of varied sizes (empty, short, full, longer than a slot) from alternating senders, each to
    every receiver; returns (payload, sender) in order."""
    sent = []
    for i in range(n):
        size = (0, 18, 274, 1042, 1043, 3000)[i % 6]
        payload = bytes([i % 256]) * size
        tx = txs[i % len(txs)]
        for rx in rxs:
            tx.sendto(payload, rx.getsockname())
        sent.append((payload, tx.getsockname()[0]))
    time.sleep(0.02)
    return sent


def test_linux_drains_with_recvmmsg_by_default():
    assert ReceiveSlots(4).multi
    assert not ReceiveSlots(4, multi=False).multi


def test_recvmmsg_equals_one_read_per_datagram(udp_sockets):
    rx_multi, rx_each = udp_sockets(rx=True), udp_sockets(rx=True)
    txs = [udp_sockets(a) for a in SENDERS]
    sent = _send(txs, [rx_multi, rx_each], 40)
    before = time.time()
    multi, each = ReceiveSlots(64).drain(rx_multi), ReceiveSlots(64, multi=False).drain(rx_each)
    assert len(multi) == len(each) == len(sent)
    assert multi.src == each.src == [src for _, src in sent]
    assert multi.length.tolist() == each.length.tolist() == [min(len(p), 1043) for p, _ in sent]
    assert [multi.payload(i) for i in range(len(multi))] == [each.payload(i) for i in range(len(each))] \
        == [p[:1043] for p, _ in sent]
    # kernel stamps (the kernel's clock may be a little off time.time() in a VM): in arrival order, recent, as close
    # to each other as the two sockets' arrivals
    assert np.all(np.diff(multi.t) >= 0) and np.all(np.abs(multi.t - before) < 1.0)
    assert np.max(np.abs(multi.t - each.t)) < 0.01


@pytest.mark.parametrize("multi", [True, False])
def test_without_kernel_stamps_a_datagram_has_the_time_of_its_read(udp_sockets, multi):
    rx = udp_sockets(rx=True, stamps=False)
    _send([udp_sockets()], [rx], 5)
    before = time.time()
    got = ReceiveSlots(8, multi=multi).drain(rx, stamp=lambda wall: wall + 100.0)
    after = time.time()
    assert len(got) == 5
    assert np.all((got.t >= before + 100.0) & (got.t <= after + 100.0))


def test_recvmmsg_stops_at_the_slot_count_and_keeps_the_rest(udp_sockets):
    rx = udp_sockets(rx=True)
    _send([udp_sockets()], [rx], 10)
    slots = ReceiveSlots(4)
    sizes = [len(slots.drain(rx)) for _ in range(4)]
    assert sizes == [4, 4, 2, 0]


def test_recvmmsg_mapped_stamps_and_a_closed_socket(udp_sockets):
    rx = udp_sockets(rx=True)
    _send([udp_sockets()], [rx], 3)
    plain = ReceiveSlots(8)
    got = plain.drain(rx, stamp=lambda wall: 2.0 * wall)
    assert len(got) == 3 and np.all(np.abs(got.t / 2.0 - time.time()) < 1.0)
    rx.close()
    with pytest.raises(OSError):
        plain.drain(rx)
    with pytest.raises(OSError):
        ReceiveSlots(8, multi=False).drain(rx)
