"""wiros.mapping (the one unknown-key check of config mappings) and wiros.io.parse_yaml (YAML errors with their
position), through the callers' own error types and messages."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from wiros.errors import InputFileError, ParameterError
from wiros.io import YamlError, parse_yaml, read_yaml
from wiros.mapping import check_keys, dataclass_from_mapping, field_names


@dataclass
class _Cfg:
    a: int = 1
    b: str = "x"
    source: str = ""


def _err(unknown, allowed):
    return ParameterError(f"unknown {unknown}; allowed {allowed}")


def test_dataclass_from_mapping_builds_and_rejects_unknown_keys():
    assert dataclass_from_mapping(_Cfg, {"a": 3}, _err) == _Cfg(a=3)
    assert dataclass_from_mapping(_Cfg, None, _err) == _Cfg()
    got = dataclass_from_mapping(_Cfg, {"b": "y"}, _err, exclude=("source",), source="f.yaml")
    assert got == _Cfg(1, "y", "f.yaml")
    with pytest.raises(ParameterError, match=r"unknown \['zz', 'c'\]; allowed \['a', 'b'\]"):
        dataclass_from_mapping(_Cfg, {"a": 1, "zz": 0, "c": 2}, _err, exclude=("source",))
    with pytest.raises(ParameterError, match=r"unknown \['source'\]"):     # an excluded field is the caller's
        dataclass_from_mapping(_Cfg, {"source": "mine"}, _err, exclude=("source",))


def test_check_keys_compares_keys_as_text_and_passes_them_unchanged():
    check_keys({"a": 1, "b": 2}, {"a", "b"}, _err)
    with pytest.raises(ParameterError, match=r"unknown \[1\]"):
        check_keys({"a": 1, 1: 2}, {"a"}, _err)
    assert field_names(_Cfg) == {"a", "b", "source"}


def test_localizer_config_keeps_its_message():
    from kidnapped.config import LocalizerConfig
    with pytest.raises(ParameterError, match=r"unknown localizer parameters \['bogus'\]; known: \[.*'window_s'"):
        LocalizerConfig.from_dict({"window_s": 2.0, "bogus": 1})


def test_slam_config_names_the_first_unknown_key():
    from wiros_slam.config import slam_config_from_dict
    with pytest.raises(ParameterError, match=r"^unknown slam parameter 'odd'$"):
        slam_config_from_dict({"odd": 1, "even": 2})


def test_demo_config_keeps_its_message(tmp_path):
    from wiros.demo.scenario import DemoConfig
    bad = tmp_path / "demo_x.yaml"
    bad.write_text("bw_mhz: 20\nzeta: 1\nflux_capacitor: 1\n")
    with pytest.raises(InputFileError, match=r"demo_x.yaml: unknown key\(s\) flux_capacitor, zeta$"):
        DemoConfig.load("x", bad)
    bad.write_text("bw_mhz: [\n")
    with pytest.raises(InputFileError, match=r"demo_x.yaml: cannot read the demo config: not valid YAML"):
        DemoConfig.load("x", bad)


def test_launch_config_keeps_its_messages(tmp_path):
    from wiros.launch.config import load_config
    from wiros.launch.errors import LaunchConfigError
    f = tmp_path / "l.yaml"
    f.write_text("processes:\n  - {name: a, cmd: [x], colour: red, alpha: 1}\n")
    with pytest.raises(LaunchConfigError, match=r"l.yaml: processes\[0\]: unknown key\(s\) alpha, colour \(allowed: "):
        load_config(f)
    f.write_text("processes: [\n  {name: a\n")
    with pytest.raises(LaunchConfigError, match=r"l.yaml: invalid YAML at line \d+, column \d+: "):
        load_config(f)
    with pytest.raises(LaunchConfigError, match=r"nope.yaml: cannot read the launch file: file not found"):
        load_config(tmp_path / "nope.yaml")


def test_manifest_keeps_its_messages(tmp_path):
    from wiros.verify.errors import ManifestError
    from wiros.verify.runs import load_manifest
    m = tmp_path / "runs.yaml"
    m.write_text("runs: [{file: a.pcap}]\nzz: 1\n")
    with pytest.raises(ManifestError, match=r"runs.yaml: unknown top-level keys \['zz'\]"):
        load_manifest(m)
    m.write_text("runs: [{file: a.pcap, speed: 1, colour: 2}]\n")
    with pytest.raises(ManifestError, match=r"runs.yaml: runs\[0\]: unknown keys \['colour', 'speed'\]"):
        load_manifest(m)
    with pytest.raises(ManifestError, match=r"none.yaml: file not found"):
        load_manifest(tmp_path / "none.yaml")


def test_slam_degree_keys_are_known():
    from wiros_slam.config import slam_config_from_dict
    rad = [n for n in field_names(slam_config_from_dict({}).__class__) if n.endswith("_rad")]
    assert rad, "SlamConfig has *_rad fields"
    cfg = slam_config_from_dict({rad[0][:-4] + "_deg": 90.0})
    assert getattr(cfg, rad[0]) == pytest.approx(1.5707963267948966)


def test_parse_yaml_locates_the_error(tmp_path):
    with pytest.raises(YamlError) as info:
        parse_yaml("a: 1\nb: [\n", "cfg.yaml")
    e = info.value
    assert isinstance(e, InputFileError) and str(e).startswith("cfg.yaml: not valid YAML: ")
    assert e.line == 3 and e.column == 1 and e.where == " at line 3, column 1" and "expected" in e.detail
    assert parse_yaml("a: [1, 2]\n", "x") == {"a": [1, 2]}
    bad = tmp_path / "bad.yaml"
    bad.write_text("k: v: w\n")
    with pytest.raises(YamlError, match="bad.yaml: not valid YAML"):
        read_yaml(bad)
    with pytest.raises(InputFileError, match="missing.yaml: file not found"):
        read_yaml(tmp_path / "missing.yaml")


def test_odometry_noise_rejects_an_unknown_key():
    """A typo in a motion config is an error, not a silently ignored setting (it used to be dropped)."""
    from wiros.sim.motion import OdometryNoise
    assert OdometryNoise.from_dict({"trans_sigma_frac": "0.05"}).trans_sigma_frac == 0.05
    with pytest.raises(ParameterError, match=r"unknown odometry noise parameters \['trans_sigma'\]; known: \["
                                             r"'heading_bias_rad_per_m', "):
        OdometryNoise.from_dict({"trans_sigma": 0.05})


def test_scene_with_an_odometry_typo_fails_at_load(tmp_path):
    from wiros.sim.errors import SceneError
    from wiros.sim.scene import Scene
    scene = tmp_path / "s.yaml"
    scene.write_text("robots: [{id: r, trajectory: {type: static}, odometry: {heading_bias: 0.01}}]\n")
    with pytest.raises(SceneError, match=r"s.yaml: robots\[0\].odometry: unknown odometry noise parameters "
                                         r"\['heading_bias'\]"):
        Scene.load(scene)
    scene.write_text("robots: [{id: r, trajectory: {type: static}, odometry: {heading_bias_rad_per_m: 0.01}}]\n")
    assert Scene.load(scene).robots[0].odometry == {"heading_bias_rad_per_m": 0.01}


def test_a_trajectory_typo_is_an_error_not_the_default_speed():
    import numpy as np

    from wiros.sim.motion import trajectory_from_spec
    spec = {"type": "waypoints", "points": [[0, 0], [5, 0]], "speed_mps": 1.0}
    assert trajectory_from_spec(spec, 10.0, np.random.default_rng(0)).pose_at(2.0)[0] == pytest.approx(2.0, abs=0.2)
    with pytest.raises(ParameterError, match=r"trajectory type 'waypoints': unknown key\(s\) \['speed'\]"):
        trajectory_from_spec({**spec, "speed": 2.0}, 10.0, np.random.default_rng(0))
    with pytest.raises(ParameterError, match=r"trajectory type 'static': unknown key\(s\) \['points'\]"):
        trajectory_from_spec({"type": "static", "points": [[0, 0]]}, 10.0, np.random.default_rng(0))


def test_scene_keys_keep_their_messages(tmp_path):
    from wiros.sim.errors import SceneError
    from wiros.sim.scene import Scene
    with pytest.raises(SceneError, match=r"unknown top-level keys \['zeta', 'zz'\]; known: \['aps', 'capture', "):
        Scene.from_dict({"zz": 1, "zeta": 2}, "x.yaml")
    with pytest.raises(SceneError, match=r"aps\[0\]: unknown keys \['colour', 'power'\]"):
        Scene.from_dict({"aps": [{"id": "a", "position": [0, 0], "power": 1, "colour": 2}]}, "x.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("aps: [\n")
    with pytest.raises(SceneError, match=r"bad.yaml: not valid YAML: "):
        Scene.load(bad)


def test_sim_configs_keep_their_messages():
    from wiros.sim.bearing_errors import BearingErrorModel
    from wiros.sim.impairments import ImpairmentConfig
    with pytest.raises(ParameterError, match=r"^unknown impairment settings \['nois', 'sto_max'\]; known: "
                                             r"\['agc', 'agc_jitter_db', "):
        ImpairmentConfig.from_dict({"sto_max": 1, "all": False, "nois": 0})
    assert ImpairmentConfig.from_dict({"all": False, "noise": True}).noise is True
    with pytest.raises(ParameterError, match=r"^bearing error model: unknown parameters \['bias', 'dof'\]; known: "
                                             r"\['bias_mean_deg', "):
        BearingErrorModel.from_dict({"dof": 2, "bias": 1})
    assert BearingErrorModel.from_dict({"slow_dof": "inf"}).slow_dof == float("inf")


def test_array_and_mapper_configs_keep_their_messages():
    from iot_mapping.mapper import MapperConfig
    from wiros.arrays import ArrayGeometry
    with pytest.raises(InputFileError, match=r"^a.yaml: unknown array key\(s\) \['spacing'\]; known: name, preset, "
                                             r"positions_m, chains$"):
        ArrayGeometry.from_dict({"preset": "rtac86u_ula", "spacing": 1}, "a.yaml")
    with pytest.raises(ParameterError, match=r"^unknown iot mapper parameters \['robustness'\]; known: \["):
        MapperConfig.from_dict({"robustness": "huber"})
    assert MapperConfig.from_dict(None) == MapperConfig()


def test_router_config_keeps_its_messages(tmp_path):
    import argparse

    from wiros.sim.router import config_from_args
    cfg = tmp_path / "r.yaml"
    cfg.write_text("router_id: r1\nspeed: 2\nextra: {}\nalpha: 1\n")
    with pytest.raises(ParameterError, match=r"^unknown router option\(s\): alpha, extra, speed$"):
        config_from_args(argparse.Namespace(config=str(cfg)))
    cfg.write_text("router_id: r1\nseed: 4\n")
    assert config_from_args(argparse.Namespace(config=str(cfg), seed=None)).seed == 4
    cfg.write_text("router_id: [\n")
    with pytest.raises(InputFileError, match=r"r.yaml: cannot read router config: not valid YAML"):
        config_from_args(argparse.Namespace(config=str(cfg)))
    with pytest.raises(InputFileError, match=r"none.yaml: cannot read router config: file not found"):
        config_from_args(argparse.Namespace(config=str(tmp_path / "none.yaml")))
