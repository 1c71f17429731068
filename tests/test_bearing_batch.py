"""Batched bearing estimation (issue #16 item 1): ``BearingPipeline.process_batch`` / ``estimate_batch`` against the
per-frame path (a differential test over seeds, geometries, windows and every vectorised estimator), the exact
rewrites it is built on, and bad input inside a batch."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from test_bearing_kit import calibration_scene, robot_frames
from wiros.arrays import rtac86u_ula, square_0019
from wiros.bearing import (ALGORITHMS, Bearing, BearingPipeline, CalibrationStore, Drop, calibrate_wireless,
                           make_estimator, preprocess)
from wiros.bearing.algorithms import REGISTRY, BearingEstimator
from wiros.bearing.algorithms import batch as batch_mod
from wiros.bearing.algorithms.spectrum import angle_steering, delay_steering
from wiros.bearing.errors import BearingError
from wiros.sim.engine import Simulator
from wiros.sim.scene import Scene

AOA_TOL_DEG = 0.01          # the tolerances
SIGMA_REL_TOL = 0.01
EXACT_TOL = 1e-7            # the batched path is exact up to rounding: a formula slip below the tolerances
                            # (e.g. 5% more snapshots in the sigma model) must still fail
REQUIRED = {"fft", "aoa_only", "full_svd", "rx_svd"}


def vectorised_estimators() -> list[str]:
    """Registered estimators that override the looping default of ``estimate_windows``."""
    return sorted(n for n, cls in REGISTRY.items() if cls.estimate_windows is not BearingEstimator.estimate_windows)


def test_the_required_estimators_are_vectorised():
    assert REQUIRED <= set(vectorised_estimators())


def _square_scene(seed: int) -> Simulator:
    """A robot with the square 4-antenna array (full-circle θ grid) near a 4-antenna beacon, reflecting walls."""
    room = [[-6, -6], [6, -6], [6, 6], [-6, 6]]
    scene = Scene.from_dict({
        "name": "batch_square",
        "walls": [{"polygon": room, "reflection": -0.4}],
        "defaults": {"channel": 36, "bw_mhz": 80, "tx_power_dbm": 20, "noise_figure_db": 7},
        "aps": [{"id": "beacon", "position": [1.0, 0.5], "array": "rtac86u_ula", "rate_hz": 20}],
        "robots": [{"id": "robot", "array": "square_0019",
                    "trajectory": {"type": "random", "centre": [0.0, 0.0], "radius_m": 3.0, "speed_mps": 0.8}}],
    })
    return Simulator(scene, seed=seed, duration_s=30.0)


def _calibrated(sim, array, t_cal: float, t0: float, t1: float):
    cal_frames, cal_truth = robot_frames(sim, 0.0, t_cal)
    cal, _ = calibrate_wireless([preprocess(f) for f in cal_frames], cal_truth, array, cal_frames[0].rx_id)
    frames, _ = robot_frames(sim, t0, t1)
    return CalibrationStore([cal]), frames


# (scene id, array) -> (store, frames); three seeds, two geometries (ULA front half-plane, square full circle),
# single- and 4-antenna beacons
SCENES = {
    "ula_seed2_mimo": lambda: (rtac86u_ula(), *_calibrated(calibration_scene(seed=2, tx_array="rtac86u_ula"),
                                                           rtac86u_ula(), 10.0, 40.0, 43.0)),
    "ula_seed7_single": lambda: (rtac86u_ula(), *_calibrated(calibration_scene(seed=7), rtac86u_ula(), 10.0, 60.0,
                                                             63.0)),
    "square_seed3": lambda: (square_0019(), *_calibrated(_square_scene(3), square_0019(), 8.0, 15.0, 18.0)),
}


@pytest.fixture(scope="module")
def scenes():
    return {name: make() for name, make in SCENES.items()}


def _compare(a: list, b: list, label: str, exact: bool = True) -> None:
    """Per-frame results ``a`` against batched ``b``: same type and drop reason; AoA, sigma, AoD within the issue's
    tolerance and (``exact``) within :data:`EXACT_TOL` (rad, relative)."""
    assert len(a) == len(b), label
    for k, (x, y) in enumerate(zip(a, b)):
        assert type(x) is type(y), f"{label} frame {k}: {x!r} vs {y!r}"
        if isinstance(x, Drop):
            assert x == y, f"{label} frame {k}"
            continue
        d_aoa = abs((x.aoa_rad - y.aoa_rad + np.pi) % (2 * np.pi) - np.pi)
        assert np.rad2deg(d_aoa) <= AOA_TOL_DEG, f"{label} frame {k}: AoA {x.aoa_deg} vs {y.aoa_deg}"
        assert abs(y.sigma_aoa_rad / x.sigma_aoa_rad - 1.0) <= SIGMA_REL_TOL, \
            f"{label} frame {k}: sigma {x.sigma_aoa_rad} vs {y.sigma_aoa_rad}"
        if exact:
            assert d_aoa <= EXACT_TOL and abs(y.sigma_aoa_rad / x.sigma_aoa_rad - 1.0) <= EXACT_TOL, \
                f"{label} frame {k}: AoA {x.aoa_rad} vs {y.aoa_rad}, sigma {x.sigma_aoa_rad} vs {y.sigma_aoa_rad}"
        assert (x.aod_rad is None) == (y.aod_rad is None), f"{label} frame {k}"
        if x.aod_rad is not None:
            assert np.rad2deg(abs(x.aod_rad - y.aod_rad)) <= AOA_TOL_DEG, f"{label} frame {k}"
        assert (x.t, x.rx_id, x.txmac, x.chan, x.bw_mhz, x.calibrated, x.seq, x.algorithm) == \
            (y.t, y.rx_id, y.txmac, y.chan, y.bw_mhz, y.calibrated, y.seq, y.algorithm), f"{label} frame {k}"


def _two_transmitters(frames):
    """The frames, with every third one re-addressed to a second transmitter (two interleaved windows)."""
    out = []
    for k, f in enumerate(frames):
        g = copy.copy(f)
        if k % 3 == 0:
            g.txmac = "02:00:00:00:00:99"
        out.append(g)
    return out


@pytest.mark.parametrize("algo", vectorised_estimators())
@pytest.mark.parametrize("scene", sorted(SCENES))
@pytest.mark.parametrize("window", [1, 5])
def test_batch_equals_per_frame(scenes, scene, algo, window):
    array, store, frames = scenes[scene]
    frames = _two_transmitters(frames)
    options = {"tx_array": rtac86u_ula()} if scene == "ula_seed2_mimo" else {}
    per_frame = BearingPipeline(array, algo, store, window=window, **options)
    batched = BearingPipeline(array, algo, store, window=window, **options)
    a = [per_frame.process(f) for f in frames]
    b = batched.process_batch(frames[:7]) + batched.process_batch(frames[7:])    # windows carry across calls
    _compare(a, b, f"{scene}/{algo}/window {window}")
    assert sum(isinstance(x, Bearing) for x in b) > 0.9 * len(frames)
    assert per_frame.drops == batched.drops and (per_frame.n_in, per_frame.n_out) == (batched.n_in, batched.n_out)
    assert per_frame.n_transmitters == batched.n_transmitters == 2


@pytest.mark.parametrize("algo", ["fft", "full_svd", "aoa_only"])
def test_batch_profiles_equal_per_frame(scenes, algo):
    array, store, frames = scenes["ula_seed2_mimo"]
    per_frame = BearingPipeline(array, algo, store, window=3)
    batched = BearingPipeline(array, algo, store, window=3)
    a = [per_frame.process(f, with_profile=True) for f in frames[:12]]
    b = batched.process_batch(frames[:12], with_profile=True)
    _compare(a, b, algo)
    for x, y in zip(a, b):
        assert y.profile is not None and y.profile.kind == x.profile.kind
        assert y.profile.power.shape == x.profile.power.shape
        np.testing.assert_allclose(y.profile.power, x.profile.power, rtol=1e-9, atol=1e-12 * x.profile.power.max())
    assert all(b.profile is None for b in batched.process_batch(frames[12:14]))     # default: no profile


def test_estimators_without_a_vectorised_path_loop(scenes):
    array, store, frames = scenes["ula_seed7_single"]
    looped = sorted(set(ALGORITHMS) - set(vectorised_estimators()))
    assert looped                                            # music and spotfi keep the per-window loop
    for algo in looped:
        ref = BearingPipeline(array, algo, store, window=2)
        a = [ref.process(f) for f in frames[:4]]
        b = BearingPipeline(array, algo, store, window=2).process_batch(frames[:4])
        _compare(a, b, algo)


def _bad(frame, kind):
    f = copy.copy(frame)
    f.csi = np.array(frame.csi)
    if kind == "nan":
        f.csi[10, 1, 0] = np.nan
    elif kind == "zero":
        f.csi[:] = 0
    elif kind == "chains":
        f.csi[:, 1:, :] = 0
    elif kind == "bw":
        f.bw_mhz = 160
    elif kind == "shape":
        f.csi = f.csi[:100]
    elif kind == "channel":
        f.chan = 999
    elif kind == "rssi":
        f.rssi_dbm = -99.0
    elif kind == "one_chain_missing":        # still usable, on 3 chains: a batch group of its own
        f.csi[:, 2, :] = 0
    return f


@pytest.mark.parametrize("algo", sorted(REQUIRED))
def test_malformed_frames_in_a_batch_are_dropped_and_counted_without_losing_neighbours(scenes, algo):
    array, store, frames = scenes["ula_seed2_mimo"]
    kinds = ["nan", "zero", "chains", "bw", "shape", "channel", "rssi", "one_chain_missing"]
    batch = []
    for k, kind in enumerate(kinds):
        batch += [frames[2 * k], _bad(frames[2 * k + 1], kind)]
    batch.append(frames[2 * len(kinds)])
    per_frame = BearingPipeline(array, algo, store, window=4)
    batched = BearingPipeline(array, algo, store, window=4)
    a = [per_frame.process(f) for f in batch]
    b = batched.process_batch(batch)
    _compare(a, b, algo)
    expected = {"nan_csi": 1, "zero_csi": 1, "missing_chains": 1, "unknown_bw": 1, "bad_shape": 1,
                "bad_channel": 1, "low_rssi": 1}
    assert dict(batched.drops) == expected == dict(per_frame.drops)
    good = [k for k in range(len(batch)) if k % 2 == 0] + [len(batch) - 2]           # the 3-chain frame is fine
    assert all(isinstance(b[k], Bearing) for k in good)
    assert b[len(batch) - 2].sigma_aoa_rad > 0
    assert batched.n_out == len(good) and batched.n_in == len(batch)


def test_an_estimation_error_inside_a_pipeline_batch_is_a_drop_of_that_frame_only(scenes):
    array, store, frames = scenes["ula_seed2_mimo"]
    two_chains = _bad(frames[3], "one_chain_missing")
    two_chains.csi[:, 1, :] = 0                               # preprocesses (2 chains), but spotfi needs 3
    batch = frames[:3] + [two_chains] + frames[4:7]
    per_frame = BearingPipeline(array, "spotfi", store, window=2)
    batched = BearingPipeline(array, "spotfi", store, window=2)
    a = [per_frame.process(f) for f in batch]
    b = batched.process_batch(batch)
    _compare(a, b, "spotfi")
    assert isinstance(b[3], Drop) and b[3].reason == "missing_chains" and batched.drops == {"missing_chains": 1}
    assert sum(isinstance(x, Bearing) for x in b) == len(batch) - 1


def test_an_estimator_error_inside_a_batch_costs_only_its_frame(scenes):
    array, store, frames = scenes["ula_seed7_single"]
    est = make_estimator("full_svd", array)
    prepared = [preprocess(f, store.resolve(f.rx_id, f.chan, f.bw_mhz)) for f in frames[:6]]
    alien = copy.copy(prepared[2])
    alien.rx_chains = np.array([0, 1, 7, 8])               # chains the array does not have
    out = est.estimate_batch([[prepared[0]], [], [alien], [prepared[3]], prepared[:5]])
    assert isinstance(out[1], BearingError) and out[1].reason == "empty_window"
    assert isinstance(out[2], BearingError) and out[2].reason == "array_mismatch"
    for k, window in ((0, [prepared[0]]), (3, [prepared[3]]), (4, prepared[:5])):
        ref = est.estimate(window, with_profile=False)
        assert abs(out[k].aoa_rad - ref.aoa_rad) < 1e-9 and abs(out[k].sigma_aoa_rad / ref.sigma_aoa_rad - 1) < 1e-9


def test_process_batch_takes_only_frames_and_touches_no_state_otherwise(scenes):
    array, store, frames = scenes["ula_seed7_single"]
    pipe = BearingPipeline(array, "fft", store)
    with pytest.raises(TypeError, match="frame_from_sim"):
        pipe.process_batch([frames[0], object()])
    assert pipe.n_in == 0 and pipe.n_transmitters == 0
    assert pipe.process_batch([]) == []
    ref = BearingPipeline(array, "fft", store)
    for k in range(3):                                       # below MIN_VECTORISED: the per-frame path itself
        _compare([ref.process(frames[k])], pipe.process_batch([frames[k]]), f"single {k}")


# --- the exact rewrites ---------------------------------------------------------------------------------------

@pytest.mark.parametrize("symmetric", [True, False])
def test_delay_plan_equals_the_complex_matched_filter(symmetric):
    rng = np.random.default_rng(1)
    k = np.r_[-122:-1, 2:123] if symmetric else np.r_[-122:-1, 2:124]
    f = k * 312_500.0
    r = np.linspace(-20, 60, 37)
    plan = batch_mod.DelayPlan.build(f, r)
    assert plan.symmetric == symmetric
    x = rng.standard_normal((k.size, 5, 3)) + 1j * rng.standard_normal((k.size, 5, 3))
    ref = np.einsum("kd,kab->dab", delay_steering(f, r).conj(), x)                   # (n_range, 5, 3)
    y = plan.apply(x[:, :, ::-1])                                                     # any strides
    np.testing.assert_allclose(y, ref[:, :, ::-1], rtol=0, atol=1e-10 * np.abs(ref).max())
    y = plan.apply(x, single=True)
    assert y.dtype == np.complex64
    np.testing.assert_allclose(y, ref, rtol=0, atol=1e-5 * np.abs(ref).max())


@pytest.mark.parametrize("array", [rtac86u_ula(), square_0019()], ids=lambda a: a.name)
def test_angle_plan_equals_the_hermitian_beamscan(array):
    rng = np.random.default_rng(2)
    theta = np.linspace(-np.pi, np.pi, 90, endpoint=False)
    plan = batch_mod.AnglePlan.build(array.positions_m, theta, 5.2e9)
    a = angle_steering(array.positions_m, theta, 5.2e9)                               # (n_theta, M)
    y = rng.standard_normal((4, 3, 6, 5)) + 1j * rng.standard_normal((4, 3, 6, 5))   # (M, C, cells...)
    coef = plan.coefficients(y.real, y.imag)
    power = np.einsum("tg,g...->t...", plan.basis, coef)
    ref = np.einsum("mc...,tm->tc...", y, a.conj())
    np.testing.assert_allclose(power, (np.abs(ref) ** 2).sum(axis=1), rtol=1e-10, atol=1e-10)
    r = np.einsum("mcx,ncx->xmn", y.reshape(4, 3, -1), y.reshape(4, 3, -1).conj())
    ref_cov = np.einsum("tm,xmn,tn->xt", a.conj(), r, a).real
    np.testing.assert_allclose((plan.basis @ plan.coefficients_cov(r)).T, ref_cov, rtol=1e-10, atol=1e-10)


def test_float32_screening_equals_the_float64_scan_even_when_every_choice_is_redone(scenes, monkeypatch):
    array, store, frames = scenes["ula_seed2_mimo"]
    est = make_estimator("fft", array)
    prepared = [preprocess(f, store.resolve(f.rx_id, f.chan, f.bw_mhz)) for f in frames[:10]]
    rng = np.random.default_rng(3)
    noise = copy.copy(prepared[0])                                                    # no path at all: flat profile
    noise.csi = rng.standard_normal(noise.csi.shape) + 1j * rng.standard_normal(noise.csi.shape)
    vectors = np.stack([p.csi for p in prepared + [noise]])
    exact = est.scan_2d_batch(vectors, prepared[0], full_power=True)
    for tol in (batch_mod.SCREEN_TOL, 10.0):                  # 10: no screening decision is trusted
        monkeypatch.setattr(batch_mod, "SCREEN_TOL", tol)
        screened = est.scan_2d_batch(vectors, prepared[0])
        np.testing.assert_array_equal(screened.j, exact.j)
        np.testing.assert_array_equal(screened.i, exact.i)
        np.testing.assert_allclose(screened.theta_rad, exact.theta_rad, rtol=0, atol=1e-9)
        np.testing.assert_allclose(screened.range_m, exact.range_m, rtol=0, atol=1e-9)
        np.testing.assert_allclose(screened.cut, exact.cut, rtol=1e-9, atol=1e-12 * exact.cut.max())
    # a screening scan that is plain wrong, but trusted for nothing: every choice must come from the float64 redo
    monkeypatch.setattr(batch_mod, "screen_range_profiles",
                        lambda delay, angle, v: rng.random((v.shape[0], est.grid.range_m.size)).astype(np.float32))
    redone = est.scan_2d_batch(vectors, prepared[0])
    np.testing.assert_array_equal(redone.j, exact.j)
    np.testing.assert_allclose(redone.theta_rad, exact.theta_rad, rtol=0, atol=1e-9)


def test_first_strong_peak_flags_close_decisions():
    rp = np.array([[1.0, 0.5, 3.0, 2.0, 4.0, 0.1],          # bin 2: 3.0 ≥ 0.5·4.0, clearly a local maximum
                   [1.0, 0.5, 2.0001, 2.0, 4.0, 0.1]])      # bin 2 beats 0.5·4.0 by 1e-4: too close to trust
    j, certain = batch_mod.first_strong_peak(rp, 0.5, tol_rel=1e-3)
    assert j.tolist() == [2, 2] and certain.tolist() == [True, False]
    j, certain = batch_mod.first_strong_peak(rp, 0.5)
    assert certain.all()
