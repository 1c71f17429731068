"""A recording cut off by ``kill -9`` of the writer mid-recording (wiros.csi.bag.write_frames in a child process).

Measured (see docs/reliability.md): with rosbags' writers nothing written before the kill is readable through
:func:`wiros.csi.bag.read_frames`: the rosbag2 directory has no metadata.yaml (written at close), the mcap file has
no footer/summary, and the sqlite3 rows are in an uncommitted transaction that the hot journal rolls back. The
strict xfails below turn into failures the day the writer flushes/chunks and the prefix survives.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from wiros.csi.bag import read_frames
from wiros.errors import InputFileError

pytestmark = [pytest.mark.slow, pytest.mark.timeout(90)]

WRITER = textwrap.dedent("""
    import sys, time, numpy as np
    from wiros.csi.bag import write_frames
    from wiros.csi.frames import Frame
    def gen():
        rng = np.random.default_rng(0)
        for i in range(1_000_000):
            csi = np.zeros((64, 4, 4), complex); csi[:, :, 0] = rng.normal(size=(64, 4))
            v = np.zeros((4, 4), bool); v[:, 0] = True
            yield Frame(csi, v, "02:00:00:00:00:01", 16 * (i % 4096), 38, 20, -40, 100.0 + 0.01 * i, "127.0.0.2")
            if i % 100 == 99:
                print(i + 1, flush=True); time.sleep(0.01)
    write_frames(sys.argv[1], gen(), storage=sys.argv[2])
""")


def _kill_mid_recording(path: Path, storage: str, n_min: int = 500) -> int:
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(path), storage], stdout=subprocess.PIPE, text=True,
                         start_new_session=True)
    written = 0
    try:
        while written < n_min:
            ready, _, _ = select.select([p.stdout], [], [], 30)
            assert ready and p.poll() is None, "writer stalled or died"
            written = int(p.stdout.readline())
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=10)
    return written


def _storage_file(d: Path, suffix: str) -> Path:
    files = sorted(d.glob(f"*{suffix}"))
    assert len(files) == 1, list(d.iterdir())
    return files[0]


@pytest.mark.parametrize("storage, suffix", [("mcap", ".mcap"), ("sqlite3", ".db3")])
def test_killed_recording_directory_is_a_named_error(tmp_path, storage, suffix):
    d = tmp_path / f"rec_{storage}"
    _kill_mid_recording(d, storage)
    with pytest.raises(InputFileError) as ei:
        list(read_frames(d))
    assert str(d) in str(ei.value) and "metadata.yaml" in str(ei.value)


def test_killed_mcap_storage_file_is_a_named_error(tmp_path):
    d = tmp_path / "rec_mcap"
    _kill_mid_recording(d, "mcap")
    f = _storage_file(d, ".mcap")
    with pytest.raises(InputFileError) as ei:
        list(read_frames(f))
    assert str(f) in str(ei.value)


@pytest.mark.xfail(strict=True, reason="rosbags writers keep everything until close(): nothing before a kill -9 "
                                       "survives (mcap: no summary; sqlite3: uncommitted transaction rolled back)")
@pytest.mark.parametrize("storage, suffix", [("mcap", ".mcap"), ("sqlite3", ".db3")])
def test_written_part_survives_kill(tmp_path, storage, suffix):
    d = tmp_path / f"rec_{storage}"
    written = _kill_mid_recording(d, storage)
    frames = list(read_frames(_storage_file(d, suffix)))
    assert len(frames) >= written // 2


@pytest.mark.xfail(strict=True, reason="a killed sqlite3 recording reads back as 0 frames without any error")
def test_killed_sqlite3_never_silently_empty(tmp_path):
    d = tmp_path / "rec_sqlite3"
    _kill_mid_recording(d, "sqlite3")
    f = _storage_file(d, ".db3")
    try:
        n = len(list(read_frames(f)))
    except InputFileError:
        return
    assert n > 0
