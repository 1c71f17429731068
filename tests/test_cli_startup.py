"""The CLI starts at once: building the parser (``wiros --help``, ``wiros COMMAND --help``) imports no heavy
dependency; each subcommand imports what it needs when it runs (bench/RESULTS.md "CLI start-up")."""

from __future__ import annotations

import subprocess
import sys

import pytest
from conftest import data_file

HEAVY = ("numpy", "scipy", "rosbags", "gtsam", "rclpy", "matplotlib", "yaml", "tqdm", "paramiko")
COMMANDS = ("bag", "bearings", "calibrate", "convert", "decode", "demo", "iot-map", "launch", "localize", "router",
            "sim", "slam", "verify", "view")

PROBE = """
import sys
from wiros.cli import main
try:
    main({argv!r})
except SystemExit:
    pass
heavy = sorted({{m.split('.')[0] for m in sys.modules}} & set({heavy!r}))
sim = sorted(m for m in sys.modules if m.startswith('wiros.sim.') and m != 'wiros.sim.router_args')
print(repr((heavy, sim)))
"""


def _loaded(argv: list[str]) -> tuple[list[str], list[str]]:
    out = subprocess.run([sys.executable, "-c", PROBE.format(argv=argv, heavy=HEAVY)], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    return eval(out.strip().splitlines()[-1])                                   # noqa: S307 - our own probe


@pytest.mark.parametrize("argv", [["--help"], *[[c, "--help"] for c in COMMANDS]], ids=lambda a: " ".join(a))
def test_help_imports_no_heavy_dependency(argv):
    heavy, sim = _loaded(argv)
    assert heavy == [] and sim == [], f"wiros {' '.join(argv)} imported {heavy + sim}"


def test_the_probe_sees_a_heavy_import():
    """The guard can fail: running a real subcommand does import numpy."""
    heavy, _ = _loaded(["decode", "/nonexistent.pcap", "--out", "/tmp/x.npz"])
    assert "numpy" in heavy


# --- a real decode run (issue #16 item 3: whole-process `wiros decode --per-datagram`) -------------------------

MODULES_PROBE = """
import sys
from wiros.cli import main
try:
    main({argv!r})
except SystemExit:
    pass
print(repr(sorted(m for m in sys.modules if m.split('.')[0] in ('wiros',) + {heavy!r})))
"""
DECODE_NEEDS = {"numpy", "wiros.csi.nexmon", "wiros.csi.nexmon_batch", "wiros.csi.channels", "wiros.csi.errors",
                "wiros.csi.pcap", "wiros.npz"}


def _modules(argv: list[str]) -> set[str]:
    out = subprocess.run([sys.executable, "-c", MODULES_PROBE.format(argv=argv, heavy=HEAVY)], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    return {m if m.startswith("wiros") else m.split(".")[0]
            for m in eval(out.strip().splitlines()[-1])}                       # noqa: S307 - our own probe


def test_decode_run_imports_only_numpy_the_decoder_and_the_writer(tmp_path):
    """Beyond what building the parser loads, decoding a capture per datagram loads numpy, the nexmon decoder, the
    pcap reader and the npz writer: not the frame assembler, tqdm, scipy, the bags, gtsam or the simulator."""
    out = tmp_path / "d.npz"
    run = _modules(["decode", "--per-datagram", str(data_file("nexmon/example_4366c0.pcap")), "--out", str(out)])
    assert out.is_file()
    added = run - _modules(["decode", "--help"])
    assert added <= DECODE_NEEDS, f"wiros decode --per-datagram also imported {sorted(added - DECODE_NEEDS)}"
    assert "numpy" in added and "wiros.npz" in added                            # the probe sees the decode's imports
