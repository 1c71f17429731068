"""SLAM re-anchoring on a kidnap: global fixes that jump away (and stay consistent) start a new segment."""

from __future__ import annotations

import numpy as np

from wiros_slam import ApSpec, SlamBackend, SlamConfig


def _truth(t: np.ndarray, kidnap_s: float) -> np.ndarray:
    """Drives +x at 1 m/s; at ``kidnap_s`` it is carried to (40, 20) facing +y and keeps driving (+y)."""
    p = np.zeros((len(t), 3))
    pre = t < kidnap_s
    p[pre, 0] = t[pre]
    p[~pre] = np.column_stack([np.full((~pre).sum(), 40.0), 20.0 + (t[~pre] - kidnap_s),
                               np.full((~pre).sum(), np.pi / 2)])
    return p


def test_kidnap_fixes_start_a_new_segment_at_the_fixed_pose():
    rng = np.random.default_rng(4)
    be = SlamBackend([ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01")], "robot", None, SlamConfig())
    dt, kidnap = 0.1, 10.0
    t = np.arange(0.0, 20.0, dt)
    anchored = []
    for i, ti in enumerate(t):
        be.add_odometry(float(ti), float(ti), 0.0, 0.0)     # odometry never sees the jump: keeps going +x
        if i % 2 == 0 and ti > 1.0:                          # 5 Hz fixes (0.5 m noise), 1 s late like the localizer
            tf = ti - 1.0
            xy = _truth(np.array([tf]), kidnap)[0, :2] + rng.normal(0, 0.5, 2)
            if be.offer_fix(float(tf), xy, np.eye(2) * 0.25):
                anchored.append(float(tf))
    be.flush()
    assert len(anchored) == 1 and kidnap < anchored[0] < kidnap + 5.0      # once, within seconds of the kidnap
    assert be.stats["reanchors"] == 1 and len(be.segments()) == 2
    kt, kp = be.keyframes()
    ref = _truth(kt, kidnap)
    pre = kt < kidnap
    assert np.max(np.hypot(*(kp[pre, :2] - ref[pre, :2]).T)) < 0.05           # first segment: the odometry
    new = kt >= be.segment_starts_s[0]
    err = np.hypot(*(kp[new, :2] - ref[new, :2]).T)
    assert np.median(err) < 1.0, err                                          # second segment: at the fixes
    assert abs(np.angle(np.exp(1j * (kp[new, 2][-1] - np.pi / 2)))) < 0.5     # heading from the rigid fit
    _, pose, _ = be.current_pose()
    assert np.hypot(pose.x() - 40.0, pose.y() - (20.0 + t[-1] - kidnap)) < 1.5


def test_agreeing_or_inconsistent_fixes_do_not_reanchor():
    rng = np.random.default_rng(5)
    be = SlamBackend([ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01")], "robot", None, SlamConfig())
    for i, ti in enumerate(np.arange(0.0, 20.0, 0.1)):
        be.add_odometry(float(ti), float(ti), 0.0, 0.0)
        if i % 2 == 0:
            if ti < 10.0:      # agrees with the odometry
                assert not be.offer_fix(float(ti), np.array([ti, 0.0]) + rng.normal(0, 1.0, 2), np.eye(2))
            else:              # far but wildly scattered (a lost localizer): not a consistent jump
                assert not be.offer_fix(float(ti), rng.uniform(-50, 50, 2) + [100.0, 0.0], np.eye(2))
    assert be.stats["reanchors"] == 0 and len(be.segments()) == 1 and be.stats["fixes_in"] == 100
    assert not be.offer_fix(float("nan"), np.zeros(2), np.eye(2))


def _drive_with_kidnap_fixes(be: SlamBackend, fix_cov: np.ndarray, status: str | None, kidnap: float = 10.0,
                             offset: np.ndarray | None = None) -> list[float]:
    """Odometry along +x; 5 Hz fixes of the kidnapped truth (exact, plus ``offset``); the times that re-anchored."""
    anchored = []
    for i, ti in enumerate(np.arange(0.0, 20.0, 0.1)):
        be.add_odometry(float(ti), float(ti), 0.0, 0.0)
        if i % 2 == 0 and ti > 1.0:
            tf = ti - 1.0
            xy = _truth(np.array([tf]), kidnap)[0, :2] + (0.0 if offset is None else offset)
            if be.offer_fix(float(tf), xy, fix_cov, status):
                anchored.append(float(tf))
    return anchored


def test_fixes_that_are_not_tracking_or_too_uncertain_do_not_reanchor():
    # the same consistent 40 m jump that re-anchors with a confident, tracking source ...
    be = SlamBackend([ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01")], "robot", None, SlamConfig())
    assert len(_drive_with_kidnap_fixes(be, np.eye(2) * 0.25, "tracking")) == 1
    # ... is ignored while the localizer is lost / waiting
    for status in ("lost", "waiting"):
        be = SlamBackend([ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01")], "robot", None, SlamConfig())
        assert _drive_with_kidnap_fixes(be, np.eye(2) * 0.25, status) == []
        assert be.stats["reanchors"] == 0 and be.stats["fixes_untrusted"] > 0 and len(be.segments()) == 1
    # ... and when the fix's own sigma (15 m on one axis) makes the jump < 3 sigma
    be = SlamBackend([ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01")], "robot", None, SlamConfig())
    assert _drive_with_kidnap_fixes(be, np.diag([0.25, 225.0]), "tracking") == []
    assert be.stats["reanchors"] == 0 and be.stats["fixes_untrusted"] > 0


def test_fixes_next_to_an_ap_do_not_reanchor():
    # an AP (known position) right where the post-kidnap fixes land: AoA fixes there are ill-conditioned
    ap_near = ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01", xy_m=np.array([40.5, 25.0]))
    be = SlamBackend([ap_near], "robot", None, SlamConfig())
    kidnap = 10.0
    anchored = []
    for i, ti in enumerate(np.arange(0.0, 20.0, 0.1)):
        be.add_odometry(float(ti), float(ti), 0.0, 0.0)
        if i % 2 == 0 and ti > 1.0:
            tf = ti - 1.0
            # the localizer's fixes collapse onto the AP once the truth passes it
            xy = _truth(np.array([tf]), kidnap)[0, :2] if tf < kidnap else np.array([40.5, 25.0]) + 0.2
            if be.offer_fix(float(tf), xy, np.eye(2) * 0.25, "tracking"):
                anchored.append(float(tf))
    assert anchored == [] and be.stats["reanchors"] == 0 and be.stats["fixes_untrusted"] > 0
    # the true fixes (which reach the AP only 5 s after the kidnap) re-anchor before that
    be = SlamBackend([ap_near], "robot", None, SlamConfig())
    assert len(_drive_with_kidnap_fixes(be, np.eye(2) * 0.25, "tracking")) == 1


def test_bearings_are_held_off_while_a_jump_is_pending():
    from types import SimpleNamespace
    be = SlamBackend([ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01")], "robot", None,
                     SlamConfig(bearing_min_interval_s=0.0))   # every bearing of the 10 Hz stream reaches the hold-off
    kidnap, first_far = 10.0, None
    for i, ti in enumerate(np.arange(0.0, 20.0, 0.1)):
        be.add_bearing(SimpleNamespace(t=float(ti), rx_id="robot", txmac="02:00:00:00:01:01", rssi_dbm=-50.0,
                                       aoa_rad=0.3, sigma_aoa_rad=0.05))
        be.add_odometry(float(ti), float(ti), 0.0, 0.0)
        if i % 2 == 0 and ti > 1.0:
            tf = ti - 1.0
            xy = _truth(np.array([tf]), kidnap)[0, :2]
            if first_far is None and tf >= kidnap:
                first_far = tf
            be.offer_fix(float(tf), xy, np.eye(2) * 0.25, "tracking")
    assert be.stats["reanchors"] == 1
    # dropped: the bearings from the first far fix to the re-anchor (~2 s at 10 Hz), nothing before the kidnap
    assert 10 <= be.stats["dropped_suspect"] <= 40, be.stats
    assert be.stats["robot_side"] + be.stats["dropped_suspect"] + be.stats["dropped_before_odom"] <= 200


def test_bearings_held_for_a_false_alarm_are_used_not_lost():
    """Far fixes that stop before ``reanchor_hold_s`` (the localizer jumped, the robot did not) end the hold-off
    without a re-anchor: the bearings held meanwhile go into the map like the others (they used to be dropped)."""
    from types import SimpleNamespace
    be = SlamBackend([ApSpec("ap1", "127.0.1.1", "02:00:00:00:01:01")], "robot", None,
                     SlamConfig(bearing_min_interval_s=0.0))
    n_bearings = 0
    for i, ti in enumerate(np.arange(0.0, 20.0, 0.1)):
        be.add_odometry(float(ti), float(ti), 0.0, 0.0)
        be.add_bearing(SimpleNamespace(t=float(ti), rx_id="robot", txmac="02:00:00:00:01:01", rssi_dbm=-50.0,
                                       aoa_rad=0.3, sigma_aoa_rad=0.05))
        n_bearings += 1
        if i % 2 == 0 and ti > 1.0:
            tf = ti - 1.0
            far = 8.0 <= tf < 9.0                       # 1 s of fixes 20 m off, then agreeing ones again
            xy = np.array([tf + (20.0 if far else 0.0), 0.0])
            be.offer_fix(float(tf), xy, np.eye(2) * 0.25, "tracking")
    be.flush()
    assert be.stats["reanchors"] == 0 and be.stats["dropped_suspect"] == 0, be.stats
    assert be.stats["robot_side"] == n_bearings, be.stats
