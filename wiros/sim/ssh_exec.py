"""The sshd ``ForceCommand`` of a virtual router: forward ``$SSH_ORIGINAL_COMMAND`` to the router process.

It is run as ``python -S -I ssh_exec.py --control SOCKET`` and imports only the standard library: without ``site``
the interpreter starts in ~15 ms instead of ~0.5 s (no site-packages, no ROS-wheel re-exec), which is what keeps a
channel switch over real sshd as fast as on the hardware. The router process parses and runs the command
(``exec`` on its control socket, see :mod:`wiros.sim.control`); this program only relays stdout, stderr and the
exit status. Do not import wiros here.
"""

import json
import os
import socket
import sys


def main(argv: list) -> int:
    if len(argv) != 2 or argv[0] != "--control":
        print("usage: ssh_exec.py --control SOCKET", file=sys.stderr)
        return 2
    command = os.environ.get("SSH_ORIGINAL_COMMAND")
    if command is None:
        print("virtual router: interactive shells are not supported; run a command", file=sys.stderr)
        return 1
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(60.0)
    try:
        sock.connect(argv[1])
        sock.sendall((json.dumps({"method": "exec", "params": {"command": command}}) + "\n").encode())
        line = sock.makefile("rb").readline(1 << 22)
    except OSError as exc:
        print(f"virtual router unavailable: {exc}", file=sys.stderr)
        return 255
    finally:
        sock.close()
    if not line:
        print("virtual router unavailable: connection closed", file=sys.stderr)
        return 255
    reply = json.loads(line)
    if "error" in reply:
        print(reply["error"].get("message", "virtual router error"), file=sys.stderr)
        return int(reply["error"].get("rc", 1))
    result = reply["result"]
    sys.stdout.write(result.get("stdout", ""))
    sys.stderr.write(result.get("stderr", ""))
    return int(result.get("rc", 0))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
