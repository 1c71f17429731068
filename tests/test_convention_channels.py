"""The angle convention and the channel / subcarrier model."""

from __future__ import annotations

import numpy as np
import pytest

from wiros.arrays import ArrayGeometry, load_array, preset, rtac86u_ula, square_0019
from wiros.convention import fold_to_front, local_bearing, steering_vector, world_bearing, wrap_angle
from wiros.csi.channels import (centre_channel, channel_frequency_hz, decode_chanspec, encode_chanspec,
                                phy_status_k, subcarrier_layout, validate_channel)
from wiros.errors import InputFileError, ParameterError


@pytest.mark.parametrize("deg", [0, 30, 90, 135, 180, -150, -90, -45])
def test_local_bearing_is_ccw_from_array_x_toward_target(deg):
    target = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))]) * 3.0
    assert np.isclose(wrap_angle(local_bearing(np.zeros(2), 0.0, target) - np.radians(deg)), 0.0, atol=1e-12)
    # rotate the array by +40 deg: the local bearing drops by 40 deg, the world bearing is unchanged
    yaw = np.radians(40)
    local = local_bearing(np.zeros(2), yaw, target)
    assert np.isclose(wrap_angle(local - np.radians(deg - 40)), 0.0, atol=1e-12)
    assert np.isclose(wrap_angle(world_bearing(yaw, local) - np.radians(deg)), 0.0, atol=1e-12)


def test_steering_phase_is_larger_on_the_antenna_nearer_the_source():
    pos = np.array([[0.0, 0.0], [0.005, 0.0]])  # well under half a wavelength: no phase wrap
    a = steering_vector(pos, 0.0, 5.5e9)         # source along +x: antenna 1 is nearer
    assert np.angle(a[1] / a[0]) > 0
    a = steering_vector(pos, np.pi, 5.5e9)
    assert np.angle(a[1] / a[0]) < 0


def test_fold_to_front_maps_mirror_twins():
    for deg in (120, -120, 179, -179):
        folded = np.degrees(fold_to_front(np.radians(deg)))
        assert -90 <= folded <= 90
        assert np.isclose(np.sin(np.radians(folded)), np.sin(np.radians(deg)))  # same y-axis ULA response


def test_ula_cannot_tell_mirror_twins_but_square_can():
    ula, sq = rtac86u_ula(), square_0019()
    assert ula.is_y_axis_linear and not sq.is_linear
    a, b = steering_vector(ula.positions_m, np.radians(30), 5.5e9), steering_vector(ula.positions_m, np.radians(150), 5.5e9)
    assert np.allclose(a, b)
    a, b = steering_vector(sq.positions_m, np.radians(30), 5.5e9), steering_vector(sq.positions_m, np.radians(150), 5.5e9)
    assert not np.allclose(a, b)


def test_rtac86u_port_order():
    y = rtac86u_ula().positions_m[:, 1]
    assert np.allclose(np.argsort(y), [0, 2, 1, 3]) and np.allclose(np.diff(np.sort(y)), 0.026)


def test_array_yaml_round_trip_and_errors(tmp_path):
    path = tmp_path / "a.yaml"
    square_0019().to_yaml(path)
    assert np.allclose(load_array(path).positions_m, square_0019().positions_m)
    assert load_array("rtac86u_ula").n_antennas == 4
    (tmp_path / "bad.yaml").write_text("positions_m: [[0, 1, 2]]")
    with pytest.raises(InputFileError, match="bad.yaml"):
        ArrayGeometry.from_yaml(tmp_path / "bad.yaml")
    (tmp_path / "broken.yaml").write_text("positions_m: [[0, 1")
    with pytest.raises(InputFileError, match="not valid YAML"):
        ArrayGeometry.from_yaml(tmp_path / "broken.yaml")
    with pytest.raises(ParameterError):
        preset("nope")


@pytest.mark.parametrize("chan, bw, raw", [(157, 20, 0xD09D), (157, 40, 0xD89F), (157, 80, 0xE29B), (149, 80, 0xE09B),
                                           (161, 80, 0xE39B), (36, 80, 0xE02A), (36, 20, 0xD024), (40, 40, 0xD926),
                                           (100, 80, 0xE06A), (6, 20, 0x1006)])
def test_chanspec_encode_decode(chan, bw, raw):
    assert encode_chanspec(chan, bw) == raw
    cs = decode_chanspec(raw)
    assert cs.control_channel == chan and cs.bw_mhz == bw and cs.centre_channel == centre_channel(chan, bw)


def test_channel_frequencies_2g_and_5g():
    assert channel_frequency_hz(1) == 2412e6 and channel_frequency_hz(6) == 2437e6 and channel_frequency_hz(14) == 2484e6
    assert channel_frequency_hz(36) == 5180e6 and channel_frequency_hz(155) == 5775e6


def test_subcarrier_layouts_and_phy_status_words():
    for bw, n_data in [(20, 52), (40, 108), (80, 234)]:
        layout = subcarrier_layout(bw)
        assert layout.data_k.size == n_data and 0 not in layout.data_k
        assert not np.isin(layout.pilot_k, layout.data_k).any()
    assert phy_status_k(80).tolist() == [0, 1, 2] and phy_status_k(20).tolist() == [28, 29, 30]


def test_channel_validation():
    validate_channel(157, 80)
    for chan, bw in [(165, 80), (14, 40), (0, 20), (6, 80)]:
        with pytest.raises(ParameterError):
            validate_channel(chan, bw)
