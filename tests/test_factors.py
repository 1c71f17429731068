"""wiros.factors: error convention, Jacobians, mirror handling, iSAM2 well-posedness."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import A, L, X

from wiros.convention import local_bearing, wrap_angle
from wiros.factors import (ArrayMount, BadSigmaError, Mirror, bearing_factor, bearing_noise, two_way_factors,
                           weak_pose_prior)

QUADRANT_TARGETS = [(3.0, 1.0), (-2.0, 2.5), (-1.5, -3.0), (2.0, -2.0), (0.0, 4.0), (-4.0, 0.01)]


def _values(observer: gtsam.Pose2, target, target_is_point: bool) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(X(0), observer)
    if target_is_point:
        v.insert(L(0), np.asarray(target, dtype=float))
    else:
        v.insert(L(0), target)
    return v


def _numeric_jacobians(factor, values: gtsam.Values, keys, eps: float = 1e-6) -> list[np.ndarray]:
    """Central differences of the unwhitened error w.r.t. each key's tangent space (retract)."""
    out = []
    for key in keys:
        try:
            base = values.atPose2(key)
        except RuntimeError:
            base = np.asarray(values.atPoint2(key))
        dim = 3 if isinstance(base, gtsam.Pose2) else 2
        cols = []
        for i in range(dim):
            d = np.zeros(dim)
            d[i] = eps
            vp, vm = gtsam.Values(values), gtsam.Values(values)
            if dim == 3:
                vp.update(key, base.retract(d))
                vm.update(key, base.retract(-d))
            else:
                vp.update(key, base + d)
                vm.update(key, base - d)
            ep, em = factor.unwhitenedError(vp)[0], factor.unwhitenedError(vm)[0]
            cols.append(wrap_angle(ep - em) / (2 * eps))
        out.append(np.array(cols).reshape(1, dim))
    return out


def _analytic_jacobians(factor, values: gtsam.Values) -> list[np.ndarray]:
    """Jacobians from factor.linearize (unit sigma, so whitening is the identity)."""
    jf = factor.linearize(values)
    A_ = jf.jacobian()[0]
    assert list(jf.keys()) == list(factor.keys())
    dims = [3 if _is_pose(values, k) else 2 for k in factor.keys()]
    return [A_[:, sum(dims[:i]):sum(dims[:i + 1])] for i in range(len(dims))]


def _is_pose(values: gtsam.Values, key: int) -> bool:
    try:
        values.atPose2(key)
        return True
    except RuntimeError:
        return False


@pytest.mark.parametrize("target_xy", QUADRANT_TARGETS)
@pytest.mark.parametrize("yaw_deg", [0.0, 100.0, -135.0])
@pytest.mark.parametrize("kind", ["point", "pose"])
@pytest.mark.parametrize("lever", [(0.0, 0.0), (0.3, -0.2)])
def test_error_convention_every_quadrant(target_xy, yaw_deg, kind, lever):
    mount = ArrayMount(math.radians(30.0), lever)
    obs = gtsam.Pose2(1.0, -0.5, math.radians(yaw_deg))
    array_xy = np.asarray(obs.transformFrom(np.asarray(lever)))
    target = np.asarray(target_xy) + np.array([1.0, -0.5])
    truth = local_bearing(array_xy, obs.theta() + mount.yaw_offset_rad, target)
    tgt = target if kind == "point" else gtsam.Pose2(target[0], target[1], 0.7)
    values = _values(obs, tgt, kind == "point")
    f = bearing_factor(X(0), L(0), truth, 0.05, target=kind, observer_mount=mount, robust=None)
    assert abs(f.unwhitenedError(values)[0]) < 1e-9
    # error = wrap(predicted - measured): a measurement 0.1 rad larger than the truth gives error -0.1.
    f2 = bearing_factor(X(0), L(0), truth + 0.1, 0.05, target=kind, observer_mount=mount, robust=None)
    assert f2.unwhitenedError(values)[0] == pytest.approx(-0.1, abs=1e-9)


def test_native_factor_is_used_without_lever_arm():
    f = bearing_factor(X(0), L(0), 0.3, 0.1, target="point", observer_mount=ArrayMount(0.5))
    assert isinstance(f, gtsam.BearingFactor2D)
    f = bearing_factor(X(0), A(0), 0.3, 0.1, target="pose")
    assert isinstance(f, gtsam.BearingFactorPose2)
    f = bearing_factor(X(0), A(0), 0.3, 0.1, observer_mount=ArrayMount(0.0, (0.1, 0.0)))
    assert isinstance(f, gtsam.CustomFactor)


@pytest.mark.parametrize("kind", ["point", "pose"])
@pytest.mark.parametrize("mount,lever_t", [(ArrayMount(), (0.0, 0.0)), (ArrayMount(0.4, (0.25, -0.1)), (0.0, 0.0)),
                                          (ArrayMount(-1.2, (0.0, 0.3)), (-0.2, 0.15))])
