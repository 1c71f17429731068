"""CSI receive path CPU per frame (issue #16 item 2): ``CsiReceiver.poll`` before and after, in the same run.

    .venv/bin/python bench/bench_receive.py [--before-rev b9e4f4a] [--rounds 5] [--paced-s 3] [--no-paced]

The traffic: 4x4 80 MHz frames of 16 bcm4366c0 datagrams (1042 B each) from one transmitter, over loopback UDP.
"before" is ``wiros/csi/{frames,nexmon_batch,source,receiver}.py`` as of ``--before-rev`` (read with ``git show``
and imported as package ``wiros_csi_before``; nothing in the checkout changes), "after" the working tree. Each
receiver is a ``CsiReceiver(UdpSource(..., expected_chains=4x4))`` as the CSI node builds it; the CPU of its
``poll`` calls (``time.thread_time``: recvmsg, decode, MAC filter, assembly) is divided by the frames they returned.

- ``burst``: what the node with ``bearings: true`` does at 200 frames/s: 20 frames (0.1 s of traffic, one bearing
  batch) are queued on the socket, then one ``poll(0.0)`` drains them. Before and after alternate, ``--rounds``
  rounds of 30 polls each; the median round is reported, and the frames of the two paths are compared (CSI bytes,
  validity, metadata, datagram counts; the stamps differ, each socket has its own kernel receive times).
- ``paced`` (unless ``--no-paced``): a sender subprocess emits 200 frames/s (each frame's 16 datagrams back to
  back) for ``--paced-s`` seconds per path and loop; the receiver runs the node's loops: ``bearings`` (sleep 0.1 s,
  then ``poll(0.0)``) and ``eager`` (``poll(0.1)`` back to back, the node without ``bearings``).

Prints one row per mode: before and after ms per frame and their ratio.
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from wiros.csi import receiver as receiver_after  # noqa: E402
from wiros.csi import source as source_after  # noqa: E402
from wiros.csi.channels import encode_chanspec  # noqa: E402
from wiros.csi.nexmon import encode_datagram_4366c0  # noqa: E402

BEFORE_REV = "b9e4f4a"
BEFORE_PKG = "wiros_csi_before"
MODULES = ("frames", "nexmon_batch", "source", "receiver")
ROUTER = "127.0.0.1"
RATE_HZ = 200.0
FRAMES_PER_BURST = 20               # 0.1 s of traffic at 200 frames/s: one bearing batch of the node
POLLS_PER_ROUND = 30
CHAINS = [(c, s) for c in range(4) for s in range(4)]


def load_before(rev: str) -> tuple[ModuleType, ModuleType]:
    """(source, receiver) modules of ``rev``, importing each other (and frames, nexmon_batch) from ``rev`` too."""
    root = tempfile.mkdtemp(prefix="bench_receive_")
    atexit.register(shutil.rmtree, root, ignore_errors=True)
    pkg = Path(root) / BEFORE_PKG
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name in MODULES:
        text = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:wiros/csi/{name}.py"], check=True,
                              capture_output=True, text=True).stdout
        for other in MODULES:
            text = text.replace(f"from wiros.csi.{other} import", f"from {BEFORE_PKG}.{other} import")
        (pkg / f"{name}.py").write_text(text)
    sys.path.insert(0, str(pkg.parent))
    return importlib.import_module(f"{BEFORE_PKG}.source"), importlib.import_module(f"{BEFORE_PKG}.receiver")


def frame_payloads(n_frames: int, seed: int = 0) -> list[list[bytes]]:
    """``n_frames`` frames of 16 datagrams (4x4, 80 MHz on channel 36), sequence numbers 1, 2, ..."""
    rng = np.random.default_rng(seed)
    chanspec = encode_chanspec(36, 80)
    out = []
    for k in range(n_frames):
        csi = (rng.normal(size=(16, 256)) + 1j * rng.normal(size=(16, 256))) * 1000.0
        out.append([encode_datagram_4366c0(csi[i], mac="02:00:00:00:01:01", seq=((k + 1) << 4) & 0xFFFF,
                                           core=c, nss=s, chanspec=chanspec, rssi_dbm=-45)
                    for i, (c, s) in enumerate(CHAINS)])
    return out


def make_receiver(source_mod: ModuleType, receiver_mod: ModuleType):
    src = source_mod.UdpSource("127.0.0.1", 0, [ROUTER], frame_timeout_s=0.05, expected_chains=CHAINS,
                               rcvbuf_bytes=8 << 20)
    return receiver_mod.CsiReceiver(src)


def frame_key(f) -> tuple:
    """Everything of a frame but its stamp."""
    return (f.txmac, f.seq, f.chan, f.bw_mhz, f.rssi_dbm, f.rx_id, f.chanspec, f.chip, f.fc, f.n_datagrams,
            f.csi.dtype, f.csi.shape, f.csi.tobytes(), f.valid.tobytes())


def burst(receivers: dict, frames: list[list[bytes]], rounds: int) -> tuple[dict[str, float], bool]:
    """Median over rounds of CPU per frame (ms) per path; and whether both paths gave the same frames."""
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind((ROUTER, 0))
    per_round: dict[str, list[float]] = {name: [] for name in receivers}
    keys: dict[str, list[tuple]] = {name: [] for name in receivers}
    try:
        for r in range(rounds):
            for name, rx in receivers.items():
                cpu_s, n = 0.0, 0
                for k in range(POLLS_PER_ROUND):
                    first = (r * POLLS_PER_ROUND + k) * FRAMES_PER_BURST
                    for j in range(FRAMES_PER_BURST):
                        for payload in frames[(first + j) % len(frames)]:
                            tx.sendto(payload, rx.source.address)
                    t0 = time.thread_time()
                    out = rx.poll(0.0)
                    cpu_s += time.thread_time() - t0
                    n += len(out)
                    if r == 0:
                        keys[name] += [frame_key(f) for f in out]
                per_round[name].append(1e3 * cpu_s / max(n, 1))
    finally:
        tx.close()
    same = len({tuple(k) for k in keys.values()}) == 1 and all(keys.values())
    return {name: statistics.median(v) for name, v in per_round.items()}, same


def paced(rx, duration_s: float, loop: str) -> float:
    """CPU per frame (ms) of ``rx.poll`` while a sender subprocess emits 200 frames/s for ``duration_s``."""
    host, port = rx.source.address
    sender = subprocess.Popen([sys.executable, __file__, "--send-to", str(port), "--send-s", str(duration_s)])
    cpu_s, n = 0.0, 0
    try:
        end = time.monotonic() + duration_s + 0.3
        while time.monotonic() < end:
            if loop == "bearings":
                time.sleep(0.1)
            t0 = time.thread_time()
            out = rx.poll(0.0 if loop == "bearings" else 0.1)
            cpu_s += time.thread_time() - t0
            n += len(out)
        sender.wait(timeout=10)
    finally:
        if sender.poll() is None:
            sender.kill()
    return 1e3 * cpu_s / max(n, 1)


def send(port: int, duration_s: float) -> None:
    """The paced sender: 200 frames/s of 16 datagrams to 127.0.0.1:``port`` for ``duration_s``."""
    frames = frame_payloads(200, seed=1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind((ROUTER, 0))
    t0 = time.monotonic()
    for k in range(int(duration_s * RATE_HZ)):
        delay = t0 + k / RATE_HZ - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        for payload in frames[k % len(frames)]:
            tx.sendto(payload, ("127.0.0.1", port))
    tx.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--before-rev", default=BEFORE_REV)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--paced-s", type=float, default=3.0)
    ap.add_argument("--no-paced", action="store_true")
    ap.add_argument("--send-to", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--send-s", type=float, default=3.0, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.send_to is not None:
        send(args.send_to, args.send_s)
        return
    source_before, receiver_before = load_before(args.before_rev)
    paths = {"before": (source_before, receiver_before), "after": (source_after, receiver_after)}
    frames = frame_payloads(200)
    print(f"receive path, 4x4 80 MHz frames of 16 datagrams; before = {args.before_rev}, after = working tree")
    print(f"{'mode':<22}{'before ms/frame':>16}{'after ms/frame':>16}{'after/before':>14}")
    receivers = {name: make_receiver(*mods) for name, mods in paths.items()}
    try:
        ms, same = burst(receivers, frames, args.rounds)
        print(f"{'burst 20 frames/poll':<22}{ms['before']:>16.3f}{ms['after']:>16.3f}"
              f"{ms['after'] / ms['before']:>14.2f}   identical frames: {same}")
    finally:
        for rx in receivers.values():
            rx.close()
    if args.no_paced:
        return
    for loop in ("bearings", "eager"):
        result = {}
        for name, mods in paths.items():
            rx = make_receiver(*mods)
            try:
                result[name] = paced(rx, args.paced_s, loop)
            finally:
                rx.close()
        print(f"{'paced 200/s ' + loop:<22}{result['before']:>16.3f}{result['after']:>16.3f}"
              f"{result['after'] / result['before']:>14.2f}")


if __name__ == "__main__":
    main()
