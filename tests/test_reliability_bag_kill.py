"""A recording cut off by ``kill -9`` keeps its written part (issue #8).

A child process records with :func:`wiros.csi.bag.write_frames` at a bounded rate and prints how many frames it has
written; the test kills it mid-recording. The cut-off recording must be refused by name (with the reindex hint),
and after :func:`wiros.csi.bag_repair.reindex` (Python API or ``wiros bag reindex``) read back as an exact prefix of
what the child wrote, losing at most one flush interval. Also: reindex leaves intact recordings alone, refuses what
it cannot recognise, and recovers monotonically more from longer prefixes of a file.
"""

from __future__ import annotations

import math
import os
import select
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2.storage_mcap import McapWriter

from wiros.cli import main as wiros_main
from wiros.csi.bag import RecorderInternalsError, read_frames, write_frames
from wiros.csi.bag_repair import reindex
from wiros.csi.bag_report import RepairReport
from wiros.csi.errors import CaptureError, ParameterError
from wiros.csi.frames import Frame

pytestmark = [pytest.mark.slow, pytest.mark.timeout(60)]

# Shared by the child (source text) and the test (exec'd below), so both make the same frames from the same seed.
FRAME_SOURCE = textwrap.dedent("""
    import numpy as np
    from wiros.csi.frames import Frame

    def make_frames(seed):
        rng = np.random.default_rng(seed)
        i = 0
        while True:
            csi = np.zeros((64, 4, 4), complex)
            csi[:, :, 0] = rng.normal(size=(64, 4)) + 1j * rng.normal(size=(64, 4))
            valid = np.zeros((4, 4), bool)
            valid[:, 0] = True
            yield Frame(csi, valid, "02:00:00:00:00:01", 16 * (i % 4096), 38, 20, -40, 100.0 + 0.01 * i, "127.0.0.2")
            i += 1
""")
_ns: dict = {}
exec(FRAME_SOURCE, _ns)  # noqa: S102 - our own constant source text
make_frames = _ns["make_frames"]

WRITER = FRAME_SOURCE + textwrap.dedent("""
    import sys, time
    from wiros.csi.bag import write_frames

    path, storage, flush_interval_s, rate_hz, seed, print_every = sys.argv[1:7]

    def paced():
        for i, frame in enumerate(make_frames(int(seed))):
            yield frame
            # resumed: frame i has been written; the sleep caps the rate at rate_hz
            time.sleep(1 / float(rate_hz))
            if (i + 1) % int(print_every) == 0:
                print(i + 1, flush=True)

    write_frames(path, paced(), storage=storage, flush_interval_s=float(flush_interval_s))
""")

SEED = 3
RATE_HZ = 200.0          # the child never writes faster (it sleeps 1 / RATE_HZ after each frame)
FLUSH_INTERVAL_S = 0.1
PRINT_EVERY = 50
N_MIN = 300              # kill once the child has reported at least this many written frames
# Messages not yet durable at the kill: at most RATE_HZ * FLUSH_INTERVAL_S + 1 written since the last flush (they are
# >= 1 / RATE_HZ apart), plus the one whose write triggers the next flush, lost if the kill lands inside that flush.
MAX_UNFLUSHED = math.floor(RATE_HZ * FLUSH_INTERVAL_S) + 2


def _kill_mid_recording(path: Path, storage: str) -> int:
    """Start the writer, SIGKILL it once it has reported >= N_MIN frames; returns the last count it printed."""
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(path), storage, str(FLUSH_INTERVAL_S), str(RATE_HZ),
                          str(SEED), str(PRINT_EVERY)], stdout=subprocess.PIPE, text=True, start_new_session=True)
    written = 0
    try:
        while written < N_MIN:
            ready, _, _ = select.select([p.stdout], [], [], 30)
            assert ready and p.poll() is None, "writer stalled or died"
            written = int(p.stdout.readline())
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    assert p.returncode == -signal.SIGKILL
    return written


def _wiros_command() -> list[str]:
    script = Path(sys.executable).with_name("wiros")
    return [str(script)] if script.is_file() else [sys.executable, "-c",
                                                   "import sys; from wiros.cli import main; sys.exit(main())"]


def _assert_frames_equal(got: list[Frame], want: list[Frame]) -> None:
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert np.array_equal(g.csi, w.csi) and np.array_equal(g.valid, w.valid)
        assert (g.txmac, g.seq, g.chan, g.bw_mhz, g.rssi_dbm, g.rx_id) == \
            (w.txmac, w.seq, w.chan, w.bw_mhz, w.rssi_dbm, w.rx_id)
        assert g.t == pytest.approx(w.t, abs=1e-6)


def _expected(n: int) -> list[Frame]:
    gen = make_frames(SEED)
    return [next(gen) for _ in range(n)]