@pytest.mark.parametrize("mirror", ["none", "mixture"])
def test_jacobians_match_central_differences(kind, mount, lever_t, mirror):
    if kind == "point" and lever_t != (0.0, 0.0):
        lever_t = (0.0, 0.0)
    obs = gtsam.Pose2(0.3, 0.8, 2.1)
    tgt = np.array([-2.0, 3.5]) if kind == "point" else gtsam.Pose2(-2.0, 3.5, -0.6)
    values = _values(obs, tgt, kind == "point")
    f = bearing_factor(X(0), L(0), 0.2, 1.0, target=kind, observer_mount=mount, target_lever_arm_m=lever_t,
                       mirror=mirror, robust=None)
    numeric = _numeric_jacobians(f, values, [X(0), L(0)])
    analytic = _analytic_jacobians(f, values)
    for hn, ha in zip(numeric, analytic):
        np.testing.assert_allclose(ha, hn, atol=1e-6)


def test_custom_and_native_agree_when_both_apply():
    obs = gtsam.Pose2(0.3, 0.8, 2.1)
    values = _values(obs, np.array([-2.0, 3.5]), True)
    mount = ArrayMount(0.4)
    native = bearing_factor(X(0), L(0), 0.2, 1.0, target="point", observer_mount=mount, robust=None)
    custom = bearing_factor(X(0), L(0), 0.2, 1.0, target="point", observer_mount=mount, mirror="mixture",
                            robust=None)
    assert isinstance(custom, gtsam.CustomFactor)
    # 0.2 and its twin are far apart, and the geometry sits near neither; the mixture picks the nearer branch.
    e_native = native.unwhitenedError(values)[0]
    e_twin = wrap_angle(e_native + 0.2 - (math.pi - 0.2))
    assert custom.unwhitenedError(values)[0] == pytest.approx(min(e_native, e_twin, key=abs), abs=1e-12)


def test_mirror_estimate_picks_branch_behind_the_array():
    obs = gtsam.Pose2(0.0, 0.0, 0.0)
    target = np.array([-3.0, 1.0])                      # behind a y-axis ULA: true local bearing ≈ 161.6°
    true_local = math.atan2(1.0, -3.0)
    reported = math.pi - true_local                     # the front-half twin the ULA reports (≈ 18.4°)
    values = _values(obs, target, True)
    plain = bearing_factor(X(0), L(0), reported, 0.05, target="point", robust=None)
    picked = bearing_factor(X(0), L(0), reported, 0.05, target="point", mirror=Mirror.ESTIMATE, values=values,
                            robust=None)
    mixture = bearing_factor(X(0), L(0), reported, 0.05, target="point", mirror="mixture", robust=None)
    assert abs(plain.unwhitenedError(values)[0]) > 2.0
    assert abs(picked.unwhitenedError(values)[0]) < 1e-9
    assert abs(mixture.unwhitenedError(values)[0]) < 1e-9


def test_robust_noise_downweights_outliers():
    obs = gtsam.Pose2()
    values = _values(obs, np.array([5.0, 0.0]), True)
    plain = bearing_factor(X(0), L(0), 0.8, 0.05, target="point", robust=None)
    huber = bearing_factor(X(0), L(0), 0.8, 0.05, target="point", robust="huber")
    cauchy = bearing_factor(X(0), L(0), 0.8, 0.05, target="point", robust="cauchy")
    assert cauchy.error(values) < huber.error(values) < plain.error(values)


@pytest.mark.parametrize("sigma", [0.0, -1.0, float("nan"), float("inf")])
def test_bad_sigma_is_a_typed_error(sigma):
    with pytest.raises(BadSigmaError):
        bearing_noise(sigma)


def _isam_first_ap_sight(with_prior: bool) -> gtsam.Values:
    """Robot pose known, one new AP (Pose2, yaw unknown) seen once by a two-way pair: no range information."""
    robot, ap = gtsam.Pose2(0.0, 0.0, 0.3), gtsam.Pose2(4.0, 2.0, -2.0)
    values = gtsam.Values()
    values.insert(X(0), robot)
    values.insert(A(0), robot)
    values.update(A(0), gtsam.Pose2(3.0, 1.0, 0.0))       # initial guess from the robot-side ray
    truth = gtsam.Values()
    truth.insert(X(0), robot)
    truth.insert(A(0), ap)
    from wiros.factors import predicted_local_bearing
    b_robot = predicted_local_bearing(truth, X(0), A(0))
    b_ap = predicted_local_bearing(truth, A(0), X(0))
    graph = gtsam.NonlinearFactorGraph()
    graph.add(gtsam.PriorFactorPose2(X(0), robot, gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)))
    for f in two_way_factors(X(0), A(0), b_robot, b_ap, 0.02, 0.02, robust=None):
        graph.add(f)
    if with_prior:
        graph.add(weak_pose_prior(A(0), values.atPose2(A(0))))
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(0.001)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    isam.update(graph, values)
    for _ in range(10):
        isam.update()
    return isam.calculateEstimate()


def test_isam2_first_ap_sight_is_indeterminate_without_prior():
    with pytest.raises(RuntimeError, match="[Ii]ndetermin"):
        _isam_first_ap_sight(with_prior=False)


def test_weak_prior_keeps_isam2_well_posed_and_on_the_ray():
    est = _isam_first_ap_sight(with_prior=True)
    ap = est.atPose2(A(0))
    robot = est.atPose2(X(0))
    # The AP stays on the measured robot-side ray (bearing toward (4, 2)) even though its range is unobserved.
    bearing_world = math.atan2(ap.y() - robot.y(), ap.x() - robot.x())
    assert abs(wrap_angle(bearing_world - math.atan2(2.0, 4.0))) < 1e-3
