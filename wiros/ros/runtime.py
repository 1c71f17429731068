"""Running a wiros ROS 2 node: one entry-point routine shared by every ``main()``."""

from __future__ import annotations

import sys
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from wiros.errors import WirosError


def wants_help(args: list[str] | None) -> bool:
    """True when ``-h``/``--help`` comes before any ``--ros-args`` (``args`` None: ``sys.argv[1:]``)."""
    argv = sys.argv[1:] if args is None else list(args)
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    return "-h" in own or "--help" in own


def usage(name: str, doc: str | None, config: object | None) -> str:
    """The ``--help`` text of a node: its docstring's first paragraph, how to set parameters, its config file."""
    summary = (doc or "").strip().split("\n\n")[0]
    lines = [f"{name}: {summary}" if summary else name, "",
             f"usage: {name} [--ros-args -p NAME:=VALUE ... | --ros-args --params-file FILE.yaml]"]
    if config is not None:
        lines.append(f"parameters, their defaults and meaning: {config}")
    return "\n".join(lines)


def run_node(make_node: Callable[[], Node], name: str, args: list[str] | None = None, *,
             threads: int = 1, doc: str | None = None, config: object | None = None) -> int:
    """Initialise rclpy, build the node, spin it until Ctrl-C or SIGTERM, and clean up.

    Returns 0 after a normal shutdown and 2 when the node refuses to start (invalid parameters or files: the
    reason is logged as fatal). ``threads`` > 1 spins a multi-threaded executor. A node's optional ``shutdown()``
    method runs before it is destroyed. ``-h``/``--help`` (before ``--ros-args``) prints :func:`usage` built from
    ``doc`` and ``config`` and returns 0 without starting ROS.
    """
    if wants_help(args):
        print(usage(name, doc, config))
        return 0
    rclpy.init(args=args)
    node: Node | None = None
    try:
        try:
            node = make_node()
        except WirosError as exc:
            rclpy.logging.get_logger(name).fatal(f"invalid configuration, not starting: {exc}")
            return 2
        except (Exception, SystemExit) as exc:  # noqa: BLE001 - e.g. a parameter override of the wrong type
            rclpy.logging.get_logger(name).fatal(f"cannot start: {type(exc).__name__}: {exc}")
            return 2
        executor = MultiThreadedExecutor(num_threads=threads) if threads > 1 else None
        try:
            if executor is None:
                rclpy.spin(node)
            else:
                executor.add_node(node)
                executor.spin()
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            if executor is not None:
                executor.shutdown(timeout_sec=1.0)
    finally:
        if node is not None:
            if hasattr(node, "shutdown"):
                node.shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
