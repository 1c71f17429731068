"""Recordings of rf_msgs/Wifi: rosbag2 mcap/sqlite3 and ROS 1 round trips, layout, rclpy interop, bad files, CLI."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import data_file
from rosbags.rosbag1 import Writer as Ros1Writer
from rosbags.rosbag2 import Reader as Ros2Reader

from wiros.cli import main as wiros_main
from wiros.csi.bag import read_frames, wifi_message, wifi_typestore, write_frames
from wiros.csi.errors import CaptureError, ParameterError
from wiros.csi.frames import Frame, assemble
from wiros.csi.nexmon import decode_datagram, encode_datagram_4366c0
from wiros.csi.pcap import read_udp, write_pcap
from wiros.csi.wifi_msg import WIFI_TYPE, WifiMessageError, frame_from_wifi_fields, frame_to_wifi_fields


def make_frames() -> list[Frame]:
    """Frames covering 20/40/80 MHz, partial chain masks, unknown RSSI and several transmitters."""
    rng = np.random.default_rng(7)
    frames = []
    for i, (n_sub, bw, chan) in enumerate([(64, 20, 6), (128, 40, 38), (256, 80, 155), (64, 20, 11)]):
        valid = np.zeros((4, 4), dtype=bool)
        valid[: i + 1, : 1 + i % 2] = True
        csi = np.zeros((n_sub, 4, 4), dtype=complex)
        csi[:, valid] = rng.normal(size=(n_sub, valid.sum())) + 1j * rng.normal(size=(n_sub, valid.sum()))
        frames.append(Frame(csi=csi, valid=valid, txmac=f"02:00:00:00:00:{i:02x}", seq=(100 + i) << 4 | i,
                            chan=chan, bw_mhz=bw, rssi_dbm=None if i == 1 else -40 - i,
                            t=1_700_000_000.0 + 0.125 * i + 1e-6, rx_id=f"192.168.1.{i + 1}", fc=0x08 * i,
                            n_datagrams=int(valid.sum())))
    return frames


def assert_frames_equal(got: list[Frame], want: list[Frame]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert g.csi.shape == w.csi.shape
        assert np.array_equal(g.csi, w.csi)
        assert np.array_equal(g.valid, w.valid)
        assert (g.txmac, g.seq, g.chan, g.bw_mhz, g.rssi_dbm, g.rx_id, g.fc, g.n_datagrams) == \
            (w.txmac, w.seq, w.chan, w.bw_mhz, w.rssi_dbm, w.rx_id, w.fc, w.n_datagrams)
        assert g.t == pytest.approx(w.t, abs=1e-6)  # ns stamps; float64 at 1.7e9 s resolves ~0.24 us


@pytest.mark.parametrize("name,storage", [("rec.mcap", None), ("rec.db3", None), ("recdir", "mcap"),
                                          ("recdir", "sqlite3")])
def test_round_trip(tmp_path: Path, name: str, storage: str | None) -> None:
    frames = make_frames()
    out = tmp_path / name
    assert write_frames(out, frames, storage=storage) == len(frames)
    if out.is_dir():
        assert (out / "metadata.yaml").is_file()
    assert_frames_equal(list(read_frames(out)), frames)
    assert_frames_equal(list(read_frames(out, topic="/csi")), frames)
    if out.is_dir():  # the metadata file also names the recording
        assert_frames_equal(list(read_frames(out / "metadata.yaml")), frames)


def test_fortran_layout_against_hand_built_index() -> None:
    n_sub = 64
    csi = np.zeros((n_sub, 4, 4), dtype=complex)
    for sub in range(n_sub):
        for rx in range(4):
            for tx in range(4):
                csi[sub, rx, tx] = complex(sub + 1000 * rx + 100000 * tx, -(sub + 7 * rx + 11 * tx))
    frame = Frame(csi=csi, valid=np.ones((4, 4), bool), txmac="aa:bb:cc:dd:ee:ff", seq=16, chan=6, bw_mhz=20,
                  rssi_dbm=-50, t=1.5, rx_id="127.0.1.1")
    fields = frame_to_wifi_fields(frame)
    expect_re = np.empty(n_sub * 16)
    expect_im = np.empty(n_sub * 16)
    for sub in range(n_sub):
        for rx in range(4):
            for tx in range(4):
                k = sub + n_sub * rx + 4 * n_sub * tx
                expect_re[k] = sub + 1000 * rx + 100000 * tx
                expect_im[k] = -(sub + 7 * rx + 11 * tx)
    assert np.array_equal(fields["csi_real"], expect_re)
    assert np.array_equal(fields["csi_imag"], expect_im)
    assert (fields["n_sub"], fields["n_rows"], fields["n_cols"], fields["chan"], fields["bw"]) == (64, 4, 4, 6, 20)
    assert bytes(fields["txmac"]) == bytes.fromhex("aabbccddeeff")
    assert fields["header"] == {"stamp": {"sec": 1, "nanosec": 500_000_000}, "frame_id": "127.0.1.1"}
    assert (fields["ap_id"], fields["mcs"], fields["msg_id"], fields["seq_num"], fields["rx_id"]) == \
        (0, 0, 0, 16, "127.0.1.1")


def test_layout_in_recorded_bytes(tmp_path: Path) -> None:
    """The recorded message (decoded independently of wiros) has the upstream flat layout."""
    frame = make_frames()[2]
    write_frames(tmp_path / "one.mcap", [frame])
    store = wifi_typestore()
    with Ros2Reader(tmp_path / "one.mcap") as reader:
        (conn, _t, raw), = list(reader.messages())
        msg = store.deserialize_cdr(raw, conn.msgtype)
    assert conn.msgtype == WIFI_TYPE
    flat = np.asarray(msg.csi_real) + 1j * np.asarray(msg.csi_imag)
    sub, rx, tx = 17, 2, 1
    assert flat[sub + msg.n_sub * rx + 4 * msg.n_sub * tx] == frame.csi[sub, rx, tx]


def test_validity_from_nonzero_chains() -> None:
    frame = make_frames()[0]
    fields = frame_to_wifi_fields(frame)
    back = frame_from_wifi_fields(fields)
    assert np.array_equal(back.valid, frame.valid) and back.valid.sum() == 1


def test_small_matrix_is_padded_and_bad_lengths_raise() -> None:
    fields = frame_to_wifi_fields(make_frames()[0])
    small = np.arange(64 * 2 * 1, dtype=float) + 1
    fields.update(n_rows=2, n_cols=1, csi_real=small, csi_imag=np.zeros_like(small))
    frame = frame_from_wifi_fields(fields)
    assert frame.csi.shape == (64, 4, 4) and frame.valid[:2, 0].all() and frame.valid.sum() == 2
    assert frame.csi[5, 1, 0] == small[5 + 64]
    fields.update(csi_imag=np.zeros(3))
    with pytest.raises(WifiMessageError, match="csi_real/csi_imag"):
        frame_from_wifi_fields(fields)


def test_ros1_bag_round_trip(tmp_path: Path) -> None:
    frames = make_frames()
    store = wifi_typestore(ros1=True)
    path = tmp_path / "upstream.bag"
    with Ros1Writer(path) as writer:
        conn = writer.add_connection("/csi_server/csi", WIFI_TYPE, typestore=store)
        for f in frames:
            msg = wifi_message(frame_to_wifi_fields(f), store)
            writer.write(conn, int(f.t * 1e9), store.serialize_ros1(msg, WIFI_TYPE))
    assert_frames_equal(list(read_frames(path)), frames)
    assert_frames_equal(list(read_frames(path, topic="/csi_server/csi")), frames)


def test_rclpy_bytes_interoperate_with_rosbags() -> None:
    pytest.importorskip("rf_msgs.msg", reason="rf_msgs not built; run 'make setup'")
    from rclpy.serialization import deserialize_message, serialize_message
    from rf_msgs.msg import Wifi

    from wiros.ros.convert import frame_to_wifi_msg

    store = wifi_typestore()
    for frame in make_frames():
        from_rclpy = store.deserialize_cdr(serialize_message(frame_to_wifi_msg(frame)), WIFI_TYPE)
        assert_frames_equal([frame_from_wifi_fields(from_rclpy)], [frame])
        raw = store.serialize_cdr(wifi_message(frame_to_wifi_fields(frame), store), WIFI_TYPE)
        assert_frames_equal([frame_from_wifi_fields(deserialize_message(bytes(raw), Wifi))], [frame])


def _bag_files(tmp_path: Path) -> dict[str, Path]:
    frames = make_frames() * 20
    out = {"mcap": tmp_path / "good.mcap", "db3": tmp_path / "good.db3", "bag": tmp_path / "good.bag"}
    write_frames(out["mcap"], frames)
    write_frames(out["db3"], frames)
    store = wifi_typestore(ros1=True)
    with Ros1Writer(out["bag"]) as writer:
        conn = writer.add_connection("/csi", WIFI_TYPE, typestore=store)
        for i, f in enumerate(frames):
            writer.write(conn, i + 1, store.serialize_ros1(wifi_message(frame_to_wifi_fields(f), store), WIFI_TYPE))
    return out


@pytest.mark.parametrize("kind", ["mcap", "db3", "bag"])
@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_damaged_recordings_raise_capture_error(tmp_path: Path, kind: str, damage: str) -> None:
    good = _bag_files(tmp_path)[kind]
    bad = tmp_path / f"bad_{damage}.{kind}"
    data = good.read_bytes()
    if damage == "truncated":
        bad.write_bytes(data[: len(data) // 2])
    elif damage == "garbage":
        bad.write_bytes(data[:64] + bytes(range(256)) * 64)
    else:
        bad.write_bytes(b"")
    with pytest.raises(CaptureError) as info:
        list(read_frames(bad))
    assert str(bad) in str(info.value)


def test_not_a_recording(tmp_path: Path) -> None:
    for bad in (tmp_path / "missing.mcap", tmp_path / "notes.txt"):
        if bad.suffix == ".txt":
            bad.write_text("hello")
        with pytest.raises(CaptureError, match=str(bad)):
            list(read_frames(bad))
    empty_dir = tmp_path / "emptydir"
    empty_dir.mkdir()
    with pytest.raises(CaptureError, match="metadata.yaml"):
        list(read_frames(empty_dir))


def test_topic_selection_and_overwrite(tmp_path: Path) -> None:
    out = tmp_path / "t.mcap"
    write_frames(out, make_frames(), topic="/a/csi")
    with pytest.raises(CaptureError, match="/b/csi"):
        list(read_frames(out, topic="/b/csi"))
    assert len(list(read_frames(out, topic="/a/csi"))) == 4
    with pytest.raises(CaptureError, match="exists"):
        write_frames(out, make_frames())
    assert write_frames(out, make_frames()[:1], overwrite=True) == 1
    with pytest.raises(ParameterError):
        write_frames(tmp_path / "x.mcap", [], storage="sqlite3")


def _synthetic_pcap(path: Path) -> list[bytes]:
    rng = np.random.default_rng(3)
    payloads = []
    for seq in range(5):
        for core in range(3):
            csi = rng.normal(size=64) + 1j * rng.normal(size=64)
            payloads.append(encode_datagram_4366c0(csi, mac="02:aa:bb:cc:dd:ee", seq=seq << 4, core=core, nss=0,
                                                   chanspec=0x1006, rssi_dbm=-44))
    bad = [payloads[0][:100], b"\x22\x22" + payloads[0][2:]]
    records = [(1000.0 + 0.001 * i, p) for i, p in enumerate(payloads + bad)]
    write_pcap(path, records)
    return payloads


@pytest.mark.parametrize("out_name,extra", [("out.mcap", []), ("out.db3", []), ("outdir", ["--storage", "sqlite3"])])
def test_convert_cli_synthetic(tmp_path: Path, capsys, out_name: str, extra: list[str]) -> None:
    pcap = tmp_path / "synthetic.pcap"
    _synthetic_pcap(pcap)
    out = tmp_path / out_name
    assert wiros_main(["convert", str(pcap), str(out), *extra]) == 0
    captured = capsys.readouterr()
    assert "dropped 2 bad datagrams" in captured.err
    assert "bad_magic=1" in captured.err and "truncated=1" in captured.err
    frames = list(read_frames(out))
    assert len(frames) == 5
    assert all(f.valid[:3, 0].all() and f.valid.sum() == 3 for f in frames)
    assert [f.seq for f in frames] == [s << 4 for s in range(5)]
    assert wiros_main(["convert", str(pcap), str(out), *extra]) == 2  # exists, no --force: a clean error
    assert str(out) in capsys.readouterr().err


def test_convert_cli_real_capture(tmp_path: Path) -> None:
    pcap = data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap")
    records = read_udp(pcap)
    want = list(assemble(decode_datagram(p, t=float(t), src=s)
                         for t, s, p in zip(records.t, records.src, records.payloads)))
    assert want, "capture decodes to frames"
    for name in ("real.mcap", "real.db3"):
        out = tmp_path / name
        assert wiros_main(["convert", str(pcap), str(out)]) == 0
        assert_frames_equal(list(read_frames(out)), [
            Frame(**{**f.__dict__, "chanspec": 0, "chip": "4366c0", "n_datagrams": int(f.valid.sum())}) for f in want])


def test_truncated_copy_of_real_conversion(tmp_path: Path) -> None:
    pcap = data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap")
    out = tmp_path / "real.mcap"
    assert wiros_main(["convert", str(pcap), str(out)]) == 0
    cut = tmp_path / "cut.mcap"
    shutil.copy(out, cut)
    with cut.open("r+b") as f:
        f.truncate(cut.stat().st_size * 2 // 3)
    with pytest.raises(CaptureError, match=str(cut)):
        list(read_frames(cut))


def _describe(fielddef: tuple) -> str:
    kind, rest = fielddef
    if kind.name == "BASE":
        return rest[0]
    if kind.name == "NAME":
        return rest.split("/")[-1]
    inner, size = rest
    return f"{_describe(inner)}[{size if kind.name == 'ARRAY' else ''}]"


UPSTREAM_FIELDS = {  # ucsdwcsng/rf_msgs, field for field: compatibility with existing bags and nodes depends on it
    "Wifi": "Header header, uint8 ap_id, uint8[] txmac, uint8 chan, uint32 n_sub, uint8 n_rows, uint8 n_cols, "
            "uint8 bw, uint8 mcs, int32 rssi, uint32 fc, uint32 seq_num, float64[] csi_real, float64[] csi_imag, "
            "string rx_id, uint32 msg_id",
    "Bearing": "Header header, uint8 ap_id, uint8[] txmac, uint8 n_tx, uint8 n_rx, uint32 seq, int32[] rssi, "
               "float64[] aoa",
    "Station": "Header header, uint8[6] mac, int32 channel, int32 rssi",
    "AccessPoints": "Header header, Station[] aps",
}


@pytest.mark.parametrize("name", sorted(UPSTREAM_FIELDS))
def test_upstream_message_definitions_unchanged(name: str) -> None:
    _consts, fields = wifi_typestore().fielddefs[f"rf_msgs/msg/{name}"]
    assert ", ".join(f"{_describe(t)} {n}" for n, t in fields) == UPSTREAM_FIELDS[name]
