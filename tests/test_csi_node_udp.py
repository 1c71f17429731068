"""csi_node (separate process, receive only) under bad UDP input: fuzzed datagrams and foreign senders are dropped
and counted on ``status``, valid frames still come through, and the node never crashes."""

from __future__ import annotations

import random
import socket

import pytest
import yaml

pytest.importorskip("rclpy")
pytest.importorskip("rf_msgs.msg", reason="rf_msgs is not built (make setup)")

from ros_helpers import ros_processes, ros_test_node, spin_until, wait_for_line  # noqa: E402,F401

from rf_msgs.msg import CsiStatus, Wifi  # noqa: E402

from wiros.csi.channels import encode_chanspec  # noqa: E402
from wiros.csi.nexmon import encode_datagram_4366c0  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(120)]

ROUTER, FOREIGN = "127.0.0.2", "127.0.0.5"


def test_fuzzed_and_foreign_datagrams_counted_node_survives(ros_processes, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    params = tmp_path / "p.yaml"
    params.write_text(yaml.safe_dump({"/**": {"ros__parameters": dict(
        configure_router=False, router_address=ROUTER, udp_bind_address="127.0.0.1", udp_port=port,
        channel=36, bw=20, frame_timeout_s=0.05)}}))
    proc = ros_processes(["python", "-m", "wiros.ros.csi_node", "--ros-args", "-r", "__ns:=/fz", "--params-file",
                          str(params)], {"RCUTILS_LOGGING_USE_STDOUT": "1"})
    wait_for_line(proc, "listening on UDP", timeout_s=30)
    rng = random.Random(7)
    good = [encode_datagram_4366c0([1000.0 + 10j * k for k in range(64)], mac="aa:bb:cc:dd:ee:01", seq=16 * n,
                                   core=c, nss=t, chanspec=encode_chanspec(36, 20))
            for n in range(1, 4) for c in range(4) for t in range(4)]
    fuzz = [bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 1500))) for _ in range(200)]
    fuzz += [g[:rng.randrange(0, len(g))] for g in good[:20]]                 # truncations of valid datagrams
    fuzz += [g[:14] + bytes([rng.getrandbits(8), 0xF8]) + g[16:] for g in good[:20]]   # bad chanspecs
    with ros_test_node("fuzz_test") as node:
        status, csi = [], []
        node.create_subscription(CsiStatus, "/fz/status", status.append, 10)
        node.create_subscription(Wifi, "/fz/csi", csi.append, 10)
        assert spin_until(node, lambda: bool(status), 15)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as r, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as f:
            r.bind((ROUTER, 0))
            f.bind((FOREIGN, 0))
            for d in fuzz:
                r.sendto(d, ("127.0.0.1", port))
            for d in good[:16]:
                f.sendto(d, ("127.0.0.1", port))                              # valid, but from a stranger
            for d in good:
                r.sendto(d, ("127.0.0.1", port))
        total = len(fuzz) + 16 + len(good)

        def done() -> bool:
            return bool(status) and status[-1].datagrams_received >= total and len(csi) >= 3
        assert spin_until(node, done, 20), (status[-1] if status else None, len(csi))
        last = status[-1]
        drops = dict(zip(last.drop_reasons, last.drop_counts))
        assert drops.pop("foreign_source") == 16
        assert sum(drops.values()) == len(fuzz)                                  # every fuzzed datagram counted
        assert set(drops) <= {"truncated", "oversized", "bad_magic", "bad_chanspec", "length_mismatch",
                              "unknown_chip", "bad_core_stream"}
        assert drops.get("bad_chanspec", 0) >= 20 and drops.get("truncated", 0) >= 20
        assert [m.seq_num for m in csi[-3:]] == [16, 32, 48] and last.frames_published >= 3
        assert proc.poll() is None
