"""Per-packet CPU time, AoA error and sigma calibration of every estimator at 80 MHz 4x4 (simulated calibration
scenes with reflections), single-threaded BLAS.

Run: OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_bearing.py [--frames N] [--no-write]
       [--sections estimators,batch]
Replaces the "Bearing estimators" and "Batched bearing estimation (#16 item 1)" sections of bench/RESULTS.md (or
only those named by --sections).

Time is CPU time (time.process_time; the 2-core machine is shared), median of 5 passes over the frames. Batched rows
(``NAME, batched``) time ``BearingEstimator.estimate_batch`` on all the frames at once (what
``BearingPipeline.process_batch`` and ``wiros bearings`` do), its passes interleaved with the per-frame passes so that
both see the same machine load; "batch of 1" is ``estimate_batch`` called per frame (the live-latency case). The
batch section also times the whole pipeline from decoded frames (gating, preprocessing, windows, estimate, Bearing):
``BearingPipeline.process`` per frame against ``process_batch`` on all of them. The bench runs with single-threaded
BLAS (as the CLI and the nodes do) and :func:`wiros.bearing.heap.retain_freed_memory` (which they should call too).
Scenes: A = seed 2 with a 4-antenna RT-AC86U beacon (4 transmit streams), B = seed 7 with a single-antenna beacon;
both are tests/test_bearing_kit.calibration_scene (12 m room, reflection -0.3, robot within 4 m, random drive).
std(err/σ) is over all frames; "|θ|<75°" excludes the ULA's end-fire, where σ is (rightly) huge because of the
grating-lobe ambiguity.
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import numpy as np  # noqa: E402

from test_bearing_kit import calibration_scene, robot_frames  # noqa: E402
from wiros.arrays import rtac86u_ula  # noqa: E402
from wiros.bearing import (ALGORITHMS, BearingEstimator, BearingPipeline, CalibrationStore,  # noqa: E402
                           calibrate_wireless, make_estimator, preprocess)
from wiros.bearing.blas import limit_blas_threads  # noqa: E402
from wiros.bearing.heap import retain_freed_memory  # noqa: E402
from wiros.bearing.pipeline import DEFAULT_ALGORITHM  # noqa: E402
from wiros.convention import fold_to_front, wrap_angle  # noqa: E402

ORIGINAL_MS = {"fft": 1.6, "aoa_only": 0.1, "full_svd": 23.2, "rx_svd": 5.3, "music": 196.0, "spotfi": 187.0}
TARGET_MS = {"fft": 1.0, "full_svd": 3.0, "music": 10.0, "spotfi": 20.0}
BATCH_TARGET_MS = {"fft": 0.1, "full_svd": 0.1, "aoa_only": 0.05}          # issue #16 item 1, batched, scene A
SECTION = "## Bearing estimators (bench/bench_bearing.py)"
BATCH_SECTION = "## Batched bearing estimation (#16 item 1)"


def scene_frames(seed: int, tx_array: str, n: int):
    """(prepared frames, true AoA, the decoded frames, their calibration store) of a calibration scene."""
    array = rtac86u_ula()
    sim = calibration_scene(seed=seed, tx_array=tx_array)
    cal_frames, cal_truth = robot_frames(sim, 0.0, 15.0)
    cal, _ = calibrate_wireless([preprocess(f) for f in cal_frames], cal_truth, array, "127.0.0.2")
    frames, truth = robot_frames(sim, 50.0, 120.0)
    frames, truth = frames[:n], truth[:n]
    return [preprocess(f, cal) for f in frames], fold_to_front(truth), frames, CalibrationStore([cal])


def _stats(out, truth) -> dict:
    err = wrap_angle(np.array([e.aoa_rad for e in out]) - truth)
    z = err / np.array([e.sigma_aoa_rad for e in out])
    front = np.abs(truth) < np.deg2rad(75)
    return {"med": float(np.rad2deg(np.median(np.abs(err)))),
            "p90": float(np.rad2deg(np.percentile(np.abs(err), 90))), "z": float(np.std(z)),
            "z_front": float(np.std(z[front]))}


def measure(name: str, prepared, truth) -> tuple[dict, dict]:
    """(per-frame, batched) CPU time and accuracy of one estimator; the passes alternate."""
    est = make_estimator(name, rtac86u_ula())
    windows = [[p] for p in prepared]
    est.estimate(prepared[0])
    est.estimate_batch(windows[:2])
    per_frame, batched, single = [], [], []
    for _ in range(5):
        t0 = time.process_time()
        out = [est.estimate(p, with_profile=False) for p in prepared]
        per_frame.append((time.process_time() - t0) / len(prepared) * 1e3)
        t0 = time.process_time()
        out_b = est.estimate_batch(windows)
        batched.append((time.process_time() - t0) / len(prepared) * 1e3)
    for _ in range(3):
        t0 = time.process_time()
        for w in windows:
            est.estimate_batch([w])
        single.append((time.process_time() - t0) / len(prepared) * 1e3)
    d_aoa = max(abs(float(wrap_angle(a.aoa_rad - b.aoa_rad))) for a, b in zip(out, out_b))
    d_sigma = max(abs(b.sigma_aoa_rad / a.sigma_aoa_rad - 1.0) for a, b in zip(out, out_b))
    a = {"ms": float(np.median(per_frame)), "ms_min": float(np.min(per_frame)), **_stats(out, truth)}
    b = {"ms": float(np.median(batched)), "ms_min": float(np.min(batched)), "ms_single": float(np.median(single)),
         "d_aoa_deg": np.rad2deg(d_aoa),
         "d_sigma": d_sigma, **_stats(out_b, truth)}
    return a, b


def measure_pipeline(name: str, frames, store) -> dict:
    """CPU ms per frame of the whole pipeline, window 1: ``process`` per frame, ``process_batch`` on all frames (the
    passes alternate) and ``process_batch`` of one frame at a time."""
    def run(batched: bool, one: bool = False) -> float:
        pipe = BearingPipeline(rtac86u_ula(), name, store, window=1)
        t0 = time.process_time()
        if not batched:
            for f in frames:
                pipe.process(f)
        elif one:
            for f in frames:
                pipe.process_batch([f])
        else:
            pipe.process_batch(frames)
        return (time.process_time() - t0) / len(frames) * 1e3
    run(True)
    per_frame, batched = [], []
    for _ in range(5):
        per_frame.append(run(False))
        batched.append(run(True))
    single = [run(True, one=True) for _ in range(3)]
    return {"ms": float(np.median(per_frame)), "ms_min": float(np.min(per_frame)), "ms_batch": float(np.median(batched)),
            "ms_batch_min": float(np.min(batched)), "ms_one": float(np.median(single))}


def reference_ms() -> float:
    """CPU ms of a fixed numpy workload (GEMMs and element-wise passes, fastest of 5): how fast the shared machine
    was, to compare runs."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((256, 256)), rng.standard_normal(200_000)
    c, t = np.empty_like(a), np.empty_like(b)           # no allocations: the machine's speed, not malloc's
    times = []
    for _ in range(5):
        t0 = time.process_time()
        for _ in range(20):
            np.matmul(a, a, out=c)
            np.multiply(b, b, out=t)
            t += 1.0
            np.sqrt(t, out=t)
        times.append(time.process_time() - t0)
    return min(times) * 1e3


