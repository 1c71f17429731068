"""Channel-switching policy and downtime measurement, ROS-free, against scripted RSSI traces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wiros.csi.channels import centre_channel
from wiros.csi.scanner import AccessPoint
from wiros.csi.switching import ChannelSwitchPolicy, DowntimeMeter, SwitchConfig
from wiros.errors import ParameterError

APS = [("00:00:00:00:00:0a", 0.0, 36), ("00:00:00:00:00:0b", 25.0, 149), ("00:00:00:00:00:0c", 50.0, 100)]


def rssi_at(x: float, ap_x: float, rng) -> float:
    d = math.hypot(x - ap_x, 3.0)
    return -35.0 - 30.0 * math.log10(d) + rng.normal(0.0, 3.0)


def drive(policy: ChannelSwitchPolicy, meter: DowntimeMeter, switch_latency_s: float, seed: int = 1,
          speed_mps: float = 0.3, frame_hz: float = 50.0, scan_period_s: float = 2.0):
    """Simulate a robot driving x = 0..50 m slowly (slow = many noisy scans near each crossover)."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / frame_hz
    locks, records = [], []
    tuned = None            # (control channel, bw) the radio is on, after the latency
    retune_at = None
    pending = None
    t = 0.0
    next_scan = 0.0
    while t <= 50.0 / speed_mps:
        x = speed_mps * t
        if retune_at is not None and t >= retune_at:
            tuned, retune_at = pending, None
        if t >= next_scan:
            next_scan += scan_period_s
            policy.observe_scan([AccessPoint(mac, ch, 20, int(round(rssi_at(x, ax, rng)))) for mac, ax, ch in APS], t)
            dec = policy.decide(t)
            if dec is not None:
                meter.begin(dec.from_channel, dec.to_channel, dec.bw_mhz, dec.target.mac, dec.reason, t)
                policy.commit(dec, t)
                locks.append(dec.target.mac)
                pending, retune_at = (dec.to_channel, dec.bw_mhz), t + switch_latency_s
        if tuned is not None and retune_at is None:
            for mac, ax, ch in APS:
                if ch == tuned[0]:
                    rec = meter.frame(t, centre_channel(ch, tuned[1]))
                    policy.observe_frame(mac, int(round(rssi_at(x, ax, rng))), t)
                    if rec is not None:
                        records.append(rec)
        t += dt
    return locks, records


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_follows_nearest_ap_without_flapping(seed):
    policy, meter = ChannelSwitchPolicy(SwitchConfig(margin_db=6.0, min_dwell_s=4.0)), DowntimeMeter()
    locks, records = drive(policy, meter, switch_latency_s=0.2, seed=seed)
    assert locks == [m for m, _, _ in APS]                 # A -> B -> C, each exactly once: no flapping
    assert [r.to_channel for r in records] == [36, 149, 100]
    assert [r.reason for r in records] == ["initial_lock", "stronger_ap", "stronger_ap"]
    for r in records[1:]:
        # the gap is the retune latency rounded up to the frame grid (the meter sees only frames)
        assert 0.2 - 1e-9 <= r.downtime_s <= 0.2 + 2 / 50.0 + 1e-9
        assert r.t_last_old <= r.t_request <= r.t_first_new


def test_without_hysteresis_noise_causes_flapping():
    # the control experiment: with margin 0 and no dwell the same traces do flap, so the test above can fail
    flaps = 0
    for seed in (1, 2, 3, 4):
        policy, meter = ChannelSwitchPolicy(SwitchConfig(margin_db=0.0, min_dwell_s=0.0, smoothing_tau_s=0.0)), \
            DowntimeMeter()
        locks, _ = drive(policy, meter, 0.2, seed=seed)
        flaps += len(locks) - 3
    assert flaps > 0


def test_dwell_and_margin():
    p = ChannelSwitchPolicy(SwitchConfig(margin_db=5.0, min_dwell_s=10.0, smoothing_tau_s=0.0))
    a, b = "00:00:00:00:00:01", "00:00:00:00:00:02"
    p.observe_scan([AccessPoint(a, 36, 80, -50), AccessPoint(b, 157, 80, -60)], 0.0)
    d = p.decide(0.0)
    assert d.target.mac == a and d.reason == "initial_lock" and d.from_channel is None and d.bw_mhz == 80
    p.commit(d, 0.0)
    p.observe_scan([AccessPoint(a, 36, 80, -50), AccessPoint(b, 157, 80, -46)], 1.0)
    assert p.decide(1.0) is None                            # stronger, but within the margin
    p.observe_scan([AccessPoint(a, 36, 80, -50), AccessPoint(b, 157, 80, -40)], 2.0)
    assert p.decide(2.0) is None                            # beyond the margin, but dwell not reached
    p.observe_scan([AccessPoint(a, 36, 80, -50), AccessPoint(b, 157, 80, -40)], 10.0)
    d = p.decide(10.0)
    assert d.target.mac == b and d.from_channel == 36 and d.to_channel == 157 and d.reason == "stronger_ap"


def test_current_lost_switches_at_once_and_frames_refresh():
    p = ChannelSwitchPolicy(SwitchConfig(margin_db=10.0, min_dwell_s=100.0, stale_after_s=5.0))
    a, b = "00:00:00:00:00:01", "00:00:00:00:00:02"
    p.observe_scan([AccessPoint(a, 36, 20, -50), AccessPoint(b, 157, 20, -70)], 0.0)
    p.commit(p.decide(0.0), 0.0)
    for k in range(1, 60):                                  # CSI frames keep the current AP fresh between scans
        p.observe_frame(a, -52, k * 0.1)
        p.observe_frame("ff:ff:ff:ff:ff:ff", -10, k * 0.1)  # unknown transmitters are not candidates
    p.observe_scan([AccessPoint(b, 157, 20, -70)], 5.5)
    assert p.decide(5.9) is None
    p.observe_scan([AccessPoint(b, 157, 20, -70)], 11.0)
    d = p.decide(11.0)
    assert d.target.mac == b and d.reason == "current_lost"


def test_downtime_meter_in_flight_old_frames_and_expiry():
    m = DowntimeMeter(timeout_s=2.0)
    m.frame(1.0, 42)
    m.begin(36, 157, 80, "aa:bb:cc:dd:ee:ff", "service", 1.05)
    assert m.frame(1.10, 42) is None                        # still in flight on the old channel: counts as "last"
    assert m.frame(1.20, 38) is None                        # another channel entirely: ignored
    rec = m.frame(1.40, 155)
    assert rec.downtime_s == pytest.approx(0.30) and rec.t_last_old == 1.10 and not m.pending
    m.begin(157, 36, 80, "", "service", 5.0)
    assert m.expire(6.0) is None
    rec = m.expire(7.5)
    assert rec.downtime_s is None and rec.t_first_new is None


@pytest.mark.parametrize("kw", [dict(margin_db=-1), dict(min_dwell_s=float("nan")), dict(stale_after_s=0),
                                dict(bw_mhz=160)])
def test_bad_config(kw):
    with pytest.raises(ParameterError):
        ChannelSwitchPolicy(SwitchConfig(**kw))
