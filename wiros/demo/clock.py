"""``python -m wiros.demo.clock --registry DIR [--lead-s S]``: fix the scene's simulated-time origin.

The virtual routers of a scene share ``DIR/epoch.json`` (:class:`wiros.sim.router.BeaconRegistry`); the first one
to start writes it. The demo starts this process just before the routers so that simulated time 0 is ``lead_s``
seconds after the routers are launched (they and the CSI nodes' SSH configuration are up by then). Prints
``epoch <unix time>`` and waits for SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path


def write_epoch(registry: Path, lead_s: float) -> float:
    """Write ``epoch.json`` (once, atomically); returns the epoch in effect."""
    registry.mkdir(parents=True, exist_ok=True)
    path = registry / "epoch.json"
    if path.exists():
        return float(json.loads(path.read_text())["epoch_unix_s"])
    epoch = time.time() + lead_s
    tmp = registry / f".epoch.{os.getpid()}.tmp"
    tmp.write_text(json.dumps({"epoch_unix_s": epoch}))
    try:
        os.link(tmp, path)               # fails if another writer won the race
    except FileExistsError:
        epoch = float(json.loads(path.read_text())["epoch_unix_s"])
    finally:
        tmp.unlink()
    return epoch


def read_epoch(registry: Path, timeout_s: float = 0.0) -> float | None:
    """The epoch of ``registry`` (waiting up to ``timeout_s``), or None."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return float(json.loads((registry / "epoch.json").read_text())["epoch_unix_s"])
        except (OSError, ValueError, KeyError):
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.05)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="wiros.demo.clock", description=__doc__.split("\n\n")[0])
    p.add_argument("--registry", required=True, type=Path)
    p.add_argument("--lead-s", type=float, default=3.0)
    args = p.parse_args(argv)
    stop = threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    print(f"epoch {write_epoch(args.registry, args.lead_s):.6f}", flush=True)
    while not stop.wait(0.5):
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
