"""Command-line options of a virtual router process (a leaf module: ``wiros --help`` builds the parser without
loading the simulator)."""

from __future__ import annotations

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="YAML file with any of the options below (flags override it)")
    p.add_argument("--id", dest="router_id", help="router id (a receiver of the scene)")
    p.add_argument("--scene", help="scene YAML of the channel simulator")
    p.add_argument("--address", help="the router's own loopback address, e.g. 127.0.0.2 (loopback only)")
    p.add_argument("--udp-dest", help="HOST:PORT the CSI datagrams go to (loopback only), default 127.0.0.1:5500")
    p.add_argument("--time-scale", type=float, help="simulation seconds per wall-clock second (default 1)")
    p.add_argument("--seed", type=int, help="simulator seed")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--sshd", action="store_const", const="sshd", dest="ssh", help="serve SSH with a real sshd")
    mode.add_argument("--paramiko", action="store_const", const="paramiko", dest="ssh",
                      help="serve SSH in-process with paramiko (default)")
    mode.add_argument("--no-ssh", action="store_const", const="none", dest="ssh", help="control socket only")
    p.add_argument("--ssh-port", type=int, help="SSH port on the router address (default 2222)")
    p.add_argument("--ssh-user", help="user name of the paramiko server (default admin)")
    p.add_argument("--ssh-password", help="also accept this password (paramiko server only)")
    p.add_argument("--control", help="control socket path (default STATE_DIR/control.sock)")
    p.add_argument("--state-dir", help="directory for keys, sockets and info.json (default: a new temp dir)")
    p.add_argument("--registry", help="beacon registry directory shared by the scene's routers")
    p.add_argument("--reboot-s", type=float, help="how long a reboot keeps the router offline (default 3)")
    p.add_argument("--source", help="CSI source: 'simulator' (default) or MODULE:CALLABLE")
