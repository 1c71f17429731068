"""Bad datagrams give a typed DecodeError (with a stable reason) or a counted drop, never another exception."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wiros.csi.errors import (BadChanspec, BadCoreStream, BadMagic, DecodeError, LengthMismatch, OversizedDatagram,
                              TruncatedDatagram, UnknownChip)
from wiros.csi.nexmon import decode_datagram, encode_datagram_4366c0
from wiros.csi.nexmon_batch import decode_batch


def _valid(bw: int = 20, chanspec: int = 0x1006) -> bytes:
    nfft = int(bw * 3.2)
    csi = np.exp(1j * np.linspace(0, 3, nfft)) * 1000.0
    return encode_datagram_4366c0(csi, mac="02:00:00:00:00:01", seq=16, core=1, nss=2, chanspec=chanspec,
                                  rssi_dbm=-40)


def _patch(payload: bytes, offset: int, fmt: str, value: int) -> bytes:
    b = bytearray(payload)
    struct.pack_into(fmt, b, offset, value)
    return bytes(b)


def test_valid_new_format_datagram_decodes():
    d = decode_datagram(_valid())
    assert (d.core, d.nss, d.seq, d.rssi_dbm, d.fc, d.chan, d.bw_mhz, d.chip) == (1, 2, 16, -40, 0, 6, 20, "4366c0")


@pytest.mark.parametrize("payload, error", [
    (b"", TruncatedDatagram),
    (_valid()[:100], TruncatedDatagram),
    (_valid(80, 0xE29B) + b"\0" * 4, OversizedDatagram),
    (_patch(_valid(), 0, "<H", 0x2222), BadMagic),
    (_patch(_valid(), 16, "<H", 0x1234), UnknownChip),
    (_patch(_valid(), 14, "<H", 0x2806), BadChanspec),     # bandwidth code 5 (160 MHz)
    (_patch(_valid(), 14, "<H", 0x4006 | (2 << 11)), BadChanspec),  # band bits 0x4000
    (_patch(_valid(), 14, "<H", 0xE29B), LengthMismatch),  # says 80 MHz, carries 64 words
    (_valid(80, 0xE29B)[:-2], LengthMismatch),
    (_patch(_valid(), 12, "<H", 0x0400), BadCoreStream),    # core 4 on a 4x4 chip
])
def test_bad_datagrams_raise_typed_errors(payload, error):
    with pytest.raises(error) as info:
        decode_datagram(payload)
    assert info.value.reason == error.reason
    assert str(info.value).startswith(error.reason)


def test_batch_counts_every_drop_by_reason():
    good = _valid()
    bad = [b"\x00" * 10, _patch(good, 0, "<H", 0), _patch(good, 16, "<H", 7), _patch(good, 14, "<H", 0x2806)]
    batches, drops = decode_batch([good, *bad, good])
    assert len(batches[64]) == 2
    assert drops == {"truncated": 1, "bad_magic": 1, "unknown_chip": 1, "bad_chanspec": 1}


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(min_size=0, max_size=1100))
def test_random_bytes_never_escape_as_untyped_errors(payload):
    try:
        decode_datagram(payload)
    except DecodeError:
        pass


@settings(max_examples=600, deadline=None)
@given(st.data())
def test_mutated_real_datagrams_decode_or_raise_typed(data):
    payload = bytearray(_valid(80, 0xE29B) if data.draw(st.booleans()) else _valid())
    for _ in range(data.draw(st.integers(1, 8))):
        pos = data.draw(st.integers(0, len(payload) - 1))
        payload[pos] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(payload)))
    payload = bytes(payload[:cut]) if data.draw(st.booleans()) else bytes(payload)
    try:
        d = decode_datagram(payload)
        assert d.csi.shape == (d.chanspec.nfft,) and np.all(np.isfinite(d.csi))
    except DecodeError:
        pass
    batches, drops = decode_batch([payload])
    assert sum(len(b) for b in batches.values()) + sum(drops.values()) == 1
