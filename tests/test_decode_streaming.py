"""``wiros decode --per-datagram`` streams the CSI (validate_batch -> PackedBatch.iter_csi -> wiros.npz.save_npz) and
maps the capture (read_udp(mapped=True)); the archive equals, member by member and byte for byte, the ``np.savez`` of
:func:`decode_batch`'s columns that the command wrote before, and each piece agrees with the all-at-once path."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
from conftest import data_file

from wiros.cli import main
from wiros.csi.errors import CaptureError
from wiros.csi.nexmon import decode_datagram, unpack_words
from wiros.csi.nexmon_batch import decode_batch, validate_batch
from wiros.csi.pcap import read_udp, write_pcap

CAPTURES = ["example_4366c0", "example_43455c0", "example_4358", "example_4339", "rtac86u_3core_20mhz_ch6_3tx"]


def _members(path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as z:
        return {name: z.read(name) for name in z.namelist()}


def _savez_of_decode_batch(path, capture, autoscale: bool, rx_id: str | None) -> None:
    """What ``wiros decode --per-datagram`` wrote before it streamed (the command's former body)."""
    (b,) = decode_batch(read_udp(capture), autoscale=autoscale)[0].values()
    src = b.src.astype(str) if rx_id is None else np.full(len(b), rx_id)
    np.savez(path, csi=b.csi, core=b.core, nss=b.nss, seq=b.seq, mac=b.mac.astype(str), rssi=b.rssi_dbm,
             chanspec=b.chanspec, chan=b.chan, bw=b.bw_mhz, chip=b.chip.astype(str), t=b.t, src=src)


@pytest.mark.parametrize("flags", [[], ["--autoscale", "--rx-id", "AP2"]], ids=["default", "autoscale-rx-id"])
@pytest.mark.parametrize("name", CAPTURES)
def test_per_datagram_archive_is_byte_identical_to_the_former_savez(tmp_path, name, flags, capsys):
    capture = data_file(f"nexmon/{name}.pcap")
    assert main(["decode", "--per-datagram", str(capture), "--out", str(tmp_path / "new.npz"), *flags]) == 0
    _savez_of_decode_batch(tmp_path / "old.npz", capture, "--autoscale" in flags, "AP2" if flags else None)
    new, old = _members(tmp_path / "new.npz"), _members(tmp_path / "old.npz")
    assert list(new) == list(old) and new == old
    assert "dropped 0 {}" in capsys.readouterr().out


def test_streamed_chunks_equal_the_whole_decode_and_share_one_buffer():
    records = read_udp(data_file("nexmon/example_4366c0.pcap"))
    (whole,) = decode_batch(records)[0].values()
    (packed,) = validate_batch(records)[0].values()
    for rows in (1, 7, 293, 1000):
        chunks = [c.copy() for c in packed.iter_csi(rows)]
        assert np.array_equal(np.concatenate(chunks), whole.csi) and len(chunks) == -(-293 // rows)
    first, second = list(packed.iter_csi(100))[:2]
    assert np.shares_memory(first, second)                    # bounded memory: the chunks reuse one buffer
    assert np.array_equal(packed.csi(10, 20), whole.csi[10:20])
    assert packed.unpack().seq.tolist() == whole.seq.tolist()


def test_a_batch_of_several_chips_decodes_each_with_its_format():
    payloads = []
    for name in ("example_4366c0", "example_4358", "example_4339"):                 # all 80 MHz: one nfft
        payloads += read_udp(data_file(f"nexmon/{name}.pcap")).payloads[:4]
    payloads = payloads[::2] + payloads[1::2]                                       # interleave the chips
    (packed,) = validate_batch(payloads)[0].values()
    assert packed.chip_names == ("4339", "4358", "4366c0")
    expected = np.stack([decode_datagram(p).csi for p in payloads])
    assert np.array_equal(np.concatenate([c.copy() for c in packed.iter_csi(5)]), expected)
    assert np.array_equal(decode_batch(payloads)[0][256].csi, expected)


@pytest.mark.parametrize("name", ["example_4366c0", "example_43455c0"])          # evenly spaced / padded records
def test_record_rows_are_the_payload_bytes(name):
    records = read_udp(data_file(f"nexmon/{name}.pcap"))
    index = np.arange(len(records))
    rows = records.rows(index, 100, 18)
    spaced = name == "example_4366c0"                                  # 18 of 566 records in the other are padded
    assert len(set(np.diff(records.offset).tolist())) == (1 if spaced else 2)
    assert np.shares_memory(rows, records.buffer) == spaced and not rows.flags.writeable
    assert [bytes(r) for r in rows] == [p[18:118] for p in records.payloads]
    assert [bytes(r) for r in records.rows(index[5:9], 6, 4)] == [p[4:10] for p in records.payloads[5:9]]


@pytest.mark.parametrize("name", CAPTURES)
def test_mapped_read_equals_the_plain_read(name):
    capture = data_file(f"nexmon/{name}.pcap")
    plain, mapped = read_udp(capture), read_udp(capture, mapped=True)
    for field in ("t", "src", "offset", "length", "record_bytes"):
        assert np.array_equal(getattr(plain, field), getattr(mapped, field))
    assert plain.payloads == mapped.payloads and plain.skipped == mapped.skipped


def _damaged(tmp_path):
    good = tmp_path / "good.pcap"
    write_pcap(good, [(1.0 + i, bytes(1042)) for i in range(3)])
    data = good.read_bytes()
    (tmp_path / "truncated.pcap").write_bytes(data[:-7])
    (tmp_path / "empty.pcap").write_bytes(b"")
    (tmp_path / "text.pcap").write_text("not a capture\n")
    (tmp_path / "dir.pcap").mkdir()
    return ["truncated.pcap", "empty.pcap", "text.pcap", "dir.pcap", "missing.pcap"]


def test_mapped_read_of_bad_files_fails_like_the_plain_read(tmp_path):
    for name in _damaged(tmp_path):
        errors = []
        for mapped in (False, True):
            with pytest.raises(CaptureError) as exc:
                read_udp(tmp_path / name, mapped=mapped)
            errors.append(str(exc.value))
        assert errors[0] == errors[1] and name in errors[0]


def test_unpack_words_out_is_checked_and_filled():
    words = np.frombuffer(read_udp(data_file("nexmon/example_4366c0.pcap")).payloads[0], "<u4", 256, 18)
    out = np.empty(256, complex)
    assert unpack_words(words, "4366c0", out=out) is out and np.array_equal(out, unpack_words(words, "4366c0"))
    assert unpack_words(words, "4366c0", True, out=out) is out and np.array_equal(out, unpack_words(words, "4366c0",
                                                                                                    True))
    for bad in (np.empty(255, complex), np.empty(256, np.complex64), np.empty(512, complex)[::2]):
        with pytest.raises(ValueError, match="needs C-contiguous complex128"):
            unpack_words(words, "4366c0", out=bad)
