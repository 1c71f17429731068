"""Corrupt, truncated and wrong-kind input files give a clear typed error naming the file and the problem:
bags (mcap, sqlite3, ROS 1), pcaps, calibration files, scene YAML, array YAML and both APS YAML readers.

Each case writes a damaged file, calls the loader, and requires a :class:`wiros.errors.InputFileError` (or
subclass) whose message contains the path and a non-empty problem. Anything else (a bare ``KeyError``,
``UnicodeDecodeError``, a hang, a silent empty result) fails the case.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from wiros.errors import InputFileError

RX = "127.0.0.2"


def _frames(n: int = 20):
    from wiros.csi.frames import Frame
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        csi = np.zeros((256, 4, 4), complex)
        csi[:, :, 0] = rng.normal(size=(256, 4)) + 1j * rng.normal(size=(256, 4))
        valid = np.zeros((4, 4), bool)
        valid[:, 0] = True
        out.append(Frame(csi, valid, "02:00:00:00:00:01", 16 * i, 42, 80, -40, 100.0 + 0.01 * i, RX))
    return out


def _bag(tmp: Path, suffix: str) -> Path:
    from wiros.csi.bag import write_frames
    p = tmp / f"rec{suffix}"
    write_frames(p, _frames(200))
    return p


def _truncate(p: Path, frac: float) -> Path:
    data = p.read_bytes()
    p.write_bytes(data[: int(len(data) * frac)])
    return p


def _calibration(tmp: Path) -> Path:
    from wiros.bearing.calibration import Calibration, save_calibration
    from wiros.arrays import rtac86u_ula
    corr = np.exp(1j * np.linspace(0, 1, 234 * 4)).reshape(234, 4)
    return save_calibration(Calibration(RX, 42, 80, corr, rtac86u_ula(), "test"), tmp)


def _pcap(tmp: Path) -> Path:
    from wiros.csi.pcap import write_pcap
    p = tmp / "cap.pcap"
    write_pcap(p, [(1.0 + i, bytes(1042)) for i in range(5)])
    return p


def _read_bag(p: Path):
    from wiros.csi.bag import read_frames
    return list(read_frames(p))


def _read_pcap(p: Path):
    from wiros.csi.pcap import read_udp
    return read_udp(p)


def _read_cal(p: Path):
    from wiros.bearing.calibration import load_calibration
    return load_calibration(p)


def _read_scene(p: Path):
    from wiros.sim.scene import Scene
    return Scene.load(p)


def _read_array(p: Path):
    from wiros.arrays import load_array
    return load_array(str(p))


def _read_aps_kidnapped(p: Path):
    from apps.kidnapped.aps import load_aps
    return load_aps(p)


def _read_aps_slam(p: Path):
    from apps.slam.io import read_aps_yaml
    return read_aps_yaml(p)


def _write(name: str, content: str | bytes) -> Callable[[Path], Path]:
    def make(tmp: Path) -> Path:
        p = tmp / name
        p.write_bytes(content if isinstance(content, bytes) else content.encode())
        return p
    return make


GARBAGE = bytes(range(256)) * 4
SCENE_OK = """name: s
aps:
  - {id: ap, position: [1, 1], rate_hz: 10}
robots:
  - {id: r, rx_id: 127.0.0.2, trajectory: {type: static, pose: [2, 2, 0]}}
