"""csi_node parameters: the documented YAML matches the declared parameters; validation collects clear errors."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from wiros.ros.csi_node import PARAMETERS, PASSWORD_ENV, validate_config  # noqa: E402
from wiros.errors import ParameterError  # noqa: E402

YAML = Path(__file__).resolve().parents[1] / "wiros" / "config" / "csi_node.yaml"


def base(tmp_path, **kw):
    kh = tmp_path / "known_hosts"
    kh.write_text("")
    v = dict(router_host="127.0.0.2", known_hosts_file=str(kh), ssh_password_file="")
    v.update(kw)
    return v


def test_yaml_documents_every_parameter_with_its_default():
    doc = yaml.safe_load(YAML.read_text())["/**"]["ros__parameters"]
    assert set(doc) == set(PARAMETERS)
    for name, (default, _) in PARAMETERS.items():
        assert doc[name] == default and type(doc[name]) is type(default), name


def test_password_sources_and_precedence(tmp_path):
    pw = tmp_path / "pw"
    pw.write_text("from-file\n")
    assert validate_config(base(tmp_path, ssh_password_file=str(pw), ssh_password="p"), env={PASSWORD_ENV: "e"}) \
        .password == "from-file"
    assert validate_config(base(tmp_path, ssh_password="p"), env={PASSWORD_ENV: "from-env"}).password == "from-env"
    assert validate_config(base(tmp_path, ssh_password="param"), env={}).password == "param"
    with pytest.raises(ParameterError, match="ssh_key_file, ssh_password_file"):
        validate_config(base(tmp_path), env={})


def test_defaults_and_derived_values(tmp_path):
    c = validate_config(base(tmp_path, ssh_password="x", core_mask=3, nss_mask=1), env={})
    assert c.router_ip == "127.0.0.2" and c.rx_id == "127.0.0.2" and c.expected_chains == ((0, 0), (1, 0))
    assert c.beacon_mac.startswith("11:11:11:") and c.udp_port == 5500 and c.channel == 157


@pytest.mark.parametrize("kw,needle", [
    (dict(channel=15), "channel"), (dict(bw=160), "channel/bw"), (dict(mac_filter="zz:*"), "mac_filter"),
    (dict(core_mask=0), "core_mask"), (dict(udp_port=70000), "udp_port"), (dict(scan_period_s=0.5), "scan_period"),
    (dict(auto_switch=True), "auto_switch"), (dict(beacon_mac="11:11"), "beacon_mac"),
    (dict(switch_margin_db=-3.0), "margin"), (dict(router_host=""), "router_host"),
    (dict(known_hosts_file="/nonexistent"), "known_hosts_file"), (dict(channel="157"), "channel must be int"),
    (dict(configure_router=False, router_host="", router_address=""), "router_address"),
])
def test_invalid_values_rejected_with_clear_message(tmp_path, kw, needle):
    with pytest.raises(ParameterError, match=needle):
        validate_config(base(tmp_path, ssh_password="x", **kw), env={})


def test_all_problems_reported_and_password_never_echoed(tmp_path):
    secret = "hunter2-SECRET"
    with pytest.raises(ParameterError) as ei:
        validate_config(base(tmp_path, ssh_password=secret, channel=15, core_mask=99, udp_port=-1), env={})
    text = str(ei.value)
    assert "channel" in text and "core_mask" in text and "udp_port" in text and secret not in text
