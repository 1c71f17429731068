"""Batched preprocessing and the batched pipeline's other stages (issue #16 item 1): ``preprocess_batch`` against the
per-frame ``preprocess`` (good frames at 20/40/80 MHz, every kind of bad frame, odd dtypes), the batched SNR and the
screening's low-rank delay kernels against their references, and ``process_batch`` with a calibration monitor,
transmitter expiry and time going backwards against ``process``."""

from __future__ import annotations

import copy
import platform

import numpy as np
import pytest

from test_bearing_kit import calibration_scene, robot_frames
from wiros.arrays import rtac86u_ula
from wiros.bearing import Bearing, BearingPipeline, CalibrationStore, Drop, calibrate_wireless, preprocess
from wiros.bearing.algorithms.batch import DelayPlan
from wiros.bearing.algorithms.sigma import estimate_snr
from wiros.bearing.algorithms.sigma_batch import csi_power_and_snr
from wiros.bearing.algorithms.spectrum import Grid
from wiros.bearing.calibration import Calibration
from wiros.bearing.heap import retain_freed_memory
from wiros.bearing.preprocess import Prepared, subcarrier_plan
from wiros.bearing.preprocess_batch import preprocess_batch
from wiros.bearing.stale import CalibrationMonitor
from wiros.csi.channels import subcarrier_layout
from wiros.csi.frames import Frame

ARRAY = rtac86u_ula()
RX = "127.0.0.2"
CSI_TOL = 1e-12         # relative to the frame's largest |h|: the batched steps round differently, by a few ulp


def _assert_same(a, b, label: str) -> None:
    """A per-frame result ``a`` (Prepared or exception) against the batched ``b``."""
    if isinstance(a, Exception):
        assert type(b) is type(a) and str(b) == str(a) and getattr(b, "reason", None) == getattr(a, "reason", None), \
            f"{label}: {a!r} vs {b!r}"
        return
    assert isinstance(b, Prepared), f"{label}: {b!r}"
    assert b.csi.shape == a.csi.shape and b.csi.dtype == a.csi.dtype, label
    scale = np.nanmax(np.abs(a.csi), initial=0.0)
    np.testing.assert_allclose(b.csi, a.csi, rtol=0, atol=CSI_TOL * scale, equal_nan=True, err_msg=label)
    for name in ("rx_chains", "tx_chains", "freqs_hz", "baseband_hz"):
        np.testing.assert_array_equal(getattr(b, name), getattr(a, name), err_msg=f"{label}: {name}")
    assert (b.chan, b.bw_mhz, b.t, b.calibrated) == (a.chan, a.bw_mhz, a.t, a.calibrated), label
    assert abs(b.sto_s - a.sto_s) <= 1e-9 * abs(a.sto_s) + 1e-20 or (np.isnan(a.sto_s) and np.isnan(b.sto_s)), label


def _batched(p: Prepared) -> bool:
    """True for a frame the vectorised path prepared (its chain arrays are the shared read-only ones), not the
    per-frame fallback: the comparisons below must not pass by falling back everywhere."""
    return not p.rx_chains.flags.writeable and not p.tx_chains.flags.writeable


def _per_frame(frames, cals, rx_allowed=None) -> list:
    out = []
    for f, c in zip(frames, cals):
        try:
            out.append(preprocess(f, c, rx_allowed=rx_allowed))
        except Exception as exc:        # noqa: BLE001  (compared with the batched slot)
            out.append(exc)
    return out


@pytest.fixture(scope="module")
def scene():
    sim = calibration_scene(seed=2, tx_array="rtac86u_ula")
    cal_frames, truth = robot_frames(sim, 0.0, 10.0)
    cal, _ = calibrate_wireless([preprocess(f) for f in cal_frames], truth, ARRAY, RX)
    frames, _ = robot_frames(sim, 30.0, 33.0)
    return cal, frames


def test_preprocess_batch_equals_per_frame_on_simulated_frames(scene):
    cal, frames = scene
    allowed = ARRAY.usable_chains(4)
    cals = [cal if k % 3 else None for k in range(len(frames))]          # calibrated and uncalibrated mixed
    a, b = _per_frame(frames, cals, allowed), preprocess_batch(frames, cals, rx_allowed=allowed)
    assert len(frames) > 40 and all(isinstance(x, Prepared) for x in a)
    for k, (x, y) in enumerate(zip(a, b)):
        _assert_same(x, y, f"frame {k}")
    assert all(_batched(p) for p in b)
    # every frame owns its CSI: a window keeping one frame must not keep the whole chunk alive
    assert all(p.csi.base is None for p in b)
    assert not any(np.shares_memory(p.csi, q.csi) for p, q in zip(b, b[1:]))


