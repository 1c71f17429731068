"""Real router captures end to end: arrays for a subset of chains, receiver ids, calibration import (phase lists,
WiROS compensation files, pairwise splitter captures), and every command reading the previous one's output.

The real files live outside the project (../shared/data or $WIROS_DATA); tests that need them skip without them."""

from __future__ import annotations

import csv
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import data_file
from wiros.arrays import ArrayGeometry
from wiros.bearing import BearingPipeline, CalibrationStore
from wiros.bearing.calibration import load_calibration, save_calibration
from wiros.bearing.calibration_import import (CalibrationImportError, calibration_from_offsets,
                                              calibration_from_wiros_comp, parse_chain_values)
from wiros.bearing.io import DEFAULT_SIGMA_DEG, read_bearings_csv
from wiros.bearing.preprocess import preprocess
from wiros.csi.capture import iter_frames
from wiros.errors import InputFileError, ParameterError

CAMPAIGN = "mutrack_campaign"
ULA3 = {"name": "mutrack_ula3", "positions_m": [[0, 0.061509], [0, 0], [0, -0.061509]], "chains": [0, 1, 3]}
AP2_PHASES = "0:0,1:2.8311539389663056,3:2.7790172038168475"


def _wiros(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "wiros", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def _array_yaml(tmp_path: Path, spec: dict = ULA3, name: str = "ula3.yaml") -> Path:
    import yaml

    path = tmp_path / name
    path.write_text(yaml.safe_dump(spec))
    return path


# --- arrays for a subset of chains ---------------------------------------------------------------------------

def test_array_chains_map_rows_to_csi_chains():
    arr = ArrayGeometry.from_dict(ULA3)
    assert arr.chains == (0, 1, 3) and arr.n_antennas == 3 and arr.n_chain_slots == 4
    np.testing.assert_allclose(arr.positions_for([0, 3]), [[0, 0.061509], [0, -0.061509]])
    assert arr.has_chains([0, 1, 3]) and not arr.has_chains([0, 2])
    with pytest.raises(ParameterError, match=r"chain\(s\) \[2\]"):
        arr.positions_for([0, 2])
    assert ArrayGeometry.from_dict(arr.to_dict()).chains == (0, 1, 3)          # round trip keeps the chains
    assert ArrayGeometry.from_dict({"positions_m": [[0, 0], [0, 1]]}).chains == (0, 1)


@pytest.mark.parametrize("chains, match", [([0, 1], "must list 3"), ([0, 1, 1], "distinct"),
                                           ([0, "a", 3], "list of CSI chain indices")])
def test_bad_array_chains_name_the_file(chains, match):
    with pytest.raises(InputFileError, match=match) as exc:
        ArrayGeometry.from_dict({**ULA3, "chains": chains}, "site/ula3.yaml")
    assert "site/ula3.yaml" in str(exc.value)


def test_three_core_capture_with_three_antenna_array_gives_a_bearing_per_frame():
    frames = list(iter_frames(data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap")))
    pipe = BearingPipeline(ArrayGeometry.from_dict(ULA3), "fft", rssi_threshold_dbm=-100, window=1)
    out = pipe.run(frames)
    complete = sum(1 for f in frames if f.valid_rx.sum() >= 2)
    assert complete > 30 and len(out) == complete and not pipe.drops.get("array_mismatch")
    assert not pipe.warnings


def test_chains_outside_the_array_warn_once_naming_both():
    frames = list(iter_frames(data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap")))
    two = ArrayGeometry("cores01", np.array([[0, 0.0615], [0, 0.0]]))              # default chains 0, 1
    pipe = BearingPipeline(two, "fft", rssi_threshold_dbm=-100, window=1)
    assert len(pipe.run(frames)) > 30                                             # chain 3 ignored
    assert len(pipe.warnings) == 1
    assert "[0, 1, 3]" in pipe.warnings[0] and "'cores01'" in pipe.warnings[0] and "ignoring [3]" in pipe.warnings[0]
    lone = ArrayGeometry("cores23", np.array([[0, 0.0615], [0, 0.0]]), chains=(2, 3))
    pipe = BearingPipeline(lone, "fft", rssi_threshold_dbm=-100, window=1)
    assert pipe.run(frames) == [] and pipe.drops["array_mismatch"] == len(frames)
    assert len(pipe.warnings) == 1 and "fewer than two chains" in pipe.warnings[0]


def test_bearings_cli_exits_nonzero_when_nothing_comes_out(tmp_path):
    arr = _array_yaml(tmp_path, {"positions_m": [[0, 0.06], [0, 0]], "chains": [2, 3]}, "c23.yaml")
    out = tmp_path / "b.csv"
    r = _wiros("bearings", data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap"), "--array", arr, "--out", out)
    assert r.returncode != 0 and "array_mismatch" in r.stderr and "nothing written" in r.stderr
    assert "do not fit array" in r.stderr and not out.exists()


# --- receiver ids --------------------------------------------------------------------------------------------

def test_rx_id_names_the_receiver_in_decode_convert_and_bearings(tmp_path):
    pcap = data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap")
    assert {f.rx_id for f in iter_frames(pcap)} == {"10.10.10.10"}                # the firmware's fixed source
    arr = _array_yaml(tmp_path)
    assert _wiros("decode", pcap, "--out", tmp_path / "f.npz", "--rx-id", "AP2").returncode == 0
    assert set(np.load(tmp_path / "f.npz")["rx_id"].tolist()) == {"AP2"}
    assert _wiros("decode", pcap, "--per-datagram", "--out", tmp_path / "d.npz", "--rx-id", "AP2").returncode == 0
    assert set(np.load(tmp_path / "d.npz")["src"].tolist()) == {"AP2"}
    r = _wiros("convert", pcap, tmp_path / "c.mcap", "--rx-id", "AP2")
    assert r.returncode == 0, r.stderr
    assert {f.rx_id for f in iter_frames(tmp_path / "c.mcap")} == {"AP2"}
    # bearings read the decode archive too, and --rx-id renames whatever the recording says
    r = _wiros("bearings", tmp_path / "f.npz", "--array", arr, "--rx-id", "AP5", "--out", tmp_path / "b.csv")
    assert r.returncode == 0, r.stderr
    assert {b.rx_id for b in read_bearings_csv(tmp_path / "b.csv")} == {"AP5"}


# --- calibration import ----------------------------------------------------------------------------------------

def test_import_phase_removes_the_offsets_as_documented():
    arr = ArrayGeometry.from_dict(ULA3)
    phases = parse_chain_values(AP2_PHASES, "phase")
    cal = calibration_from_offsets("AP2", 6, 20, arr, phases, {3: 0.5e-9})
    assert cal.key == ("AP2", 6, 20) and cal.correction.shape == (50, 4)
    np.testing.assert_allclose(np.angle(cal.correction[:, 1]), np.angle(np.exp(-1j * phases[1])), atol=1e-12)
    assert np.allclose(cal.correction[:, 2], 1.0)                                  # chain 2 is not in the array
    # the delay is removed: correction phase of chain 3 grows with +2*pi*f_k*delay
    from wiros.bearing.preprocess import subcarrier_plan

    f_k = subcarrier_plan(20).k * 312_500.0
    expected = np.exp(-1j * phases[3] + 2j * np.pi * f_k * 0.5e-9)
    np.testing.assert_allclose(cal.correction[:, 3], expected, atol=1e-12)


@pytest.mark.parametrize("text, match", [("0:0,1:2.8,2:1.0,3:2", r"chain\(s\) \[2\] not in array"),
                                         ("0:0,1:2.8", r"no value for chain\(s\) \[3\]"),
                                         ("0:0,1:x,3:1", "bad phase entry"), ("0:0,0:1", "given twice")])
def test_import_phase_bad_input_is_one_clear_error_and_writes_nothing(tmp_path, text, match):
    arr = _array_yaml(tmp_path)
    out = tmp_path / "cal.wcal.npz"
    r = _wiros("calibrate", "--import-phase", text, "--rx-id", "AP2", "--chan", "6", "--bw", "20", "--array", arr,
               "--out", out)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert re.search(match, r.stderr) and not out.exists()


def test_import_needs_the_key(tmp_path):
    r = _wiros("calibrate", "--import-phase", AP2_PHASES, "--array", _array_yaml(tmp_path), "--out",
               tmp_path / "c.wcal.npz")
    assert r.returncode == 2 and "--rx-id, --chan, --bw" in r.stderr


def _wiros_comp(tmp_path: Path, shape=(50, 4, 1), seed: int = 0) -> tuple[Path, np.ndarray]:
    rng = np.random.default_rng(seed)
    comp = np.exp(1j * rng.uniform(-np.pi, np.pi, shape))
    path = tmp_path / "192.168.43.226-157.npy"
    np.save(path, comp)
    return path, comp


@pytest.mark.parametrize("shape, dtype, match", [((52, 4, 1), complex, r"shape \(52, 4\)"),
                                                  ((50, 4, 1), float, "is not a WiROS compensation"),
                                                  ((50, 2, 1), complex, "2 chains")])
def test_wiros_comp_of_the_wrong_shape_is_refused(tmp_path, shape, dtype, match):
    path = tmp_path / "bad.npy"
    np.save(path, np.ones(shape, dtype=dtype))
    with pytest.raises(CalibrationImportError, match=match) as exc:
        calibration_from_wiros_comp(path, "rx", 157, 20, ArrayGeometry.from_dict({"preset": "rtac86u_ula"}))
    assert str(path) in str(exc.value)
    out = tmp_path / "c.wcal.npz"
    r = _wiros("calibrate", "--import-wiros-comp", path, "--rx-id", "rx", "--chan", "157", "--bw", "20",
               "--array", "rtac86u_ula", "--out", out)
    assert r.returncode == 2 and "bad.npy" in r.stderr and not out.exists()


# the processing node's kept 20 MHz subcarriers, ascending (research/processing_node.md §3), at fftshifted bin k+32
WIROS_20MHZ_K = np.array([k for k in range(-27, 28) if k not in (0, 7, -7, 21, -21)])


def test_wiros_comp_import_means_what_the_original_node_does(tmp_path):
    """With delay removal off, wiros' corrected CSI on the 50 subcarriers is the message's CSI times the file, as
    the original node multiplies it (csi *= comp, per chain, on its subcarrier order)."""
    bag = data_file("wiros_recording/data308.bag")
    comp_path = data_file("wiros_recording/comp_files_157/192.168.43.226-157.npy")
    comp = np.load(comp_path)
    arr = ArrayGeometry.from_dict({"preset": "rtac86u_ula"})
    cal = calibration_from_wiros_comp(comp_path, "192.168.43.226", 157, 20, arr)
    save_calibration(cal, tmp_path / "c.wcal.npz")
    cal = load_calibration(tmp_path / "c.wcal.npz", expect_key=("192.168.43.226", 157, 20))
    frames = [f for f in iter_frames(bag) if f.valid_rx.all()][:20]
    assert len(frames) == 20
    for f in frames:
        p = preprocess(f, cal, apply_sto=False)
        raw = f.csi[WIROS_20MHZ_K + 32][:, p.rx_chains][:, :, p.tx_chains]
        np.testing.assert_allclose(p.csi, raw * comp[:, p.rx_chains], rtol=1e-12, atol=1e-12)
    # and the file is not a no-op: it moves the fft bearings
    plain = BearingPipeline(arr, "fft", rssi_threshold_dbm=-100, window=1).run(frames)
    fixed = BearingPipeline(arr, "fft", CalibrationStore([cal]), rssi_threshold_dbm=-100, window=1).run(frames)
    assert all(b.calibrated for b in fixed)
    assert np.median(np.abs(np.rad2deg([a.aoa_rad - b.aoa_rad for a, b in zip(plain, fixed)]))) > 2.0


def test_calibration_for_another_receiver_is_an_error_in_bearings(tmp_path):
    pcap = data_file("nexmon/rtac86u_3core_20mhz_ch6.pcap")
    arr = _array_yaml(tmp_path)
    cal = tmp_path / "ap3.wcal.npz"
    assert _wiros("calibrate", "--import-phase", AP2_PHASES, "--rx-id", "AP3", "--chan", "6", "--bw", "20",
                  "--array", arr, "--out", cal).returncode == 0
    out = tmp_path / "b.csv"
    r = _wiros("bearings", pcap, "--array", arr, "--calibration", cal, "--rx-id", "AP2", "--out", out)
    assert r.returncode == 2 and "ap3.wcal.npz" in r.stderr and "AP2" in r.stderr and not out.exists()
    wrong_chan = tmp_path / "ch11.wcal.npz"
    assert _wiros("calibrate", "--import-phase", AP2_PHASES, "--rx-id", "AP2", "--chan", "11", "--bw", "20",
                  "--array", arr, "--out", wrong_chan).returncode == 0
    r = _wiros("bearings", pcap, "--array", arr, "--calibration", wrong_chan, "--rx-id", "AP2", "--out", out)
    assert r.returncode == 2 and "ch11.wcal.npz" in r.stderr and "('AP2', 6, 20)" in r.stderr


def test_splitter_pairs_reproduce_the_campaign_offsets(tmp_path):
    r1r2 = data_file(f"{CAMPAIGN}/calibration/spotFi_fastcalib_20M_2G_R1R2_AP2_tr2.pcap")
    r1r3 = data_file(f"{CAMPAIGN}/calibration/spotFi_fastcalib_20M_2G_R1R3_AP2_tr2.pcap")
    out = tmp_path / "ap2.wcal.npz"
    r = _wiros("calibrate", "--splitter", r1r2, r1r3, "--array", _array_yaml(tmp_path), "--rx-id", "AP2",
               "--out", out)
    assert r.returncode == 0, r.stderr
    cal = load_calibration(out, expect_key=("AP2", 6, 20))
    centre = np.argsort(np.abs(np.arange(50) - 24.5))[:2]                           # subcarriers -1, +1
    offset = -np.angle(np.mean(cal.correction[centre] * np.conj(cal.correction[centre, :1]), axis=0))
    assert abs(np.angle(np.exp(1j * (offset[1] - 2.53391)))) < 0.05
    assert abs(np.angle(np.exp(1j * (offset[3] - 2.78635)))) < 0.05
    # the same pair named explicitly; a pair measuring the same chain twice is refused
    assert _wiros("calibrate", "--splitter", f"1={r1r2}", f"3={r1r3}", "--array", _array_yaml(tmp_path),
                  "--rx-id", "AP2", "--out", tmp_path / "x.wcal.npz").returncode == 0
    r = _wiros("calibrate", "--splitter", f"1={r1r2}", f"1={r1r3}", "--array", _array_yaml(tmp_path),
               "--rx-id", "AP2", "--out", tmp_path / "y.wcal.npz")
    assert r.returncode == 2 and "already measured" in r.stderr


# --- every command reads the previous one's output -----------------------------------------------------------

def test_bearings_csv_with_nan_rssi_and_empty_sigma_is_read(tmp_path):
    path = tmp_path / "b.csv"
    rows = [["t", "rx_id", "txmac", "chan", "bw", "rssi", "aoa_deg", "aod_deg", "sigma_deg"],
            ["1.0", "AP2", "aa:bb:cc:dd:ee:ff", "6", "20", "nan", "10.5", "", ""],
            ["1.1", "AP2", "aa:bb:cc:dd:ee:ff", "6", "20", "", "11.0", "", "4.0"]]
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    a, b = read_bearings_csv(path)
    assert np.isnan(a.rssi_dbm) and np.isnan(b.rssi_dbm)
    assert a.sigma_aoa_deg == pytest.approx(DEFAULT_SIGMA_DEG) and b.sigma_aoa_deg == pytest.approx(4.0)
    rows[1][6] = "nan"                                                             # NaN is only allowed for rssi
    with open(path, "w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    with pytest.raises(InputFileError, match="aoa_deg"):
        read_bearings_csv(path)


def test_cli_chain_decode_import_bearings_localize_on_the_campaign(tmp_path):
    """decode -> calibrate (import) -> bearings -> localize on real development captures, no edits between steps;
    three unsynchronised routers of one static phone, associated by sequence number."""
    import yaml

    root = data_file(f"{CAMPAIGN}/truth_dev.csv").parent
    offsets = {r["ap_id"]: r for r in csv.DictReader(open(root / "calibration" / "phase_offsets_tr1.csv"))}
    poses = {"AP2": ([2.675, 0.0], 180.0), "AP3": ([-2.675, 0.0], 0.0), "AP5": ([0.0, -3.625], 90.0)}
    arr = _array_yaml(tmp_path)
    aps = tmp_path / "aps.yaml"
    aps.write_text(yaml.safe_dump({"aps": [{"id": ap, "rx_id": ap, "position": xy, "yaw_deg": yaw, "array": str(arr)}
                                           for ap, (xy, yaw) in poses.items()]}))
    point = 10
    bearings = []
    for ap in poses:
        npz, cal, out = tmp_path / f"{ap}.npz", tmp_path / f"{ap}.wcal.npz", tmp_path / f"{ap}.csv"
        r = _wiros("decode", root / "captures" / f"D1_CSI_2G_20M_{ap}_tr{point}.pcap", "--rx-id", ap, "--out", npz)
        assert r.returncode == 0, r.stderr
        o = offsets[ap]
        r = _wiros("calibrate", "--import-phase", f"0:{o['core0_rad']},1:{o['core1_rad']},3:{o['core3_rad']}",
                   "--rx-id", ap, "--chan", "6", "--bw", "20", "--array", arr, "--out", cal)
        assert r.returncode == 0, r.stderr
        r = _wiros("bearings", npz, "--array", arr, "--calibration", cal, "--out", out)
        assert r.returncode == 0, r.stderr
        rows = read_bearings_csv(out)
        assert rows and all(b.calibrated and b.rx_id == ap and np.isnan(b.rssi_dbm) for b in rows)
        bearings += ["--bearings", out]
    fixes, summary = tmp_path / "fixes.csv", tmp_path / "summary.csv"
    r = _wiros("localize", "--aps", aps, *bearings, "--out", fixes, "--summary", summary)
    assert r.returncode == 0, r.stderr
    assert "association seq" in r.stdout                    # the routers' clocks differ: matched by sequence number
    rows = list(csv.DictReader(open(fixes)))
    assert len(rows) >= 20 and all(int(x["n_aps"]) >= 2 and float(x["cov_xx"]) > 0 for x in rows)
    (s,) = list(csv.DictReader(open(summary)))
    truth = {int(r["trace"]): (float(r["x"]), float(r["y"])) for r in csv.DictReader(open(root / "truth_dev.csv"))}
    err = np.hypot(float(s["x"]) - truth[point][0], float(s["y"]) - truth[point][1])
    assert err < 1.0 and float(s["ellipse_a_m"]) > 0                        # point 10: ~0.4 m (bench/RESULTS.md)
