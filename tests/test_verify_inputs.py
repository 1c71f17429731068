"""``wiros verify`` on awkward inputs: bounded memory, chunked reading, mixed settings, missing calibration,
truncated pcap/bag, bad manifests. Clear messages naming the file; never a crash or an empty figure."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import pytest
import yaml

from wiros.cli import main
from wiros.csi.capture import iter_frames
from wiros.csi.pcap import write_pcap
from wiros.sim import Scene, Simulator
from wiros.sim.scenarios import generate
from wiros.verify.evaluation import Decimator
from wiros.verify.simdata import calibration_resets, enterprise_drive
from wiros.verify.stability import StabilityAccumulator
from wiros.verify.stream import iter_recording

pytestmark = pytest.mark.timeout(120)


@pytest.fixture(scope="module")
def static(tmp_path_factory):
    out = {}
    for minutes in (4, 16):
        d = tmp_path_factory.mktemp(f"static{minutes}")
        generate("verify_static", d, duration_s=minutes * 60.0, seed=1)
        out[minutes] = d
    return out


def _stability_peak(path, chunk_bytes):
    tracemalloc.start()
    acc = None
    for f in iter_recording(path, chunk_bytes=chunk_bytes):
        if acc is None:
            acc = StabilityAccumulator(f.bw_mhz, bin_s=1.0, max_bins=64)
        acc.add(f)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, acc


def _naive_peak(path):
    tracemalloc.start()
    frames = list(iter_frames(path))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak, len(frames)


def test_stability_memory_independent_of_recording_length(static):
    short, acc_s = _stability_peak(static[4] / "capture.pcap", 64 * 1024)
    long, acc_l = _stability_peak(static[16] / "capture.pcap", 64 * 1024)
    assert acc_l.n_frames == 4 * acc_s.n_frames == 4 * 480
    assert len(acc_l.bins) <= 64 and acc_l.bin_s > acc_s.bin_s
    assert long < 1.5 * short, (short, long)
    naive_short, _ = _naive_peak(static[4] / "capture.pcap")
    naive_long, _ = _naive_peak(static[16] / "capture.pcap")
    assert naive_long > 3 * naive_short                          # the measure does see frames that are kept
    assert naive_long > 5 * long


def test_chunked_reading_gives_the_same_frames(static):
    path = static[4] / "capture.pcap"
    whole = list(iter_frames(path))
    chunked = list(iter_recording(path, chunk_bytes=5000))       # a few datagrams per chunk: frames straddle chunks
    assert len(chunked) == len(whole) == 480
    for a, b in zip(whole, chunked):
        assert (a.t, a.seq, a.txmac, a.chan, a.bw_mhz) == (b.t, b.seq, b.txmac, b.chan, b.bw_mhz)
        assert np.array_equal(a.csi, b.csi) and np.array_equal(a.valid, b.valid)


def test_decimator_keeps_an_even_spread():
    d = Decimator(cap=10)
    for i in range(1000):
        d.offer(lambda i=i: i)
    assert 5 <= len(d.items) <= 10
    steps = np.diff(d.items)
    assert np.all(steps == steps[0]) and d.items[0] == 0 and d.items[-1] > 800


def _verify(args, tmp_path):
    out = tmp_path / "report"
    rc = main(["verify", *map(str, args), "--out", str(out), "--no-progress"])
    summary = json.loads((out / "summary.json").read_text()) if (out / "summary.json").exists() else None
    return rc, out, summary


def test_mixed_bandwidths_in_a_stability_run_are_named(tmp_path):
    sim = Simulator(Scene.load("verify_static"), seed=2, duration_s=200)
    records = []
    for w0 in np.arange(0.0, 60.0, 0.5):
        records += sim.datagrams("robot", w0, w0 + 0.5)
    sim.tune("robot", 36, 80)
    sim.set_transmit("beacon", 2.0, channel=36, bw_mhz=80)
    for w0 in np.arange(60.0, 80.0, 0.5):
        records += sim.datagrams("robot", w0, w0 + 0.5)
    path = tmp_path / "mixed.pcap"
    write_pcap(path, records, src_ip="127.0.0.2")
    rc, out, s = _verify([path, "--array", "rtac86u_ula"], tmp_path)
    assert rc == 0
    (w,) = [w for w in s["warnings"] if "mixed.pcap" in w]
    assert "2 channel/bandwidth settings" in w and "36/20 MHz (120 frames)" in w and "42/80 MHz: 40 frames" in w
    assert s["stability"][0]["bw_mhz"] == 20 and s["stability"][0]["n_frames"] == 120
    assert "mixed.pcap" in (out / "report.html").read_text()


def test_missing_calibration_for_a_channel_is_a_note_not_a_result(tmp_path):
    cal = calibration_resets(tmp_path / "cal", channels=(36, 100), resets=1, run_s=2.0)
    doc = yaml.safe_load(cal["manifest"].read_text())
    doc["runs"] = [r for r in doc["runs"] if r["file"] != "cal_ch100_r0.pcap"]
    (tmp_path / "cal" / "runs.yaml").write_text(yaml.safe_dump(doc))
    rc, out, s = _verify(["--manifest", tmp_path / "cal" / "runs.yaml", "--algorithms", "fft"], tmp_path)
    assert rc == 0
    notes = " ".join(s["notes"]["calibration"])
    assert "test_ch100_r0.pcap" in notes and "no calibration for rx 127.0.0.2 channel 106/80 MHz (reset 0)" in notes
    runs = {r["chan"]: r for r in s["calibration"]["per_run"]}
    assert runs[106]["calibration_source"] is None and runs[106]["calibrated"]["median_deg"] is None
    assert runs[42]["calibrated"]["median_deg"] <= 3.0
    assert s["accuracy"]["n_calibrated"] < s["accuracy"]["n_frames"]
    assert any("have no calibration" in n for n in s["notes"]["accuracy"])


def test_no_calibration_at_all_leaves_the_section_out(tmp_path):
    cal = calibration_resets(tmp_path / "cal", channels=(36,), resets=1, run_s=2.0)
    doc = yaml.safe_load(cal["manifest"].read_text())
    doc["runs"] = [r for r in doc["runs"] if r["role"] == "test"]
    (tmp_path / "cal" / "runs.yaml").write_text(yaml.safe_dump(doc))
    rc, out, s = _verify(["--manifest", tmp_path / "cal" / "runs.yaml", "--algorithms", "fft"], tmp_path)
    assert rc == 0 and s["sections"]["calibration"] is False and s["sections"]["accuracy"] is True
    assert not list(out.glob("calibration_*.png"))
    assert any("no calibration for any test run" in n for n in s["notes"]["calibration"])


def test_truncated_pcap_keeps_what_was_read_and_names_the_file(static, tmp_path):
    data = (static[4] / "capture.pcap").read_bytes()
    cut = tmp_path / "cut.pcap"
    cut.write_bytes(data[: len(data) // 2 + 37])
    rc, out, s = _verify([cut, "--array", "rtac86u_ula"], tmp_path)
    assert rc == 0
    (w,) = s["warnings"]
    assert str(cut) in w and "truncated" in w and "analysed the" in w
    assert s["inputs"][0]["damaged"] and 200 < s["inputs"][0]["frames"] < 280
    assert s["sections"]["stability"] and s["stability"][0]["n_frames"] == s["inputs"][0]["frames"]


def test_truncated_bag_and_non_recording_are_named(tmp_path):
    drive = enterprise_drive(tmp_path / "drive", duration_s=12.0)
    bag = drive["bag"]
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    junk = tmp_path / "junk.pcap"
    junk.write_bytes(b"this is not a capture at all")
    rc, out, s = _verify([cut, junk, "--array", "square_0019"], tmp_path)
    joined = " ".join(s["warnings"])
    assert str(cut) in joined and str(junk) in joined and "not a pcap" in joined
    # rosbags cannot open an mcap without its end records, so nothing is usable: exit 1, no figures, all noted
    assert rc == 1 and s["inputs"][0]["damaged"] and s["inputs"][0]["frames"] == 0
    assert not list(out.glob("*.png")) and not any(s["sections"].values())
    assert (out / "report.html").read_text().count("Not rendered") == 4


@pytest.mark.parametrize("entry, needle", [
    ({"file": "nope.pcap", "role": "test"}, "nope.pcap not found"),
    ({"file": "x.pcap", "role": "warmup"}, "role must be one or more of"),
    ({"file": "x.pcap", "role": "test"}, "needs poses and tx"),
])
def test_bad_manifest_is_a_clear_error(tmp_path, capsys, entry, needle):
    (tmp_path / "x.pcap").write_bytes(b"")
    (tmp_path / "runs.yaml").write_text(yaml.safe_dump({"runs": [entry]}))
    rc = main(["verify", "--manifest", str(tmp_path / "runs.yaml"), "--array", "rtac86u_ula",
               "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "runs.yaml" in err and needle in err