def _random_frame(rng, bw_mhz: int, valid: np.ndarray, t: float, dtype=complex) -> Frame:
    nfft = subcarrier_layout(bw_mhz).nfft
    csi = (rng.standard_normal((nfft, 4, 4)) + 1j * rng.standard_normal((nfft, 4, 4))).astype(dtype)
    csi[:, ~valid] = 0
    ramp = np.exp(2j * np.pi * np.arange(nfft) * 0.01 * rng.standard_normal())          # an STO to remove
    return Frame(csi * ramp[:, None, None], valid.copy(), "02:00:00:00:00:01", 16, 36, bw_mhz, -40, t, RX)


@pytest.mark.parametrize("bw_mhz", [20, 40, 80])
def test_preprocess_batch_equals_per_frame_at_every_bandwidth(bw_mhz):
    rng = np.random.default_rng(bw_mhz)
    full = np.ones((4, 4), bool)
    three = full.copy()
    three[3] = False                                                      # a frame group on 3 receive chains
    one_tx = np.zeros((4, 4), bool)
    one_tx[:, 0] = True
    frames = [_random_frame(rng, bw_mhz, (full, three, one_tx)[k % 3], 0.01 * k) for k in range(40)]
    corr = np.exp(1j * rng.uniform(-np.pi, np.pi, (subcarrier_plan(bw_mhz).n_sub, 4)))
    cal = Calibration(RX, 36, bw_mhz, corr)
    cals = [cal if k % 2 else None for k in range(len(frames))]
    a, b = _per_frame(frames, cals), preprocess_batch(frames, cals)
    for k, (x, y) in enumerate(zip(a, b)):
        _assert_same(x, y, f"{bw_mhz} MHz frame {k}")
    assert all(_batched(p) for p in b)


def _bad(frame, kind, cal):
    f = copy.copy(frame)
    f.csi = np.array(frame.csi)
    f.valid = np.array(frame.valid)
    c = cal
    if kind == "nan_on_valid":
        f.csi[10, 1, 0] = np.nan
    elif kind == "inf_on_invalid":          # allowed: the chain is not used
        f.valid[:, 3] = False
        f.csi[10, 1, 3] = np.inf
    elif kind == "zero":
        f.csi[:] = 0
    elif kind == "one_chain":
        f.csi[:, 1:, :] = 0
    elif kind == "zero_valid_chain":        # valid flag, all-zero chain: dropped from the selection
        f.csi[:, 2, :] = 0
    elif kind == "tiny":                    # |h|² underflows: the sums cannot settle it, the per-frame path does
        f.csi *= 1e-170 / np.abs(f.csi).max()
    elif kind == "huge":                    # |h|² overflows (and so does the per-frame STO lag: NaN CSI, both ways)
        f.csi *= 1e170 / np.abs(f.csi).max()
    elif kind == "bw":
        f.bw_mhz = 160
    elif kind == "shape":
        f.csi = f.csi[:100]
    elif kind == "channel":
        f.chan = 999
    elif kind == "cal_key":
        c = Calibration(RX, 149, 80, cal.correction)
    elif kind == "cal_rx":
        c = Calibration("10.0.0.9", cal.chan, cal.bw_mhz, cal.correction)
    elif kind == "cal_shape":
        c = Calibration(RX, cal.chan, cal.bw_mhz, cal.correction[:-1])
    elif kind == "cal_1d":
        c = Calibration(RX, cal.chan, cal.bw_mhz, cal.correction[:, 0])
    elif kind == "int_valid":
        f.valid = f.valid.astype(int)
    elif kind == "complex64":
        f.csi = f.csi.astype(np.complex64)
    elif kind == "real":
        f.csi = np.ascontiguousarray(f.csi.real)
    elif kind == "strided":
        f.csi = np.asfortranarray(f.csi)
    elif kind == "list_csi":
        f.csi = f.csi.tolist()
    elif kind == "no_time":
        f.t = None
    return f, c


