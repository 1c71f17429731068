"""The ``wiros`` command line. Each subcommand lives in its own module of this package and defines
``register(subparsers) -> None``, which adds its parser with ``set_defaults(func=run)``; modules are discovered
automatically, so adding a command never touches this file. ``run(args) -> int`` returns the exit code."""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from wiros import __version__
from wiros.errors import WirosError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wiros", description="WiFi sensing and localization for ROS 2 robots.")
    parser.add_argument("--version", action="version", version=f"wiros {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return int(args.func(args) or 0)
    except WirosError as exc:
        print(f"wiros {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
