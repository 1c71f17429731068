"""Golden tests of the nexmon decoder against real captures and the nexmon MATLAB reference decodes."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io as sio
from conftest import data_file

from wiros.csi.capture import iter_pcap_frames
from wiros.csi.channels import correct_subband_rotation
from wiros.csi.nexmon import decode_datagram
from wiros.csi.nexmon_batch import decode_batch
from wiros.csi.pcap import read_udp


def _decode_all(name: str, **kwargs):
    records = read_udp(data_file(f"nexmon/{name}.pcap"))
    return records, [decode_datagram(p, t=t, src=s, **kwargs) for p, t, s in zip(records.payloads, records.t,
                                                                              records.src)]


def _reference(name: str) -> np.ndarray:
    return sio.loadmat(data_file(f"nexmon/{name}.reference.mat"))["csi_buff"]


@pytest.mark.parametrize("name", ["example_4366c0", "example_4358"])
def test_autoscale_equals_matlab_reference_exactly(name):
    _, datagrams = _decode_all(name, autoscale=True)
    decoded = np.stack([d.csi for d in datagrams])
    ref = _reference(name)
    assert decoded.shape == ref.shape
    assert np.array_equal(decoded, ref)


def test_43455c0_int16_equals_reference_on_unpadded_frames():
    records, datagrams = _decode_all("example_43455c0", autoscale=True)
    padded = records.record_bytes != 1084
    assert padded.sum() == 18  # real captures carry 4 bytes of Ethernet trailer on some frames
    decoded = np.stack([d.csi for d in datagrams])
    ref = _reference("example_43455c0")
    assert np.array_equal(decoded[~padded], ref[:548])
    # the padded ones decode too, sized by the UDP length: same length and plausible values
    assert all(d.csi.shape == (256,) for d in datagrams)
    assert datagrams[0].rssi_dbm in (-58, -59) and datagrams[0].fc == 0x94 and datagrams[0].chip == "43455c0"


def test_default_scaling_keeps_reference_phase_and_wiros_scale():
    _, datagrams = _decode_all("example_4366c0")
    decoded = np.stack([d.csi for d in datagrams])
    ref = _reference("example_4366c0")
    strong = np.abs(ref) > 8  # the reference truncates small values
    assert np.max(np.abs(np.angle(decoded[strong] / ref[strong]))) < 0.1
    log_ratio = np.log2(np.abs(decoded[strong]) / np.abs(ref[strong]))
    assert 14.8 < np.median(log_ratio) < 15.4
    per_packet_spread = [np.ptp(np.log2(np.abs(decoded[i][strong[i]]) / np.abs(ref[i][strong[i]])))
                         for i in range(len(ref)) if strong[i].any()]
    assert max(per_packet_spread) <= 0.25


def test_4366c0_header_fields():
    _, datagrams = _decode_all("example_4366c0")
    d = datagrams[0]
    assert (d.chip, d.chan, d.bw_mhz, d.chanspec.band_ghz) == ("4366c0", 106, 80, 5.0)
    assert d.rssi_dbm is None and d.fc is None  # old 4-byte magic: no RSSI / FC
    assert d.mac == "18:83:bf:65:70:9f"
    assert {(x.core, x.nss) for x in datagrams} == {(0, 0)}
    assert len({x.seq for x in datagrams}) == 293


def test_4358_low_bit_core_stream_layout_and_one_frame():
    _, datagrams = _decode_all("example_4358")
    assert [(d.core, d.nss) for d in datagrams] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    frames = list(iter_pcap_frames(data_file("nexmon/example_4358.pcap")))
    assert len(frames) == 1
    assert frames[0].valid[:2, :2].all() and frames[0].valid.sum() == 4


def test_rtac86u_assembles_44_frames_with_cores_013():
    frames = list(iter_pcap_frames(data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap")))
    assert len(frames) == 44
    for f in frames:
        assert np.flatnonzero(f.valid_rx).tolist() == [0, 1, 3]
        assert not f.valid[2].any() and np.all(f.csi[:, 2, :] == 0)
        assert (f.chan, f.bw_mhz, f.txmac) == (6, 20, "3a:dd:a8:63:ab:39")
    times = [f.t for f in frames]
    assert times == sorted(times)


def test_rtac86u_inter_core_phase_matches_mutrack_processed():
    frames = list(iter_pcap_frames(data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap")))
    cells = sio.loadmat(data_file("nexmon/rtac86u_3core_20mhz_ch6.processed.mat"))["CSI_cell"]
    k = np.array([x for x in range(-28, 29) if x not in (0, -21, -7, 7, 21)])
    diffs = []
    for frame, cell in zip(frames, cells[:, 0]):
        ref = cell["CSI"][0, 0][:, 0, :]                    # (3 cores, 52)
        ours = frame.csi[k + 32][:, [0, 1, 3], 0].T          # (3 cores, 52)
        for c in (1, 2):
            diffs.append(np.angle((ours[c] / ours[0]) / (ref[c] / ref[0])))
    diffs_deg = np.degrees(np.abs(np.concatenate(diffs)))
    # muTrack smooths some subcarrier blocks during sanitisation; the others match the raw decode to < 0.05 deg.
    assert np.mean(diffs_deg < 0.05) > 0.4
    assert np.median(diffs_deg) < 0.1
    assert np.percentile(diffs_deg, 99) < 5.0


def test_three_transmitter_capture_groups_by_mac():
    frames = list(iter_pcap_frames(data_file("nexmon/rtac86u_3core_20mhz_ch6_3tx.pcap")))
    counts = {}
    for f in frames:
        counts[f.txmac] = counts.get(f.txmac, 0) + 1
        assert f.valid.sum() == 3  # cores 0, 1, 3 of one stream: never mixed across transmitters
    assert counts == {"40:4e:36:5c:0f:62": 185, "6c:b7:49:05:3e:f4": 13, "3a:dd:a8:63:ab:39": 5,
                      "b0:e5:ed:66:44:2f": 3}


def test_80mhz_pi_step_disappears_after_subband_rotation():
    frames = list(iter_pcap_frames(data_file("nexmon/example_4358.pcap")))
    csi = frames[0].csi                               # (256, 4, 4) fftshifted
    lo, hi = -65 + 128, -64 + 128
    for rx, tx in [(0, 0), (0, 1), (1, 0), (1, 1)]:
        raw_step = np.angle(csi[hi, rx, tx] / csi[lo, rx, tx])
        assert abs(raw_step) > 2.5
        fixed = correct_subband_rotation(csi, 80)
        assert abs(np.angle(fixed[hi, rx, tx] / fixed[lo, rx, tx])) < 0.6


def test_batch_decode_equals_streaming_decode():
    for name in ["example_4366c0", "example_43455c0", "rtac86u_3core_20mhz_ch6_3tx"]:
        records, datagrams = _decode_all(name)
        batches, drops = decode_batch(records.payloads, records.t, records.src)
        assert drops == {}
        (batch,) = batches.values()
        assert np.array_equal(batch.csi, np.stack([d.csi for d in datagrams]))
        assert batch.mac.tolist() == [d.mac for d in datagrams]
        assert batch.seq.tolist() == [d.seq for d in datagrams]
        assert [batch.datagram(i) .core for i in range(len(batch))] == [d.core for d in datagrams]


def test_batch_decode_of_capture_records_equals_list_decode():
    records = read_udp(data_file("nexmon/rtac86u_3core_20mhz_ch6_3tx.pcap"))
    direct, _ = decode_batch(records)
    listed, _ = decode_batch(records.payloads, records.t, records.src.tolist())
    assert np.array_equal(direct[64].csi, listed[64].csi) and direct[64].src.tolist() == listed[64].src.tolist()
