"""The ``drivebench`` command.

Each subcommand lives in its own module under ``service.commands`` and exposes
``add_parser(subparsers) -> argparse.ArgumentParser`` (which sets ``func`` via ``set_defaults``;
``func(args) -> int`` is the exit code). Heavy imports happen inside ``func``, so ``drivebench
sim params`` does not load the web stack.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence

#: subcommand modules, in the order ``--help`` lists them
COMMANDS: tuple[str, ...] = (
    "sim",
    "run",
    "preview",
    "serve",
    "worker",
    "token",
    "report",
    "mdf",
    "sensor",
    "calibration",
    "emulate",
    "can",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drivebench",
        description="Test automation for electric-drive test beds.",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="log at DEBUG level")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"service.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"service.commands.{name}":
                continue  # not built yet
            raise
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    try:
        return int(func(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
