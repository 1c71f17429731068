"""``wiros calibrate``: write receive-chain calibrations (``.wcal.npz``, see :mod:`wiros.bearing.calibration`).

Modes:

- ``wiros calibrate CAPTURE --poses POSES.csv --tx X Y --array ARRAY [--mac MAC] --out CAL``: on-robot wireless
  calibration. Writes one calibration per (rx_id, chan, bw) found in the capture (``--out`` is a file when there is
  one key, else a directory) and a PNG of the bearing error before/after next to it;
- ``--import-phase "0:0,1:2.83,3:2.78" [--import-delay-ns "1:0.3"] --rx-id ID --chan C --bw B --array ARRAY``:
  per-chain offsets measured elsewhere (:mod:`wiros.bearing.calibration_import`);
- ``--import-wiros-comp FILE.npy --rx-id ID --chan C --bw B --array ARRAY``: an original WiROS compensation file;
- ``--splitter [K=]CAPTURE ...``: pairwise splitter captures (chain 0 + chain K each; K found from the data when
  not given), or one capture with every chain split.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="receive-chain calibration: wireless (beacon at a known position), "
                                         "splitter captures, or imported offsets / WiROS compensation files")
    p.add_argument("capture", nargs="?", help="capture of the beacon (wireless mode)")
    p.add_argument("--poses", help="CSV t,x,y,yaw (map frame, yaw in rad) of the robot (wireless mode)")
    p.add_argument("--tx", nargs=2, type=float, metavar=("X", "Y"), help="beacon map position (m) (wireless mode)")
    p.add_argument("--array", required=True)
    p.add_argument("--import-phase", metavar="CHAIN:RAD,...",
                   help="per-chain phase offsets to remove (csi[chain] *= exp(-1j*phase)), e.g. 0:0,1:2.83,3:2.78")
    p.add_argument("--import-delay-ns", metavar="CHAIN:NS,...",
                   help="with --import-phase: per-chain cable delays (ns) to remove")
    p.add_argument("--import-wiros-comp", metavar="FILE.npy", help="an original WiROS static compensation file")
    p.add_argument("--splitter", nargs="+", metavar="[K=]CAPTURE",
                   help="splitter captures: pairwise (chain 0 + chain K, one capture per K) or one with all chains")
    p.add_argument("--rx-id", default=None, help="receiver id the calibration is for (required for imports; "
                                                 "default: from the capture)")
    p.add_argument("--chan", type=int, default=None, help="centre channel (imports)")
    p.add_argument("--bw", type=int, default=None, help="bandwidth in MHz (imports)")
    p.add_argument("--mac", default=None, help="beacon MAC (default: the most frequent transmitter)")
    p.add_argument("--mount-yaw-deg", type=float, default=0.0, help="array yaw relative to the robot")
    p.add_argument("--mount-xy", nargs=2, type=float, default=(0.0, 0.0), metavar=("X", "Y"))
    p.add_argument("--method", default="closed_form", choices=("closed_form", "lm"))
    p.add_argument("--model", default="linear", choices=("linear", "per_subcarrier"))
    p.add_argument("--rssi-threshold", type=float, default=-65.0)
    p.add_argument("--start-s", type=float, default=None, help="use frames from this capture time on (s)")
    p.add_argument("--end-s", type=float, default=None, help="use frames up to this capture time (s); e.g. calibrate "
                                                               "on the first part of a drive, evaluate on the rest")
    p.add_argument("--out", required=True)
    p.set_defaults(func=run)


def _plot(path: Path, t, before_deg, after_deg) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, before_deg, ".", ms=2, label="uncalibrated")
    ax.plot(t, after_deg, ".", ms=2, label="calibrated")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("AoA error [deg]")
    ax.legend()
    ax.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _check_out(out: Path) -> Path:
    """``--out``: a directory (save_calibration names the file) or a ``.wcal.npz`` file."""
    from wiros.bearing.calibration import FILE_SUFFIX

    if not out.is_dir() and not out.name.endswith(FILE_SUFFIX):
        from wiros.errors import ParameterError

        raise ParameterError(f"--out {out}: a calibration file name ends in {FILE_SUFFIX} (or give a directory)")
    return out


def _run_import(args: argparse.Namespace) -> int:
    from wiros.arrays import load_array
    from wiros.bearing.calibration import save_calibration
    from wiros.bearing.calibration_import import (calibration_from_offsets, calibration_from_wiros_comp,
                                                  parse_chain_values)
    from wiros.errors import ParameterError

    missing = [f"--{n.replace('_', '-')}" for n in ("rx_id", "chan", "bw") if getattr(args, n) is None]
    if missing:
        raise ParameterError(f"an imported calibration needs {', '.join(missing)}")
    array = load_array(args.array)
    if args.import_wiros_comp:
        cal = calibration_from_wiros_comp(args.import_wiros_comp, args.rx_id, args.chan, args.bw, array)
    else:
        phases = parse_chain_values(args.import_phase, "phase")
        delays = parse_chain_values(args.import_delay_ns, "delay") if args.import_delay_ns else {}
        cal = calibration_from_offsets(args.rx_id, args.chan, args.bw, array, phases,
                                       {c: v * 1e-9 for c, v in delays.items()}, source="--import-phase")
    path = save_calibration(cal, _check_out(Path(args.out)))
    print(f"{cal.key}: imported ({cal.method}) -> {path}")
    return 0


def _run_splitter(args: argparse.Namespace) -> int:
    import numpy as np

    from wiros.arrays import load_array
    from wiros.bearing import preprocess
    from wiros.bearing.calibration import calibrate_splitter, save_calibration
    from wiros.bearing.calibration_import import calibration_from_offsets, splitter_offsets_from_pairs
    from wiros.bearing.errors import BearingError
    from wiros.csi.capture import iter_frames
    from wiros.errors import WirosError

    array = load_array(args.array)
    allowed = array.usable_chains(max(4, array.n_chain_slots))
    captures, keys = [], set()
    for spec in args.splitter:
        chain_s, sep, path = spec.partition("=")
        chain = int(chain_s) if sep and chain_s.isdigit() else None
        path = path if chain is not None else spec
        prepared = []
        for f in iter_frames(path, rx_id=args.rx_id):
            try:
                prepared.append(preprocess(f, rx_allowed=allowed))
            except BearingError:
                continue
            keys.add((f.rx_id, f.chan, f.bw_mhz))
        captures.append((path, prepared, chain))
    if len(keys) != 1:
        raise WirosError(f"splitter captures must share one (rx_id, chan, bw), found {sorted(keys) or 'none'}; "
                         f"use --rx-id to name the receiver")
    (key,) = keys
    if len(captures) == 1 and captures[0][2] is None and captures[0][1] \
            and captures[0][1][0].rx_chains.size == array.n_antennas:
        cal, report = calibrate_splitter(captures[0][1], array, key[0])
        print(f"{key}: all-chain splitter, {report.n_frames} frames, chain phases "
              f"{np.round(report.chain_phase_rad, 4).tolist()} rad")
    else:
        pairs = splitter_offsets_from_pairs(captures)
        for (name, _, _), o in zip(captures, pairs):
            print(f"{name}: chain {o.chain}: {o.phase_rad:.5f} rad, delay {o.delay_s * 1e9:.3f} ns "
                  f"(|h{o.chain}|/|h0| {o.magnitude_ratio:.2f}, coherence {o.coherence:.3f}, {o.n_frames} frames)")
        phases = {0: 0.0, **{o.chain: o.phase_rad for o in pairs}}
        delays = {o.chain: o.delay_s for o in pairs}
        cal = calibration_from_offsets(key[0], key[1], key[2], array, phases, delays, source="splitter pairs")
        cal.method = "splitter/pairs"
    path = save_calibration(cal, _check_out(Path(args.out)))
    print(f"{cal.key}: -> {path}")
    return 0


def run(args: argparse.Namespace) -> int:
    from wiros.errors import ParameterError

    modes = [m for m in ("import_phase", "import_wiros_comp", "splitter") if getattr(args, m)]
    if len(modes) > 1:
        raise ParameterError(f"choose one of --import-phase, --import-wiros-comp, --splitter (got {len(modes)})")
    if args.import_delay_ns and not args.import_phase:
        raise ParameterError("--import-delay-ns goes with --import-phase")
    if modes and modes[0].startswith("import"):
        return _run_import(args)
    if modes:
        return _run_splitter(args)
    if not (args.capture and args.poses and args.tx):
        raise ParameterError("wireless calibration needs CAPTURE, --poses and --tx (or use --import-phase, "
                             "--import-wiros-comp or --splitter)")
    return _run_wireless(args)


def _run_wireless(args: argparse.Namespace) -> int:
    from collections import Counter

    import numpy as np
    from tqdm import tqdm

    from wiros.arrays import load_array
    from wiros.bearing import make_estimator, preprocess, save_calibration
    from wiros.bearing.calibration import calibrate_wireless, expected_aoa, read_poses_csv
    from wiros.bearing.errors import BearingError
    from wiros.convention import fold_to_front, wrap_angle
    from wiros.csi.capture import iter_frames
    from wiros.errors import WirosError

    from wiros.bearing.blas import limit_blas_threads

    limit_blas_threads(1)                       # small matrices: BLAS threads only contend (see wiros.bearing.blas)
    array = load_array(args.array)
    poses = read_poses_csv(args.poses)
    lo = -np.inf if args.start_s is None else args.start_s
    hi = np.inf if args.end_s is None else args.end_s
    frames = [f for f in tqdm(iter_frames(args.capture, rx_id=args.rx_id), desc="reading", unit="frame", disable=None)
              if (f.rssi_dbm is None or f.rssi_dbm >= args.rssi_threshold) and lo <= f.t <= hi]
    mac = (args.mac or (Counter(f.txmac for f in frames).most_common(1) or [("", 0)])[0][0]).lower()
    groups: dict = {}
    for f in frames:
        if f.txmac.lower() == mac:
            groups.setdefault((f.rx_id, f.chan, f.bw_mhz), []).append(f)
    if not groups:
        raise WirosError(f"{args.capture}: no frames from transmitter {mac or '(none)'}")
    out = Path(args.out)
    if len(groups) > 1:
        out.mkdir(parents=True, exist_ok=True)
    est = make_estimator("fft", array)
    for key, group in groups.items():
        aoa, inside = expected_aoa(poses, np.array([f.t for f in group]), args.tx,
                                   np.deg2rad(args.mount_yaw_deg), args.mount_xy)
        prepared, truth, times = [], [], []
        for f, a, ok in tqdm(list(zip(group, aoa, inside)), desc=f"preprocess {key}", disable=None):
            if not ok:
                continue
            try:
                prepared.append(preprocess(f, rx_allowed=array.usable_chains(max(4, array.n_chain_slots))))
            except BearingError:
                continue
            truth.append(a)
            times.append(f.t)
        cal, report = calibrate_wireless(prepared, np.array(truth), array, key[0], args.method, args.model)
        path = save_calibration(cal, out)
        before = [np.rad2deg(wrap_angle(est.estimate(p).aoa_rad - fold_to_front(a))) for p, a in zip(prepared, truth)]
        for p in prepared:
            p.csi = p.csi * cal.correction[:, p.rx_chains][:, :, None]
        after = [np.rad2deg(wrap_angle(est.estimate(p).aoa_rad - fold_to_front(a))) for p, a in zip(prepared, truth)]
        png = path.with_name(path.name.replace(".wcal.npz", "") + "_error.png")
        _plot(png, np.array(times) - times[0], before, after)
        print(f"{key}: {report.n_frames} frames, loss {report.loss_closed_form:.2e}, median |AoA error| "
              f"{np.median(np.abs(before)):.1f} deg -> {np.median(np.abs(after)):.2f} deg; {path}, {png}")
    return 0
