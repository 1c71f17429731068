"""wiros.csi.capture_control without ROS or a router: run-time requests (the configure_csi service, parameter
changes) are validated and, in receive-only mode, only change the software MAC filter; the status state follows
the router first, then the frame stream."""

from __future__ import annotations

import threading

import pytest

from wiros.csi.capture_control import Capture, CaptureControl
from wiros.csi.node_config import validate_config
from wiros.csi.receiver import ReceiverStats
from wiros.errors import ParameterError


class _Receiver:
    def __init__(self) -> None:
        self.filters: list[str] = []

    def set_mac_filter(self, mac_filter: str) -> None:
        self.filters.append(str(mac_filter))

    def set_expected_channel(self, control_channel: int, bw_mhz: int) -> None:
        pass


class _Log:
    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, message: str) -> None:
        self.lines.append(("info", message))

    def warning(self, message: str) -> None:
        self.lines.append(("warning", message))

    def error(self, message: str) -> None:
        self.lines.append(("error", message))


@pytest.fixture
def control():
    cfg = validate_config(dict(configure_router=False, router_address="127.0.0.2", channel=36, bw=80,
                               mac_filter="AA:BB:CC:*:*:*"), env={})
    log, rx = _Log(), _Receiver()
    c = CaptureControl(cfg, rx, Capture.initial(cfg), now_s=lambda: 100.0, log=log, stop=threading.Event(),
                       on_aps=lambda aps, t: None, on_busy=lambda: None)
    c.start()                                    # receive only: no router worker
    return c, rx, log


def test_initial_capture_is_normalised(control):
    c, _, _ = control
    assert c.capture == Capture(36, 80, "aa:bb:cc:*:*:*") and c.worker is None
    assert (c.router_state, c.router_message) == ("ok", "receive only")


def test_requests_are_validated(control):
    c, _, log = control
    assert c.requested_capture(-1, -1, "") == c.capture
    assert c.requested_capture(149, 40, "*:*:*:*:*:*") == Capture(149, 40, "")
    for chan, bw, mac in ((0, -1, ""), (-1, 160, ""), (-1, -1, "zz:*"), (15, 80, "")):
        with pytest.raises(ParameterError):
            c.requested_capture(chan, bw, mac)
    ok, result = c.configure(-1, 160, "")
    assert not ok and result.startswith("rejected: bandwidth 160") and log.lines[-1][0] == "warning"


def test_receive_only_changes_just_the_filter(control):
    c, rx, _ = control
    assert c.configure(-1, -1, "") == (True, "no change")
    assert c.configure(-1, -1, "11:22:33:44:55:66") == (True, "software MAC filter updated")
    assert c.capture.mac_filter == "11:22:33:44:55:66" and rx.filters[-1] == "11:22:33:44:55:66"
    ok, result = c.configure(149, 80, "")
    assert not ok and "cannot change channel/bandwidth" in result and c.capture.channel == 36


def test_run_time_parameters(control):
    c, rx, _ = control
    assert c.set_parameters({"udp_port": 1}) == (False, "udp_port cannot change at run time (only channel, bw, "
                                                        "mac_filter)")
    ok, reason = c.set_parameters({"bw": 33})
    assert not ok and "bandwidth 33" in reason
    assert c.set_parameters({"mac_filter": "02:00:00:00:00:01"}) == (True, "")
    assert rx.filters[-1] == "02:00:00:00:00:01"


def test_status_state(control):
    c, _, _ = control
    assert c.status_state(ReceiverStats(0, 0)) == "starting"
    assert c.status_state(ReceiverStats(10, 5, frame_rate_hz=3.0)) == "streaming"
    assert c.status_state(ReceiverStats(10, 5, frame_rate_hz=0.0)) == "stopped"
    c.router_busy = True
    assert c.status_state(ReceiverStats(10, 5, frame_rate_hz=3.0)) == "configuring"
    c._on_router_state("reconnecting", "ssh down")
    assert c.status_state(ReceiverStats(10, 5, frame_rate_hz=3.0)) == "reconnecting"
    assert c.router_message == "ssh down"
