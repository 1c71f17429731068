"""Frame assembly: completeness, timeouts, interleaving, shared sequence numbers, bounded state."""

from __future__ import annotations

import numpy as np

from wiros.csi.channels import decode_chanspec
from wiros.csi.frames import FrameAssembler, assemble
from wiros.csi.nexmon import Datagram

CS20 = decode_chanspec(0x1006)


def dg(mac="02:00:00:00:00:01", seq=16, core=0, nss=0, t=0.0, src="127.0.0.2", value=1.0):
    csi = np.full(64, value, dtype=complex)
    csi[0] = value * 2  # DC in firmware order: lands at index 32 after fftshift
    return Datagram(mac, seq, core, nss, CS20, "4366c0", -40, 0, csi, t, src)


def test_complete_frame_is_emitted_immediately_with_expected_chains():
    asm = FrameAssembler(expected_chains=[(c, 0) for c in range(4)])
    out = []
    for c in range(4):
        out += asm.push(dg(core=c, t=0.001 * c, value=c + 1))
    assert len(out) == 1 and asm.n_pending == 0
    f = out[0]
    assert f.t == 0.0  # first datagram's receive time
    assert f.valid[:, 0].all() and not f.valid[:, 1:].any()
    assert f.csi.shape == (64, 4, 4)
    assert f.csi[32, 2, 0] == 6.0 and f.csi[0, 2, 0] == 3.0  # fftshifted: index 32 = DC


def test_last_frame_of_a_burst_is_flushed_not_lost():
    frames = list(assemble([dg(core=0), dg(core=1)], timeout_s=0.05))
    assert len(frames) == 1 and frames[0].valid[:2, 0].all()


def test_timeout_emits_incomplete_frame():
    asm = FrameAssembler(expected_chains=[(c, 0) for c in range(4)], timeout_s=0.05)
    assert asm.push(dg(core=0, t=1.0)) == []
    assert asm.poll(1.02) == []
    out = asm.poll(1.06)
    assert len(out) == 1 and out[0].valid.sum() == 1


def test_learned_chain_set_completes_later_frames():
    asm = FrameAssembler()
    first = []
    for c in (0, 1, 3):
        first += asm.push(dg(seq=16, core=c))
    first += asm.push(dg(seq=32, core=0))  # new seq closes the first frame
    assert len(first) == 1
    out = asm.push(dg(seq=32, core=1)) + asm.push(dg(seq=32, core=3))
    assert len(out) == 1 and out[0].seq == 32  # complete once the learned {0,1,3} arrived


def test_interleaved_transmitters_are_kept_apart():
    seq = [dg(mac="02:00:00:00:00:0a", core=0), dg(mac="02:00:00:00:00:0b", core=0),
           dg(mac="02:00:00:00:00:0a", core=1), dg(mac="02:00:00:00:00:0b", core=1)]
    frames = list(assemble(seq))
    assert sorted(f.txmac for f in frames) == ["02:00:00:00:00:0a", "02:00:00:00:00:0b"]
    assert all(f.valid[:2, 0].all() for f in frames)


def test_shared_sequence_number_with_repeated_chain_starts_new_frame():
    seq = [dg(core=0, value=1), dg(core=1, value=1), dg(core=0, value=2), dg(core=1, value=2)]
    frames = list(assemble(seq))
    assert len(frames) == 2
    assert frames[0].csi[1, 0, 0] == 1 and frames[1].csi[1, 0, 0] == 2


def test_same_seq_from_two_routers_is_two_frames():
    frames = list(assemble([dg(src="127.0.0.2"), dg(src="127.0.0.3")]))
    assert sorted(f.rx_id for f in frames) == ["127.0.0.2", "127.0.0.3"]


def test_pending_state_is_bounded():
    asm = FrameAssembler(max_pending=8)
    emitted = []
    for i in range(100):
        emitted += asm.push(dg(mac=f"02:00:00:00:{i // 256:02x}:{i % 256:02x}"))
    assert asm.n_pending <= 8 and len(emitted) == 92


def test_phy_status_words_are_marked_invalid():
    d = dg()
    assert d.word_valid.sum() == 61 and not d.word_valid[28:31].any()
    (frame,) = assemble([d])
    k = np.flatnonzero(~frame.subcarrier_valid) - 32
    assert k.tolist() == [28, 29, 30]