def _snapshot(path: Path) -> dict[str, tuple[bytes, int]]:
    files = sorted(path.rglob("*")) if path.is_dir() else [path]
    return {str(f): (f.read_bytes(), f.stat().st_mtime_ns) for f in files if f.is_file()}


LAYOUTS = [  # (storage, output name, reindex through the CLI?) - each storage and each layout meets both routes
    ("mcap", "rec_dir", False), ("mcap", "rec.mcap", True), ("sqlite3", "rec_dir", True), ("sqlite3", "rec.db3", False),
]


@pytest.mark.parametrize("storage, name, via_cli", LAYOUTS)
def test_killed_recording_is_named_then_reindex_recovers_prefix(tmp_path, storage, name, via_cli):
    path = tmp_path / name
    written = _kill_mid_recording(path, storage)
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # the kill leaves no temp dir

    with pytest.raises(CaptureError) as ei:
        list(read_frames(path))
    msg = str(ei.value)
    assert str(path) in msg and "interrupted" in msg and f"wiros bag reindex {path}" in msg
    if path.is_dir():
        assert "metadata.yaml" in msg

    if via_cli:
        done = subprocess.run([*_wiros_command(), "bag", "reindex", str(path)], capture_output=True, text=True,
                              timeout=60)
        assert done.returncode == 0, done.stderr
        line = done.stdout.strip()
    else:
        report = reindex(path)
        assert isinstance(report, RepairReport) and report.changed and report.path == path
        assert report.storage == storage
        line = report.describe()

    frames = list(read_frames(path))
    n = len(frames)
    print(f"{storage} {name}: child printed {written}, recovered {n} (bound {written - MAX_UNFLUSHED})")
    assert n >= written - MAX_UNFLUSHED
    assert line.startswith(str(path)) and f"; {n} messages readable" in line
    seqs, times = [f.seq for f in frames], [f.t for f in frames]
    assert seqs[0] == 0 and times[0] == pytest.approx(100.0)
    assert all(b > a for a, b in zip(seqs, seqs[1:])) and all(b > a for a, b in zip(times, times[1:]))
    _assert_frames_equal(frames, _expected(n))