def _ms(m: dict, key: str = "ms") -> str:
    """``median (fastest)`` of the passes of a measurement."""
    return f"{m[key]:.3f} ({m[key + '_min']:.3f})"


def _row(name: str, a: dict, b: dict, original="–", target="–") -> str:
    return (f"| {name} | {a['ms']:.2f} | {original} | {target} | {a['med']:.3f} / {b['med']:.3f} | "
            f"{a['p90']:.3f} / {b['p90']:.3f} | {a['z']:.2f} / {b['z']:.2f} | {a['z_front']:.2f} / {b['z_front']:.2f} |")


def _replace_section(path: Path, section: str, text: str, before: str | None = None) -> None:
    """Replace ``section`` of RESULTS.md with ``text`` (a new section goes before ``before`` or at the end)."""
    old = path.read_text()
    pattern = re.compile(re.escape(section) + r".*?(?=\n## |\Z)", re.S)
    if pattern.search(old):
        new = pattern.sub(lambda _: text.rstrip("\n") + "\n", old, count=1)
    elif before and before in old:
        new = old.replace(before, text.rstrip("\n") + "\n\n" + before, 1)
    else:
        new = old.rstrip("\n") + "\n\n" + text
    path.write_text(new)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--sections", default="estimators,batch",
                    help="RESULTS.md sections to replace: estimators, batch (comma-separated)")
    args = ap.parse_args()
    limit_blas_threads(1)
    retain_freed_memory()
    load_before = os.getloadavg()[0]
    ref_before = reference_ms()
    scenes = {"A": scene_frames(2, "rtac86u_ula", args.frames), "B": scene_frames(7, "single", args.frames)}
    command = "`OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 .venv/bin/python bench/bench_bearing.py`"
    lines = [SECTION, "",
             f"80 MHz 4x4, robot RT-AC86U ULA, calibrated (wireless, first 15 s), {args.frames} held-out frames per "
             "scene, window 1, grid 181 θ x 100 range, CPU time per packet (time.process_time, median of 5 passes, "
             "single-threaded BLAS). Scene A: 4-antenna beacon (4 streams), scene B: single-antenna beacon; both with "
             "wall reflections (tests/test_bearing_kit.calibration_scene, seeds 2 and 7). Rows \"NAME, batched\": "
             "the same frames through `estimate_batch` at once (`BearingPipeline.process_batch`, `wiros bearings`).",
             f"Command: {command}",
             f"Default estimator (BearingPipeline, `wiros bearings`, bearing_node): **{DEFAULT_ALGORITHM}**.", "",
             "| algorithm | ms/packet A | original WiROS ms | target ms | median err A / B (deg) | p90 err A / B (deg) "
             "| std(err/σ) A / B | std(err/σ), abs(θ)<75°, A / B |",
             "|---|---|---|---|---|---|---|---|"]
    batch_rows, pipeline_rows = [], []
    for name in ALGORITHMS:
        a, a_b = measure(name, *scenes["A"][:2])
        b, b_b = measure(name, *scenes["B"][:2])
        lines.append(_row(name, a, b, ORIGINAL_MS.get(name, "–"), TARGET_MS.get(name, "–")))
        print(lines[-1], flush=True)
        lines.append(_row(f"{name}, batched", a_b, b_b, "–", BATCH_TARGET_MS.get(name, "–")))
        print(lines[-1], flush=True)
        vectorised = type(make_estimator(name, rtac86u_ula())).estimate_windows is not \
            BearingEstimator.estimate_windows
        batch_rows.append(
            f"| {name} | {'yes' if vectorised else 'no (loop)'} | {_ms(a)} | {_ms(a_b)} | "
            f"{a['ms'] / a_b['ms']:.1f}x | {_ms(b)} | {_ms(b_b)} | {b['ms'] / b_b['ms']:.1f}x | "
            f"{BATCH_TARGET_MS.get(name, '–')} | {a_b['ms_single']:.2f} / {b_b['ms_single']:.2f} | "
            f"{max(a_b['d_aoa_deg'], b_b['d_aoa_deg']):.1e} | {max(a_b['d_sigma'], b_b['d_sigma']):.1e} |")
        if vectorised:
            pa, pb = measure_pipeline(name, *scenes["A"][2:]), measure_pipeline(name, *scenes["B"][2:])
            pipeline_rows.append(
                f"| {name} | {_ms(pa)} | {_ms(pa, 'ms_batch')} | {pa['ms'] / pa['ms_batch']:.1f}x | {_ms(pb)} | "
                f"{_ms(pb, 'ms_batch')} | {pb['ms'] / pb['ms_batch']:.1f}x | {pa['ms_one']:.2f} / {pb['ms_one']:.2f} |")
            print(pipeline_rows[-1], flush=True)
    lines += ["", "σ model (wiros/bearing/algorithms/sigma.py `calibrated_sigma`): σ² = CRB(SNR, streams x frames, all "
              "subcarriers) + (κ·w)²·ε + floor² + Δθ²·P(competing peak wins); SNR from second differences across "
              "subcarriers (multipath-free), w = peak width from the log-power curvature, ε = energy the chosen path "
              "leaves unexplained beyond noise; κ/floor fitted per estimator on scenes A, B and a third (seed 11, "
              "4-antenna beacon), so the std(err/σ) above is in-sample. Out of sample: in clean line of sight σ equals the "
              "CRB and std(err/σ) = 1.0–1.2 (tests/test_bearing_crb.py). MUSIC's 8.5 in scene A comes from 2 "
              "end-fire frames with a confident wrong peak; MUSIC/SpotFi are not recommended.", ""]
    text = "\n".join(lines) + "\n"
    batch = [BATCH_SECTION, "",
             f"`BearingPipeline.process_batch` / `BearingEstimator.estimate_batch` against the per-frame path on the "
             f"same frames in the same run (80 MHz 4x4, scenes A and B of the section above, {args.frames} frames "
             "each, window 1, CPU ms per frame, median of 5 alternating passes and in brackets the fastest of them: "
             "on the shared cores other work only ever adds time, so the fastest pass is the least disturbed one; "
             "single-threaded BLAS). \"batch of 1\": "
             "`estimate_batch` called with one frame at a time (live latency; the issue's bound is 2 ms). ΔAoA / Δσ: "
             "the largest difference between the two paths over both scenes (the issue's bound: 0.01° and 1%; "
             "tests/test_bearing_batch.py checks them, and equal drops, over three scenes, two array geometries and "
             "windows 1 and 5).",
             f"Command: {command} (writes this section and the one above; `--sections batch` only this one). "
             f"Machine load (1-min load average, {os.cpu_count()} cores) at the start / end of the run: "
             f"{load_before:.1f} / {os.getloadavg()[0]:.1f}; a fixed reference workload (`reference_ms`) took "
             f"{ref_before:.1f} / {reference_ms():.1f} ms; compare the per-frame columns with the section above to "
             "see how much slower the shared machine was than when that was measured.", "",
             "| algorithm | vectorised | per-frame A | batched A | ratio A | per-frame B | batched B | ratio B | "
             "target batched | batch of 1, A / B | max ΔAoA (deg) | max Δσ/σ |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|", *batch_rows, "",
             "Whole pipeline from decoded frames (`BearingPipeline.process` per frame against `process_batch` on all "
             f"{args.frames} frames of a scene; gating, preprocessing, calibration, windows, estimate, sigma floor, "
             "Bearing objects; window 1; CPU ms per frame, median (fastest) of 5 alternating passes). "
             "\"process_batch of 1\": "
             "one frame per call (a node with one queued frame).", "",
             "| algorithm | process A | process_batch A | ratio A | process B | process_batch B | ratio B | "
             "process_batch of 1, A / B |",
             "|---|---|---|---|---|---|---|---|", *pipeline_rows, "",
             "How. Preprocessing (wiros/bearing/preprocess_batch.py): frames that share bandwidth, CSI shape and "
             "validity mask are stacked; the finite/zero checks are one sum of squares per chain (frames it does not "
             "settle, and every bad frame, take the per-frame path, which raises their exact errors); rotation only "
             "touches the subcarriers whose factor is not 1; the STO lag is one lag-1 product over the band minus the "
             "pairs across gaps; the ramp is 32 complex exponentials per frame (exp(jα(k0+16q))·exp(jαr)); ramp and "
             "calibration are one multiplication per frame, which also gives each frame its own array. Estimation "
             "(wiros/bearing/algorithms/batch.py, batch_plans.py, sigma_batch.py): windows with the same receive chains, channel and "
             "CSI shapes are estimated together, in chunks of ~6 MB of CSI (about 100 frames). The delay matched filter uses the "
             "subcarriers' symmetry about DC (two real GEMMs on half the subcarriers) with the frames on the output's "
             "row axis; for the float32 screening scan each real delay kernel is a rank-23 product (its numerical "
             "rank at 80 MHz over 80 m, singular values below 1e-7 of the largest dropped). The angle scan is the Hermitian form a(θ)ᴴQa(θ) over "
             "the array's distinct antenna offsets (7 coefficients for the 4-antenna ULA, summed over views after "
             "one reordering of the antennas along the array), evaluated in blocks of 2048 cells so that its output "
             "stays in cache. The range bin of the direct path is chosen on the float32 screen; any choice closer "
             "than 1e-4 of the peak to going otherwise is redone in float64, and everything after the choice (θ cut, "
             "refinement, sigma, once per group) is float64, so the results equal the per-frame path to ~1e-9°. The "
             "SNR is three long dot products per frame (power, lag-1, lag-2 over the band) minus the centres next "
             "to gaps; aoa_only stacks the CSI with the receive chains innermost so its covariance is a 8x8 Gram per "
             "frame. The bench keeps freed heap memory for reuse (wiros/bearing/heap.py `retain_freed_memory`; a "
             "process that runs the batched path should call it at start-up, as it calls limit_blas_threads): "
             "without it every chunk's temporaries were fresh pages, 17-30 page faults per frame at ~4 µs each on "
             "this VM (measured with getrusage), a third of `process_batch`.",
             "Noise: the two cores are shared (and process_time on them varies up to 2x with what runs beside it); "
             "the rows above are one run, see the load figures.", ""]
    batch_text = "\n".join(batch) + "\n"
    print(text)
    print(batch_text)
    if args.no_write:
        return
    path = Path(__file__).with_name("RESULTS.md")
    sections = {x.strip() for x in args.sections.split(",")}
    if "estimators" in sections:
        _replace_section(path, SECTION, text)
    if "batch" in sections:
        _replace_section(path, BATCH_SECTION, batch_text, before="## kidnapped:")


if __name__ == "__main__":
    main()
