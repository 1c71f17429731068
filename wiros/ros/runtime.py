"""Running a wiros ROS 2 node: one entry-point routine shared by every ``main()``."""

from __future__ import annotations

from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node

from wiros.errors import WirosError


def run_node(make_node: Callable[[], Node], name: str, args: list[str] | None = None, *,
             threads: int = 1) -> int:
    """Initialise rclpy, build the node, spin it until Ctrl-C or SIGTERM, and clean up.

    Returns 0 after a normal shutdown and 2 when the node refuses to start (invalid parameters or files: the
    reason is logged as fatal). ``threads`` > 1 spins a multi-threaded executor. A node's optional ``shutdown()``
    method runs before it is destroyed.
    """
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
