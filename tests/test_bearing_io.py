"""Bearings CSV round trip and corrupt-file handling."""

from __future__ import annotations

import math

import pytest

from wiros.bearing import Bearing, read_bearings_csv, write_bearings_csv
from wiros.errors import InputFileError


def _bearings():
    return [Bearing(1.5, "127.0.1.1", "aa:bb:cc:dd:ee:ff", 42, 80, -48.0, 0.3, None, math.radians(2.0),
                    algorithm="music", calibrated=True, seq=17),
            Bearing(2.25, "127.0.1.1", "aa:bb:cc:dd:ee:01", 155, 80, -60.0, -1.2, 0.4, math.radians(3.0),
                    math.radians(4.0), "fft", False, 18)]


def test_round_trip(tmp_path):
    path = tmp_path / "b.csv"
    assert write_bearings_csv(path, _bearings()) == 2
    back = read_bearings_csv(path)
    for a, b in zip(_bearings(), back):
        assert (a.rx_id, a.txmac, a.chan, a.bw_mhz, a.algorithm, a.calibrated, a.seq) == \
               (b.rx_id, b.txmac, b.chan, b.bw_mhz, b.algorithm, b.calibrated, b.seq)
        assert b.aoa_rad == pytest.approx(a.aoa_rad, abs=1e-7)
        assert b.sigma_aoa_rad == pytest.approx(a.sigma_aoa_rad, abs=1e-7)
        assert (b.aod_rad is None) == (a.aod_rad is None)
    assert back[1].aod_rad == pytest.approx(0.4, abs=1e-7)
    assert "aod_deg" in path.read_text().splitlines()[0]


def test_minimal_columns(tmp_path):
    path = tmp_path / "b.csv"
    path.write_text("t,rx_id,txmac,chan,bw,rssi,aoa_deg,aod_deg,sigma_deg\n3,ap1,AA:BB:CC:DD:EE:FF,42,80,-50,90,,2\n")
    (b,) = read_bearings_csv(path)
    assert b.aoa_rad == pytest.approx(math.pi / 2)
    assert b.aod_rad is None and b.txmac == "aa:bb:cc:dd:ee:ff"


@pytest.mark.parametrize("body,needle", [
    ("t,rx_id,txmac,chan,bw,rssi,aoa_deg,aod_deg,sigma_deg\n1,a,m,42,80,-50,abc,,2\n", "line 2"),
    ("t,rx_id,txmac,chan,bw,rssi,aoa_deg,aod_deg,sigma_deg\n1,a,m,42,80,-50,1,,2\n1,a,m,42\n", "line 3"),
    ("t,rx_id,txmac,chan,bw,rssi,aoa_deg,aod_deg,sigma_deg\n1,a,m,42,80,-50,1,,0\n", "sigma"),
    ("t,rx_id,aoa_deg\n1,a,3\n", "header"),
    ("", "empty"),
])
def test_corrupt_csv_names_file_and_line(tmp_path, body, needle):
    path = tmp_path / "bad.csv"
    path.write_text(body)
    with pytest.raises(InputFileError) as info:
        read_bearings_csv(path)
    assert "bad.csv" in str(info.value) and needle in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputFileError, match="not found"):
        read_bearings_csv(tmp_path / "nope.csv")
