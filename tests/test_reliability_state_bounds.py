"""State per transmitter is bounded and expires: 10^5 distinct MACs through the UdpSource processing function
(decode + MAC filter + FrameAssembler), the FrameAssembler alone with learned chains, and the BearingPipeline.
Memory is checked through the structures' own sizes, and the Python heap (tracemalloc) must not grow with the
number of MACs (traced over the second half of the flood, after the bounded maps filled)."""

from __future__ import annotations

import gc
import tracemalloc

import numpy as np
import pytest

from wiros.arrays import rtac86u_ula
from wiros.bearing.pipeline import BearingPipeline
from wiros.bearing.types import Bearing
from wiros.csi.channels import encode_chanspec
from wiros.csi.frames import Frame, FrameAssembler
from wiros.csi.nexmon import decode_datagram, encode_datagram_4366c0
from wiros.csi.receiver import CsiReceiver
from wiros.csi.source import UdpSource

N_MACS = 100_000
ROUTER = "127.0.0.2"


def mac(i: int) -> str:
    return "02:%02x:%02x:%02x:%02x:%02x" % ((i >> 32) & 255, (i >> 24) & 255, (i >> 16) & 255, (i >> 8) & 255,
                                            i & 255)


def _template(bw: int = 20) -> bytes:
    rng = np.random.default_rng(0)
    nfft = int(bw * 3.2)
    return encode_datagram_4366c0((rng.normal(size=nfft) + 1j * rng.normal(size=nfft)) * 1000, mac=mac(0), seq=16,
                                  core=0, nss=0, chanspec=encode_chanspec(36, bw), rssi_dbm=-40)


def with_mac(template: bytes, i: int, seq: int = 16) -> bytes:
    b = bytearray(template)
    b[4:10] = bytes.fromhex(mac(i).replace(":", ""))
    b[10:12] = seq.to_bytes(2, "little")
    return bytes(b)


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_udp_source_state_bounded_under_mac_flood():
    src = UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0.05)     # chains learned per transmitter
    rx = CsiReceiver(src)
    tpl = _template()
    emitted = 0
    try:
        for i in range(N_MACS):
            emitted += len(src._handle(with_mac(tpl, i), ROUTER, 1000.0 + i * 1e-5))
        emitted += len(src.assembler.poll(1e9))
    finally:
        rx.close()
    asm = src.assembler
    assert src.datagrams_received == src.datagrams_decoded == N_MACS
    assert asm.n_pending == 0 and emitted == N_MACS          # every datagram became a (one-chain) frame
    assert len(asm._pending) <= asm.max_pending and len(asm._learned) <= asm.max_learned
    assert len(src.drops) == 0


@pytest.mark.timeout(120)
def test_heap_flat_with_the_number_of_macs():
    """Traced from an empty source: after the bounded maps filled (6,000 MACs) 20,000 more MACs add < 1 MB."""
    src = UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0.05)
    tpl = _template()
    sizes = {}
    gc.collect()
    tracemalloc.start()
    try:
        for i in range(26_000):
            src._handle(with_mac(tpl, i), ROUTER, 1000.0 + i * 1e-5)
            if i + 1 in (6_000, 26_000):
                gc.collect()
                sizes[i + 1] = tracemalloc.get_traced_memory()[0]
    finally:
        tracemalloc.stop()
        src.close()
    assert src.assembler.n_pending == src.assembler.max_pending      # the bound was reached
    assert sizes[26_000] - sizes[6_000] < 1_000_000, sizes


@pytest.mark.timeout(120)
def test_frame_assembler_pending_bounded_when_frames_never_complete():
    asm = FrameAssembler(expected_chains=[(c, s) for c in range(4) for s in range(4)], max_pending=256)
    tpl = _template()
    out = 0
    for i in range(N_MACS):
        out += len(asm.push(decode_datagram(with_mac(tpl, i), t=float(i), src=ROUTER)))
        assert asm.n_pending <= 256
    assert out == N_MACS - asm.n_pending                    # evicted frames are emitted, not lost
    assert len(asm.flush()) == 256 and asm.n_pending == 0


def _frame(i: int, t: float, bw: int = 80) -> Frame:
    nfft = int(bw * 3.2)
    rng = np.random.default_rng(i % 97)
    csi = np.zeros((nfft, 4, 4), complex)
    csi[:, :, 0] = np.exp(1j * rng.uniform(-np.pi, np.pi, (1, 4))) * np.ones((nfft, 1))
    valid = np.zeros((4, 4), bool)
    valid[:, 0] = True
    return Frame(csi, valid, mac(i), 16, 42 if bw == 80 else 36, bw, -40, t, ROUTER)


@pytest.mark.timeout(120)
def test_bearing_pipeline_windows_bounded_and_expire():
    pipe = BearingPipeline(rtac86u_ula(), "fft", window=3, max_transmitters=64, ttl_s=5.0)
    n = 2_000         # bearing estimation costs ~0.2 ms per frame; the state bound is reached after 64 MACs
    for i in range(n):
        pipe.process(_frame(i, 100.0 + i * 1e-3))
        assert pipe.n_transmitters <= 64
    assert pipe.n_in == n and pipe.n_out + sum(pipe.drops.values()) == n
    pipe.process(_frame(0, 100.0 + n * 1e-3 + 60.0))           # a minute later: everyone else expired
    assert pipe.n_transmitters == 1
    assert all(len(s.frames) <= 3 for s in pipe._state.values())


@pytest.mark.slow
@pytest.mark.timeout(120)
def test_bearing_pipeline_window_of_a_flood_of_macs_is_cheap_to_skip():
    """10^5 MACs through the pipeline's window bookkeeping (the estimator replaced by a constant so the test is
    about state, not CPU): state stays at max_transmitters."""

    class Const:
        def estimate(self, window, with_profile=False):
            from types import SimpleNamespace
            return SimpleNamespace(aoa_rad=0.1, sigma_aoa_rad=0.05, aod_rad=None, sigma_aod_rad=None, range_m=None,
                                   profile=None)

    pipe = BearingPipeline(rtac86u_ula(), "fft", window=2, max_transmitters=128, ttl_s=30.0)
    pipe.estimator = Const()
    for i in range(N_MACS):
        assert isinstance(pipe.process(_frame(i, 1.0 + i * 1e-4, bw=20)), Bearing)
    assert pipe.n_transmitters == 128 and pipe.n_out == N_MACS
