"""decode(encode(H)) == H within the packed-float quantisation; headers round trip exactly."""

import numpy as np
from hypothesis import given, settings, strategies as st

from wiros.csi.channels import encode_chanspec, nfft_for_bw
from wiros.csi.nexmon import decode_datagram, pack_words_4366c0, unpack_words
from wiros.sim.encoding import frame_payloads

mags = st.floats(min_value=1e-2, max_value=1e8)


@settings(max_examples=60, deadline=None)
@given(bw=st.sampled_from([20, 40, 80]), seed=st.integers(0, 2**32 - 1), scale=mags,
       seq=st.integers(0, 0xFFFF), rssi=st.integers(-128, 127),
       mac=st.binary(min_size=6, max_size=6), chan=st.sampled_from([36, 149]))
def test_round_trip(bw, seed, scale, seq, rssi, mac, chan):
    rng = np.random.default_rng(seed)
    nfft = nfft_for_bw(bw)
    h = scale * (rng.standard_normal((nfft, 2, 3)) + 1j * rng.standard_normal((nfft, 2, 3)))
    mac_s = ":".join(f"{b:02x}" for b in mac)
    cs = encode_chanspec(chan, bw)
    out = frame_payloads(h, mac=mac_s, seq=seq, chanspec=cs, rssi_dbm=rssi)
    assert [(c, n) for c, n, _ in out] == [(c, n) for c in range(2) for n in range(3)]
    for core, nss, payload in out:
        d = decode_datagram(payload)
        assert (d.mac, d.seq, d.core, d.nss, d.chanspec.raw, d.rssi_dbm, d.chip) == (mac_s, seq, core, nss, cs,
                                                                                        rssi, "4366c0")
        x = np.fft.fftshift(d.csi)
        ref = h[:, core, nss]
        bound = np.maximum(np.abs(ref.real), np.abs(ref.imag)) * 2.0**-11 * 1.0001 + 2.0**-10
        assert np.all(np.abs(x.real - ref.real) <= bound)
        assert np.all(np.abs(x.imag - ref.imag) <= bound)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 2047), st.integers(0, 2047), st.booleans(), st.booleans(),
                          st.integers(-32, 31)), min_size=1, max_size=64))
def test_canonical_words_round_trip(items):
    # canonical: nonzero magnitude with the smallest exponent that fits (max magnitude >= 1024), signs only on
    # nonzero parts, bits 30-31 clear
    words = []
    for re_m, im_m, re_s, im_s, e in items:
        top = max(re_m, im_m)
        if top == 0 or top < 1024 and e > -32:
            continue
        w = (int(re_s and re_m > 0) << 29) | (re_m << 18) | (int(im_s and im_m > 0) << 17) | (im_m << 6) | (e & 0x3F)
        words.append(w)
    if not words:
        return
    words = np.array(words, dtype=np.uint32)
    assert np.array_equal(pack_words_4366c0(unpack_words(words, "4366c0")), words)
