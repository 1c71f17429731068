"""``wiros decode``: nexmon capture -> .npz of datagrams or assembled frames."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from wiros.csi.chips import CHIPS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("decode", help="decode a nexmon pcap into an .npz (frames or per datagram)",
                       description="Decode a nexmon CSI capture. Frame mode (default) writes csi (N, nfft, 4, 4) "
                       "fftshifted with per-frame metadata; --per-datagram writes csi (M, nfft) in firmware order "
                       "(index 0 = DC) with core, nss, seq, mac, rssi, chanspec, chan, bw, chip, t.")
    p.add_argument("capture", type=Path, help="pcap or pcapng file")
    p.add_argument("--out", type=Path, required=True, help="output .npz")
    p.add_argument("--per-datagram", action="store_true", help="one row per datagram instead of per frame")
    p.add_argument("--autoscale", action="store_true",
                   help="nexmon MATLAB reference scaling (per-packet normalisation; for comparisons only)")
    p.add_argument("--chip", choices=CHIPS, help="override the chip id in the header")
    p.add_argument("--timeout", type=float, default=0.05, help="frame assembly timeout, s (default 0.05)")
    p.add_argument("--rx-id", default=None, help="receiver id of every frame (default: the datagram source, "
                                                 "which nexmon fixes at 10.10.10.10 on every router)")
    p.set_defaults(func=run)


def _progress(total: int, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="frame", disable=total < 2000, leave=False)


def run(args: argparse.Namespace) -> int:
    args.out.parent.mkdir(parents=True, exist_ok=True)
    if args.per_datagram:
        return _run_per_datagram(args)
    return _run_frames(args)


def _run_per_datagram(args: argparse.Namespace) -> int:
    """Validate every header first, then stream the CSI: each chunk is decoded and written while in the cache
    (bench/RESULTS.md "Decoder throughput"). Imports only numpy, the decoder, the pcap reader and the writer."""
    if "numpy" not in sys.modules:  # a fresh process: no linear algebra here, so no idle BLAS worker (~50 ms CPU)
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    import numpy as np

    from wiros.csi.errors import CaptureError
    from wiros.csi.nexmon_batch import validate_batch
    from wiros.csi.pcap import read_udp
    from wiros.npz import StreamedArray, save_npz

    records = read_udp(args.capture, mapped=True)  # read once, by this process only
    batches, drops = validate_batch(records, chip=args.chip, autoscale=args.autoscale)
    if len(batches) > 1:
        raise CaptureError(args.capture, f"mixed bandwidths (nfft {sorted(batches)}); decode them separately")
    if not batches:
        raise CaptureError(args.capture, f"no decodable nexmon datagrams (drops: {dict(drops) or 'none'})")
    (b,) = batches.values()
    src = b.src.astype(str) if args.rx_id is None else np.full(len(b), args.rx_id)
    csi = StreamedArray((len(b), b.nfft), np.dtype(np.complex128), b.iter_csi())
    save_npz(args.out, {"csi": csi, "core": b.core, "nss": b.nss, "seq": b.seq, "mac": b.mac.astype(str),
                        "rssi": b.rssi_dbm, "chanspec": b.chanspec, "chan": b.chan, "bw": b.bw_mhz,
                        "chip": b.chip.astype(str), "t": b.t, "src": src})
    print(f"{args.capture}: {len(b)} datagrams -> {args.out}; dropped {sum(drops.values())} {dict(drops)}")
    return 0


def _run_frames(args: argparse.Namespace) -> int:
    import numpy as np

    from wiros.csi.capture import CaptureStats, iter_pcap_frames
    from wiros.csi.errors import CaptureError
    from wiros.csi.pcap import read_udp

    stats = CaptureStats()
    frames = []
    n_records = len(read_udp(args.capture))
    with _progress(n_records, "decode") as bar:
        for frame in iter_pcap_frames(args.capture, chip=args.chip, autoscale=args.autoscale,
                                      timeout_s=args.timeout, rx_id=args.rx_id, stats=stats):
            frames.append(frame)
            bar.update(frame.n_datagrams)
    if not frames:
        raise CaptureError(args.capture, f"no frames (drops: {dict(stats.drops) or 'none'})")
    nffts = {f.n_sub for f in frames}
    if len(nffts) > 1:
        raise CaptureError(args.capture, f"mixed bandwidths (nfft {sorted(nffts)}); frame mode needs one")
    rssi = np.array([np.nan if f.rssi_dbm is None else f.rssi_dbm for f in frames], dtype=float)
    np.savez(args.out, csi=np.stack([f.csi for f in frames]), valid=np.stack([f.valid for f in frames]),
             mac=np.array([f.txmac for f in frames]), seq=np.array([f.seq for f in frames]),
             chan=np.array([f.chan for f in frames]), bw=np.array([f.bw_mhz for f in frames]), rssi=rssi,
             chanspec=np.array([f.chanspec for f in frames]), chip=np.array([f.chip for f in frames]),
             t=np.array([f.t for f in frames]), rx_id=np.array([f.rx_id for f in frames]),
             k=np.arange(-frames[0].n_sub // 2, frames[0].n_sub // 2))
    print(f"{args.capture}: {stats.datagrams} datagrams -> {len(frames)} frames -> {args.out}; "
          f"dropped {sum(stats.drops.values())} {dict(stats.drops)}")
    return 0
