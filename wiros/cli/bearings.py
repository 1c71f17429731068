"""``wiros bearings CAPTURE --array ARRAY.yaml [--calibration CAL ...] [--algo NAME] --out BEARINGS.csv``."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from wiros.csi.frames import Frame

BATCH_FRAMES = 256      # frames per BearingPipeline.process_batch call (bounded memory, vectorised estimation)


def register(sub) -> None:
    p = sub.add_parser("bearings", help="estimate bearings from a capture (.pcap/.mcap/.db3/.bag) to a CSV")
    p.add_argument("capture")
    p.add_argument("--array", required=True, help="array YAML or preset name (the receiver's array frame)")
    p.add_argument("--calibration", action="append", default=[], help="calibration file or directory (repeatable)")
    p.add_argument("--algo", default="full_svd",
                   help="estimator (fft, aoa_only, full_svd, rx_svd, music, spotfi, aod); default full_svd, the best "
                        "measured (bench/RESULTS.md)")
    p.add_argument("--rssi-threshold", type=float, default=-65.0, help="drop frames below this RSSI (dBm)")
    p.add_argument("--window", type=int, default=1, help="frames per transmitter window (static receivers: 10+)")
    p.add_argument("--tx-array", default=None, help="transmitter array (enables AoD for MIMO transmitters)")
    p.add_argument("--mac", action="append", default=[], help="only these transmitter MACs")
    p.add_argument("--start-s", type=float, default=None, help="only frames from this capture time on (s)")
    p.add_argument("--end-s", type=float, default=None, help="only frames up to this capture time (s)")
    p.add_argument("--sigma-floor-deg", type=float, default=None,
                   help="multipath sigma floor added in quadrature (default: per bandwidth, 13 deg at 20 MHz from "
                        "real rooms; see wiros.bearing.pipeline.MULTIPATH_FLOOR_DEG)")
    p.add_argument("--rx-id", default=None,
                   help="receiver id of every frame (default: from the capture: nexmon datagrams all come from "
                        "10.10.10.10, so name the router when merging several routers' captures)")
    p.add_argument("--out", required=True)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import sys

    from tqdm import tqdm

    from wiros.arrays import load_array
    from wiros.bearing import Bearing, BearingPipeline, CalibrationStore, write_bearings_csv
    from wiros.csi.capture import iter_frames
    from wiros.errors import WirosError

    from wiros.bearing.blas import limit_blas_threads
    from wiros.bearing.heap import retain_freed_memory

    limit_blas_threads(1)                       # small matrices: BLAS threads only contend (see wiros.bearing.blas)
    retain_freed_memory()                       # batch temporaries reuse the heap (see wiros.bearing.heap)
    array = load_array(args.array)
    store = CalibrationStore.from_paths(args.calibration) if args.calibration else None
    pipe = BearingPipeline(array, args.algo, store, rssi_threshold_dbm=args.rssi_threshold, window=args.window,
                           tx_array=load_array(args.tx_array) if args.tx_array else None,
                           sigma_floor_deg=args.sigma_floor_deg)
    macs = {m.lower() for m in args.mac}
    bearings: list[Bearing] = []
    n_read = 0
    pending: list[Frame] = []                   # frames estimated together (BearingPipeline.process_batch)

    def flush() -> None:
        bearings.extend(b for b in pipe.process_batch(pending) if isinstance(b, Bearing))
        pending.clear()

    for frame in tqdm(iter_frames(args.capture, rx_id=args.rx_id), desc="bearings", unit="frame", disable=None):
        n_read += 1
        if macs and frame.txmac.lower() not in macs:
            continue
        if (args.start_s is not None and frame.t < args.start_s) or (args.end_s is not None and frame.t > args.end_s):
            continue
        pending.append(frame)
        if len(pending) >= BATCH_FRAMES:
            flush()
    flush()
    for line in pipe.warnings:
        print(f"warning: {args.capture}: {line}", file=sys.stderr)
    if store is not None and bearings and not any(b.calibrated for b in bearings):
        raise WirosError(f"{', '.join(args.calibration)}: calibration for {store.keys()} fits none of the capture's "
                         f"(rx_id, chan, bw) {sorted(pipe.missing_calibrations)} (use --rx-id to name the receiver); "
                         f"nothing written to {args.out}")
    if not bearings:
        why = (f"drops: {dict(pipe.drops)}" if pipe.n_in else
               "no frame passed --mac/--start-s/--end-s" if n_read else "the capture holds no CSI frames")
        raise WirosError(f"{args.capture}: no bearings from {n_read} frames ({why}); nothing written to {args.out}")
    n = write_bearings_csv(args.out, bearings)
    print(f"{n} bearings from {pipe.n_in} frames -> {args.out}; drops: {dict(pipe.drops) or 'none'}")
    if store is None:
        print("warning: no calibration given (--calibration): bearings are uncalibrated", file=sys.stderr)
    elif pipe.missing_calibrations:
        print(f"warning: no calibration for {sorted(pipe.missing_calibrations)} (uncalibrated)", file=sys.stderr)
    return 0
