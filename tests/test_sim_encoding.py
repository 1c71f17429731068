"""decode(encode(H)) == H within the packed-float quantisation; headers round trip exactly."""

import numpy as np
from hypothesis import given, settings, strategies as st

from wiros.csi.channels import encode_chanspec, nfft_for_bw
from wiros.csi.nexmon import decode_datagram, encode_datagram_4366c0, pack_words_4366c0, unpack_words
from wiros.sim.encoding import encode_frames, frame_payloads, mask_bits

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


@settings(max_examples=25, deadline=None)
@given(bw=st.sampled_from([20, 40, 80]), seed=st.integers(0, 2**32 - 1), n_frames=st.integers(1, 9),
       core_mask=st.integers(1, 15), nss_mask=st.integers(1, 15), status=st.booleans())
def test_batch_encoder_equals_per_datagram_encoder(bw, seed, n_frames, core_mask, nss_mask, status):
    rng = np.random.default_rng(seed)
    nfft = nfft_for_bw(bw)
    scale = 10.0 ** rng.uniform(-2, 8, (n_frames, 1, 1, 1))
    csi = scale * (rng.standard_normal((n_frames, 3, 2, nfft)) + 1j * rng.standard_normal((n_frames, 3, 2, nfft)))
    csi[:, :, :, rng.integers(0, nfft, 5)] = 0.0            # exact zeros encode as zero words
    seq = rng.integers(0, 1 << 17, n_frames)
    rssi = rng.integers(-200, 200, n_frames)
    phy = rng.integers(0, 256, (n_frames, 12), dtype=np.uint8) if status else None
    cores, streams = mask_bits(core_mask), mask_bits(nss_mask)
    cs = encode_chanspec(36, bw)
    got = encode_frames(csi, mac="02:00:5e:10:20:30", seq=seq, chanspec=cs, rssi_dbm=rssi, phy_status=phy,
                        cores=cores, streams=streams)
    want = [encode_datagram_4366c0(np.fft.ifftshift(csi[f, c, n]), mac="02:00:5e:10:20:30", seq=int(seq[f]), core=c,
                                   nss=n, chanspec=cs, rssi_dbm=int(np.clip(rssi[f], -128, 127)),
                                   phy_status=None if phy is None else phy[f].tobytes())
            for f in range(n_frames) for c in cores if c < 3 for n in streams if n < 2]
    assert got == want