"""

CASES: list[tuple[str, Callable[[Path], Path], Callable]] = [
    # bags
    ("mcap truncated to 60%", lambda t: _truncate(_bag(t, ".mcap"), 0.6), _read_bag),
    ("mcap header only", lambda t: _truncate(_bag(t, ".mcap"), 0.01), _read_bag),
    ("db3 truncated to 50%", lambda t: _truncate(_bag(t, ".db3"), 0.5), _read_bag),
    ("mcap of garbage", _write("g.mcap", GARBAGE), _read_bag),
    ("db3 of garbage", _write("g.db3", GARBAGE), _read_bag),
    ("ROS 1 bag of garbage", _write("g.bag", GARBAGE), _read_bag),
    ("ROS 1 bag header only", _write("h.bag", b"#ROSBAG V2.0\n" + bytes(40)), _read_bag),
    ("empty file", _write("e.mcap", b""), _read_bag),
    ("directory without metadata", lambda t: (t / "d").mkdir() or (t / "d"), _read_bag),
    ("missing bag", lambda t: t / "missing.mcap", _read_bag),
    # pcaps
    ("pcap of garbage", _write("g.pcap", GARBAGE), _read_pcap),
    ("pcap global header cut", lambda t: _truncate(_pcap(t), 0.004), _read_pcap),
    ("empty pcap", _write("e.pcap", b""), _read_pcap),
    ("missing pcap", lambda t: t / "missing.pcap", _read_pcap),
    ("pcap is a directory", lambda t: (t / "p.pcap").mkdir() or (t / "p.pcap"), _read_pcap),
    # calibration files
    ("calibration truncated", lambda t: _truncate(_calibration(t), 0.5), _read_cal),
    ("calibration of garbage", _write("g.wcal.npz", GARBAGE), _read_cal),
    ("calibration zip without header", lambda t: _zip(t, {"correction.npy": b"x"}), _read_cal),
    ("missing calibration", lambda t: t / "missing.wcal.npz", _read_cal),
    # scene YAML
    ("scene YAML syntax", _write("s.yaml", "aps: [ {id: ap, position: [1, 1]"), _read_scene),
    ("scene not a mapping", _write("s2.yaml", "- 1\n- 2\n"), _read_scene),
    ("scene unknown key", _write("s3.yaml", SCENE_OK + "bogus: 1\n"), _read_scene),
    ("scene bad wall", _write("s4.yaml", SCENE_OK + "walls:\n  - {polygon: [[0, 0]]}\n"), _read_scene),
    ("scene NaN position", _write("s5.yaml", SCENE_OK.replace("[1, 1]", "[.nan, 1]")), _read_scene),
    ("scene rate out of range", _write("s6.yaml", SCENE_OK.replace("rate_hz: 10", "rate_hz: 1e9")), _read_scene),
    ("scene binary", _write("s7.yaml", GARBAGE), _read_scene),
    ("scene truncated", _write("s8.yaml", SCENE_OK[:40]), _read_scene),
    # array YAML
    ("array YAML syntax", _write("a.yaml", "positions_m: [[0, 0], [0, 0.05]"), _read_array),
    ("array no positions", _write("a2.yaml", "name: x\n"), _read_array),
    ("array ragged positions", _write("a3.yaml", "positions_m: [[0, 0], [1]]\n"), _read_array),
    ("array NaN positions", _write("a4.yaml", "positions_m: [[0, .nan], [0, 0.05]]\n"), _read_array),
    ("array not a mapping", _write("a5.yaml", "42\n"), _read_array),
    ("array binary", _write("a6.yaml", GARBAGE), _read_array),
    ("array is a directory", lambda t: (t / "a7.yaml").mkdir() or (t / "a7.yaml"), _read_array),
    # APS YAML (both readers)
    ("aps syntax (kidnapped)", _write("aps.yaml", "aps: [ {mac: 1"), _read_aps_kidnapped),
    ("aps empty (kidnapped)", _write("aps2.yaml", ""), _read_aps_kidnapped),
    ("aps no position (kidnapped)", _write("aps3.yaml", "aps:\n  - {id: a, mac: '02:00:00:00:00:01'}\n"),
     _read_aps_kidnapped),
    ("aps bad position (kidnapped)", _write("aps4.yaml", "aps:\n  - {id: a, rx_id: x, mac: '02:00:00:00:00:01', "
                                                          "position: [a, b], yaw_deg: 0}\n"), _read_aps_kidnapped),
    ("aps binary (kidnapped)", _write("aps5.yaml", GARBAGE), _read_aps_kidnapped),
    ("aps syntax (slam)", _write("aps6.yaml", "aps: [ {mac: 1"), _read_aps_slam),
    ("aps not a list (slam)", _write("aps7.yaml", "aps: 3\n"), _read_aps_slam),
    ("aps bad position (slam)", _write("aps8.yaml", "aps:\n  - {mac: '02:00:00:00:00:01', position: x}\n"),
     _read_aps_slam),
    ("aps bad yaw (slam)", _write("aps9.yaml", "aps:\n  - {mac: '02:00:00:00:00:01', yaw_deg: north}\n"),
     _read_aps_slam),
    ("aps bad array (slam)", _write("aps10.yaml", "aps:\n  - {mac: '02:00:00:00:00:01', array: nope}\n"),
     _read_aps_slam),
    ("aps binary (slam)", _write("aps11.yaml", GARBAGE), _read_aps_slam),
]


def _zip(tmp: Path, members: dict[str, bytes]) -> Path:
    p = tmp / "z.wcal.npz"
    with zipfile.ZipFile(p, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return p


# Loaders with known defects would be listed here as strict xfails (they start failing once fixed); none now.
KNOWN_BUGS: dict[str, str] = {}


def _params():
    for name, make, load in CASES:
        marks = [pytest.mark.xfail(strict=True, reason=KNOWN_BUGS[name])] if name in KNOWN_BUGS else []
        yield pytest.param(make, load, id=name, marks=marks)


@pytest.mark.parametrize("make, load", list(_params()))
def test_bad_file_gives_typed_error_naming_the_file(tmp_path, make, load):
    path = make(tmp_path)
    with pytest.raises(InputFileError) as ei:
        load(path)
    msg = str(ei.value)
    assert str(path) in msg, msg
    assert len(msg) > len(str(path)) + 5, msg          # and says what is wrong
