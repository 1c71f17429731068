"""``wiros view`` put together: the state, the optional ground truth, the server and one source (live ROS 2 topics
or a bag), until Ctrl-C or SIGTERM."""

from __future__ import annotations

import os
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from wiros.view.errors import ViewError

ADDRESS_PREFIX = "wiros view: serving "        # the line `wiros demo --view` waits for


@dataclass
class ViewOptions:
    """What ``wiros view`` was asked to do (the CLI's flags)."""

    bag: Path | None = None
    host: str = "127.0.0.1"
    port: int = 8766
    scene: str | None = None
    seed: int = 0
    epoch_s: float | None = None
    registry: Path | None = None
    kidnap: str | None = None
    rate: float = 1.0
    push_hz: float = 4.0
    exit_at_end: bool = False


def run_view(opts: ViewOptions) -> int:
    """Serve the view; returns the exit code (0 after Ctrl-C/SIGTERM or the end of a bag with ``exit_at_end``).

    Bad input (a missing or corrupt bag, an unknown scene, a port in use) raises a :class:`~wiros.errors.WirosError`
    before anything is served."""
    from wiros.view.server import ViewServer
    from wiros.view.state import ViewState
    from wiros.view.truth import EpochSource, SceneTruth

    if opts.bag is not None:
        from wiros.view.bag import check_bag
        info = check_bag(opts.bag)
        source = f"bag {opts.bag} ({info.messages} messages, {info.duration_s:.1f} s)"
    else:
        source = f"live ROS 2 (ROS_DOMAIN_ID {os.environ.get('ROS_DOMAIN_ID', '0')})"
    epoch = EpochSource(opts.epoch_s, opts.registry)
    truth = SceneTruth(opts.scene, seed=opts.seed, epoch=epoch, kidnap=opts.kidnap) if opts.scene else None
    state = ViewState(truth, source=source, epoch_s=epoch)
    server = ViewServer(state, opts.host, opts.port, push_period_s=1.0 / opts.push_hz)
    url = server.start()
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    print(f"{ADDRESS_PREFIX}{url} ({source}); Ctrl-C to stop", flush=True)
    try:
        if opts.bag is not None:
            from wiros.view.bag import play_bag
            res = play_bag(opts.bag, state, rate=opts.rate, stop=stop)
            if not res.stopped:
                print(f"wiros view: end of the bag: {res.messages} messages over {res.duration_s:.1f} s"
                      + ("" if opts.exit_at_end else "; still serving, Ctrl-C to stop"), flush=True)
                if not opts.exit_at_end:
                    stop.wait()
        else:
            from wiros.view.live import LiveSource
            LiveSource(state).run(stop)
    finally:
        server.stop()
        for s, h in previous.items():
            signal.signal(s, h)
    if server.error:
        print(f"wiros view: {server.error}", file=sys.stderr)
        return 1
    return 0


def check_port(port: int) -> int:
    """``port`` if it is a TCP port number (0: any free one), else :class:`ViewError`."""
    if not 0 <= port <= 65535:
        raise ViewError(f"--port must be in [0, 65535], got {port}")
    return port


__all__ = ["ADDRESS_PREFIX", "ViewOptions", "check_port", "run_view"]
