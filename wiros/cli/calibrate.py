"""``wiros calibrate CAPTURE --poses POSES.csv --tx X Y --array ARRAY.yaml [--mac MAC] --out CAL``.

On-robot wireless calibration (see :mod:`wiros.bearing.calibration`). Writes one calibration per (rx_id, chan, bw)
found in the capture (``--out`` is a file when there is one key, else a directory) and a PNG of the bearing error
before/after next to it.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("calibrate", help="on-robot wireless calibration from a beacon at a known position")
    p.add_argument("capture")
    p.add_argument("--poses", required=True, help="CSV t,x,y,yaw (map frame, yaw in rad) of the robot")
    p.add_argument("--tx", nargs=2, type=float, required=True, metavar=("X", "Y"), help="beacon map position (m)")
    p.add_argument("--array", required=True)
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
    ax.set_xlabel("t [s]"), ax.set_ylabel("AoA error [deg]"), ax.legend(), ax.grid(True)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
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
    frames = [f for f in tqdm(iter_frames(args.capture), desc="reading", unit="frame", disable=None)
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
                prepared.append(preprocess(f))
            except BearingError:
                continue
            truth.append(a), times.append(f.t)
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
