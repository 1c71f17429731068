"""A virtual router process for the load bench: :class:`wiros.sim.router.RouterProcess` (no SSH; the bench
configures it through the control socket) that writes its emitter's sent-datagram counter to ``STATE/sent.json``
every second and at exit.

    python -m bench.load.router_proc --id r1 --address 127.0.0.2 --udp-dest 127.0.0.1:PORT --scene S --state-dir D
        [--source bench.load.replay:make_source]
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path

from wiros.sim.router import RouterProcess, RouterProcessConfig


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--id", required=True)
    p.add_argument("--address", required=True)
    p.add_argument("--udp-dest", required=True)
    p.add_argument("--scene", required=True)
    p.add_argument("--state-dir", required=True)
    p.add_argument("--registry", required=True)
    p.add_argument("--source", default="simulator")
    a = p.parse_args(argv)
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    cfg = RouterProcessConfig(router_id=a.id, address=a.address, udp_dest=a.udp_dest, scene=a.scene, ssh="none",
                              state_dir=a.state_dir, registry=a.registry, source=a.source)
    proc = RouterProcess(cfg)
    out = Path(a.state_dir) / "sent.json"

    def dump() -> None:
        tmp = out.with_suffix(".tmp")
        tmp.write_text(json.dumps({"sent": proc.emitter.sent}))
        tmp.replace(out)
    try:
        print(json.dumps(proc.info()), flush=True)
        while not stop.wait(1.0):
            dump()
    finally:
        proc.emitter.close()     # stop sending first, so the final count is exact
        dump()
        proc.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
