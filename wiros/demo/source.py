"""CSI source of the demo's virtual routers: the channel simulator with the demo's kidnap applied.

``virtual_router --source wiros.demo.source:make_source`` calls :func:`make_source`; the kidnap comes from the
environment variable ``WIROS_DEMO_KIDNAP`` = ``ROBOT,AT_S,SHIFT_S`` (unset: no kidnap).
"""

from __future__ import annotations

import os

from wiros.demo.scenario import KidnapSpec, apply_kidnap

KIDNAP_ENV = "WIROS_DEMO_KIDNAP"


def make_source(scene, seed: int = 0):
    """A :class:`wiros.sim.router_source.SimulatorSource` of ``scene`` whose robot is teleported as the demo asks."""
    from wiros.sim.router_source import SimulatorSource

    src = SimulatorSource(scene, seed)
    spec = os.environ.get(KIDNAP_ENV, "").strip()
    if spec:
        apply_kidnap(src.sim, KidnapSpec.from_env(spec))
    return src
