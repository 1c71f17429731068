"""``wiros router``: run a virtual router, or talk to a running one through its control socket.

- ``wiros router serve --id r1 --scene SCENE --address 127.0.0.2 --udp-dest 127.0.0.1:5500 [--sshd|--paramiko]``
  (the same options as the ``virtual_router`` program);
- ``wiros router exec --control SOCKET 'wl -i eth6 chanspec'``: run a router command string, print its output;
- ``wiros router status --control SOCKET``: the router state as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("router", help="virtual nexmon router (simulated RT-AC86U on loopback)",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="router_command", metavar="ACTION", required=True)
    from wiros.sim.router_args import add_arguments
    serve = sub.add_parser("serve", help="run a virtual router until SIGTERM/SIGINT")
    add_arguments(serve)
    ex = sub.add_parser("exec", help="run a command string on a running router")
    ex.add_argument("--control", required=True, help="the router's control socket")
    ex.add_argument("command", help="command string, as sent over SSH")
    st = sub.add_parser("status", help="print a running router's state as JSON")
    st.add_argument("--control", required=True, help="the router's control socket")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from wiros.sim.router import config_from_args, serve
    from wiros.sim.control import ControlClient

    if args.router_command == "serve":
        return serve(config_from_args(args))
    with ControlClient(args.control) as client:
        if args.router_command == "status":
            print(json.dumps(client.status(), indent=2))
            return 0
        res = client.exec(command=args.command)
    sys.stdout.write(res["stdout"])
    sys.stderr.write(res["stderr"])
    return int(res["rc"])