BAD = ["nan_on_valid", "inf_on_invalid", "zero", "one_chain", "zero_valid_chain", "tiny", "huge", "bw", "shape",
       "channel", "cal_key", "cal_rx", "cal_shape", "cal_1d", "int_valid", "complex64", "real", "strided", "list_csi",
       "no_time"]


@pytest.mark.filterwarnings("ignore:invalid value encountered in multiply:RuntimeWarning")   # the overflow case
def test_preprocess_batch_gives_every_bad_frame_its_per_frame_error_and_keeps_its_neighbours(scene):
    cal, frames = scene
    batch, cals = [], []
    for k, kind in enumerate(BAD):
        good = frames[2 * k]
        bad, c = _bad(frames[2 * k + 1], kind, cal)
        batch += [good, bad]
        cals += [cal, c]
    a, b = _per_frame(batch, cals, ARRAY.usable_chains(4)), preprocess_batch(batch, cals, ARRAY.usable_chains(4))
    for k, (x, y) in enumerate(zip(a, b)):
        _assert_same(x, y, f"slot {k} ({'good' if k % 2 == 0 else BAD[k // 2]})")
    reasons = {BAD[k // 2]: getattr(x, "reason", type(x).__name__) for k, x in enumerate(a) if isinstance(x, Exception)}
    assert reasons == {"nan_on_valid": "nan_csi", "zero": "zero_csi", "one_chain": "missing_chains",
                       "bw": "unknown_bw", "shape": "bad_shape", "channel": "bad_channel",
                       "cal_key": "calibration_mismatch", "cal_rx": "calibration_mismatch",
                       "cal_shape": "calibration_mismatch", "cal_1d": "IndexError", "no_time": "TypeError"}, reasons
    assert all(isinstance(x, Prepared) and _batched(x) for x in b[0::2])
    assert {BAD[k // 2] for k, x in enumerate(b) if k % 2 and isinstance(x, Prepared) and _batched(x)} == \
        {"inf_on_invalid", "zero_valid_chain", "complex64", "real", "strided"}        # the rest: per-frame path


@pytest.mark.parametrize("layout", ["chains", "transposed"])
def test_batched_snr_equals_the_per_frame_snr(layout):
    rng = np.random.default_rng(4)
    plan = subcarrier_plan(80)
    n = plan.n_sub
    smooth = np.exp(2j * np.pi * np.outer(np.arange(n), [0.004, -0.011, 0.007]))              # a 3-path channel
    csi = np.einsum("kp,fpmt->fkmt", smooth, rng.standard_normal((6, 3, 4, 2)) + 1j)
    csi = csi + 0.01 * (rng.standard_normal(csi.shape) + 1j * rng.standard_normal(csi.shape))
    ref = np.array([estimate_snr(c, plan.baseband_hz) for c in csi])
    stacked = csi if layout == "chains" else np.ascontiguousarray(csi.transpose(0, 1, 3, 2))
    power, snr = csi_power_and_snr(stacked, plan.baseband_hz)
    np.testing.assert_allclose(snr, ref, rtol=1e-9)
    np.testing.assert_allclose(power, [np.vdot(c, c).real for c in csi], rtol=1e-12)
    gaps = np.arange(0, 40, 2) * 312_500.0                         # no three consecutive subcarriers: no SNR
    assert csi_power_and_snr(csi[:, :20], gaps)[1] is None


def test_screening_delay_factors_reproduce_the_kernels():
    grid = Grid.for_array(ARRAY)
    for bw in (20, 40, 80):
        plan = DelayPlan.build(subcarrier_plan(bw).baseband_hz, grid.range_m)
        for kernel, (right, left) in zip((plan.cos_t, plan.sin_t), plan.screen_32):
            assert right.shape[1] < kernel.shape[0]                # rank below the range grid: the saving
            err = np.abs(right.astype(float) @ left.astype(float) - kernel.T).max()
            assert err < 1e-6 * np.abs(kernel).max(), (bw, err)


def test_retain_freed_memory_takes_effect_on_glibc():
    assert retain_freed_memory() is (platform.libc_ver()[0] == "glibc")


def _compare(a: list, b: list) -> None:
    assert len(a) == len(b)
    for k, (x, y) in enumerate(zip(a, b)):
        assert type(x) is type(y), f"frame {k}: {x!r} vs {y!r}"
        if isinstance(x, Drop):
            assert x == y, f"frame {k}"
        else:
            assert abs(x.aoa_rad - y.aoa_rad) < 1e-9 and abs(y.sigma_aoa_rad / x.sigma_aoa_rad - 1) < 1e-9, k
            assert (x.txmac, x.calibrated) == (y.txmac, y.calibrated) and (x.t == y.t or x.t != x.t != y.t != y.t), k


def test_process_batch_feeds_the_calibration_monitor_as_process_does():
    flagged = 0
    for seed in (10, 11, 12):
        sim = calibration_scene(seed=seed)
        cal_frames, truth = robot_frames(sim, 0.0, 8.0)
        cal, _ = calibrate_wireless([preprocess(f) for f in cal_frames], truth, ARRAY, RX)
        before, _ = robot_frames(sim, 10.0, 14.0)
        sim.reset("robot")                                         # a router reboot: new offsets after a gap
        after, _ = robot_frames(sim, 18.0, 24.0)
        frames = before + after
        pipes = [BearingPipeline(ARRAY, "fft", CalibrationStore([cal]), window=1,
                                 monitor=CalibrationMonitor(ARRAY, min_gap_s=1.0)) for _ in range(2)]
        a = [pipes[0].process(f) for f in frames]
        b = pipes[1].process_batch(frames[:37]) + pipes[1].process_batch(frames[37:])
        _compare(a, b)
        key = (RX, 155, 80)
        assert list(pipes[0].newly_stale) == list(pipes[1].newly_stale)
        assert pipes[0].monitor.state(key) == pipes[1].monitor.state(key)
        flagged += pipes[0].monitor.is_stale(key)
    assert flagged >= 1                                            # the comparison covered a stale key


def test_process_batch_expires_and_evicts_transmitters_as_process_does(scene):
    cal, frames = scene
    seq = []
    for k, f in enumerate(frames[:30]):
        g = copy.copy(f)
        g.txmac = f"02:00:00:00:00:{k % 3:02x}"
        g.t = {0: 0.0, 1: 5.0, 2: 1.0}[k // 10] + 0.01 * k           # 5 s of silence, then a jump back in time
        seq.append(g)
    seq[20].t = float("nan")                                      # a frame without a usable time stamp
    pipes = [BearingPipeline(ARRAY, "fft", CalibrationStore([cal]), window=3, window_s=0.5, ttl_s=0.2,
                             max_transmitters=2) for _ in range(2)]
    counts_a, counts_b = [], []
    a = []
    for f in seq:
        a.append(pipes[0].process(f))
        counts_a.append(pipes[0].n_transmitters)
    b = []
    for start in range(0, len(seq), 4):
        b += pipes[1].process_batch(seq[start:start + 4])
        counts_b.append(pipes[1].n_transmitters)
    _compare(a, b)
    assert counts_a[3::4] == counts_b[:len(counts_a[3::4])]
    assert sum(isinstance(x, Bearing) for x in a) >= 25
    # the expected state, by the plain rule: a window is dropped after ttl_s of silence, at most 2 are kept
    last: dict[str, float] = {}
    for f in seq:
        t = float(f.t)
        last = {m: s for m, s in last.items() if not t - s > 0.2}
        last.pop(f.txmac, None)                                   # heard again: the most recent window
        last[f.txmac] = t
        last = dict(list(last.items())[-2:])
    assert pipes[0].n_transmitters == pipes[1].n_transmitters == len(last)


@pytest.mark.parametrize("symmetric", [True, False])
@pytest.mark.parametrize("single", [False, True])
def test_frame_major_delay_filter_equals_the_complex_matched_filter(symmetric, single):
    rng = np.random.default_rng(5)
    k = np.r_[-122:-1, 2:123] if symmetric else np.r_[-122:-1, 2:124]
    plan = DelayPlan.build(k * 312_500.0, np.linspace(-20, 60, 37))
    vectors = rng.standard_normal((3, k.size, 4, 2)) + 1j * rng.standard_normal((3, k.size, 4, 2))   # (F, K, M, C)
    order = np.array([3, 1, 2, 0])
    ref = np.einsum("dk,fkmc->mcfd", plan.kernel, vectors)[order]                          # (M, C, F, D)
    yr, yi = plan.apply_frames(vectors, single=single, order=order)
    assert yr.shape == ref.shape and yr.flags.c_contiguous and yi.flags.c_contiguous
    tol = (1e-5 if single else 1e-12) * np.abs(ref).max()
    np.testing.assert_allclose(yr + 1j * yi, ref, rtol=0, atol=tol)