def test_hot_journal_is_rolled_back(tmp_path):
    """A db3 whose uncommitted pages reached the file (journal synced: hot) reads back as its committed part."""
    db = tmp_path / "rec.db3"
    assert write_frames(db, _expected(40)) == 40
    # a writer that spills a big uncommitted transaction to the file, then dies
    spill = textwrap.dedent("""
        import os, signal, sqlite3, sys
        conn = sqlite3.connect(sys.argv[1])
        conn.execute("PRAGMA cache_size=2")
        for _ in range(20):
            conn.execute("INSERT INTO messages (topic_id, timestamp, data) "
                         "SELECT topic_id, timestamp + 1000000000000, data FROM messages WHERE id <= 40")
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    assert subprocess.run([sys.executable, "-c", spill, str(db)], timeout=60).returncode == -signal.SIGKILL
    journal = tmp_path / "rec.db3-journal"
    assert journal.read_bytes()[:1] != b"\x00"  # premise: the journal is hot
    with pytest.raises(CaptureError, match="wiros bag reindex"):
        list(read_frames(db))
    report = reindex(db)
    assert report.messages == 40 and any("rolled the uncommitted transaction back" in a for a in report.actions)
    assert not journal.exists()
    _assert_frames_equal(list(read_frames(db)), _expected(40))


@pytest.mark.parametrize("name, storage", [("a.mcap", None), ("a.db3", None), ("d_mcap", "mcap"),
                                           ("d_db3", "sqlite3")])
def test_reindex_of_intact_recording_changes_nothing(tmp_path, name, storage):
    path = tmp_path / name
    write_frames(path, _expected(20), storage=storage)
    before = _snapshot(path)
    report = reindex(path)
    assert not report.changed and report.messages == 20 and report.bytes_truncated == 0
    assert "intact, left untouched" in report.describe()
    assert _snapshot(path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, offset, whole length) of the complete top-level mcap records after the header."""
    pos = 8 + 9 + struct.unpack_from("<Q", data, 9)[0]
    out = []
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + n > len(data):
            break
        out.append((op, pos, 9 + n))
        pos += 9 + n
    return out


@pytest.fixture(scope="module")
def many_chunks(tmp_path_factory) -> tuple[Path, int]:
    """An intact mcap of several chunks (rosbags closes a chunk at 1 MiB: ~60 of these 16 kB messages)."""
    path = tmp_path_factory.mktemp("chunks") / "full.mcap"
    n = 500
    write_frames(path, _expected(n))
    return path, n


def test_truncation_at_each_seventh_recovers_non_decreasing_prefixes(tmp_path, many_chunks):
    full, n_full = many_chunks
    data = full.read_bytes()
    counts = []
    for k in range(1, 8):
        cut = tmp_path / f"cut{k}.mcap"
        cut.write_bytes(data[: len(data) * k // 7])
        report = reindex(cut)
        frames = list(read_frames(cut))
        assert report.messages == len(frames)
        _assert_frames_equal(frames, _expected(len(frames)))
        counts.append(len(frames))
        if k < 7:
            assert report.changed and report.bytes_truncated > 0
        else:
            assert not report.changed
    assert counts == sorted(counts) and counts[0] > 0 and counts[-1] == n_full
    assert len(set(counts)) > 3  # the cuts really fall into different chunks


def test_damaged_last_chunk_is_dropped(tmp_path, many_chunks):
    full, _ = many_chunks
    data = bytearray(full.read_bytes())
    chunks = [(off, length) for op, off, length in _records(bytes(data)) if op == 0x06]
    assert len(chunks) >= 3
    last_off, last_len = chunks[-1]
    cut = bytearray(data[: last_off + last_len])  # footer and summary gone, last chunk complete...
    struct.pack_into("<Q", cut, last_off + 9 + 16, 12345)  # ...but its uncompressed size is wrong
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(cut))
    intact_prefix = tmp_path / "prefix.mcap"
    intact_prefix.write_bytes(bytes(data[: last_off]))
    expected = reindex(intact_prefix).messages
    report = reindex(path)
    assert report.messages == expected > 0
    assert report.bytes_truncated == last_len and "damaged chunk" in report.describe()
    assert len(list(read_frames(path))) == expected


@pytest.mark.parametrize("name, content", [
    ("random.mcap", None), ("random.db3", None), ("random.bin", None),
    ("header_cut.mcap", "header"), ("magic_only.mcap", "magic"), ("empty.mcap", b""),
])
def test_reindex_refuses_unrecognisable_files(tmp_path, many_chunks, name, content):
    path = tmp_path / name
    if content is None:
        content = np.random.default_rng(1).bytes(4096)
    elif content == "header":
        content = many_chunks[0].read_bytes()[:30]  # the header record is 43 bytes
    elif content == "magic":
        content = many_chunks[0].read_bytes()[:8]
    path.write_bytes(content)
    with pytest.raises(CaptureError) as ei:
        reindex(path)
    assert str(path) in str(ei.value)
    assert path.read_bytes() == content  # a failed repair leaves the file as it was
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_reindex_refuses_missing_and_empty_directory(tmp_path):
    with pytest.raises(CaptureError, match="no such file"):
        reindex(tmp_path / "missing.mcap")
    (tmp_path / "d").mkdir()
    with pytest.raises(CaptureError, match="exactly one"):
        reindex(tmp_path / "d")


def test_writer_error_flushes_the_written_part(tmp_path):
    def failing():
        yield from _expected(30)
        raise RuntimeError("source broke")

    for name in ("e.mcap", "e.db3"):
        path = tmp_path / name
        with pytest.raises(RuntimeError, match="source broke"):
            write_frames(path, failing(), flush_interval_s=3600.0)  # no periodic flush: only the one on error
        if name.endswith(".mcap"):  # left without its footer, like a killed recording
            with pytest.raises(CaptureError, match="interrupted"):
                list(read_frames(path))
            assert reindex(path).messages == 30
        else:  # committed on the error, then rosbags closes the connection: no journal is left
            assert not reindex(path).changed
        _assert_frames_equal(list(read_frames(path)), _expected(30))


@pytest.mark.parametrize("bad", [0, -1.0, float("nan"), float("inf"), "1", True])
def test_flush_interval_must_be_a_positive_number(tmp_path, bad):
    with pytest.raises(ParameterError, match="flush_interval_s"):
        write_frames(tmp_path / "x.mcap", _expected(1), flush_interval_s=bad)
    assert not (tmp_path / "x.mcap").exists()


def test_missing_rosbags_internals_fail_loudly(tmp_path, monkeypatch):
    monkeypatch.delattr(McapWriter, "close_chunk")
    with pytest.raises(RecorderInternalsError, match="0.11.9"):
        write_frames(tmp_path / "x.mcap", _expected(1))


def test_bag_cli_info_and_reindex_exit_codes(tmp_path, capsys, many_chunks):
    good = tmp_path / "good.mcap"
    shutil.copy(many_chunks[0], good)
    assert wiros_main(["bag", "info", str(good)]) == 0
    out = capsys.readouterr().out
    assert f"messages: {many_chunks[1]}" in out and "/csi" in out and "rf_msgs/msg/Wifi" in out
    assert "duration: 4.990 s" in out  # 500 frames 10 ms apart

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    assert wiros_main(["bag", "info", str(cut)]) == 2
    assert "wiros bag reindex" in capsys.readouterr().err

    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not a bag")
    assert wiros_main(["bag", "reindex", str(garbage), str(cut)]) == 1
    captured = capsys.readouterr()
    assert str(garbage) in captured.err and "error" in captured.err
    assert captured.out.startswith(str(cut)) and "messages readable" in captured.out
    assert 0 < len(list(read_frames(cut))) < many_chunks[1]
