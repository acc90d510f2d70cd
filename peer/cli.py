"""`havealook`: the command line of the whole system.

Each sub-command lives in its own module with a ``register(subparsers)`` function that adds its
parser and sets ``func``; this file only assembles them. Peer-side commands are listed here;
commands that need the synthetic worlds (``world``, ``eval``, ``demo``, ``crowd``) come from
``simulations`` through the ``havealook.commands`` entry-point group, so ``peer`` never imports
``simulations``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

# Modules inside peer/ that contribute sub-commands (each has register(subparsers)).
BUILTIN_COMMANDS: tuple[str, ...] = (
    "peer.commands.store",
    "peer.commands.guide",
    "peer.commands.peer",
    "peer.commands.look",
    "peer.commands.web",
)


def _load_registrars() -> list:
    registrars = []
    for name in BUILTIN_COMMANDS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:  # a command still being built must not break the others
            if exc.name == name:
                logging.getLogger(__name__).debug("skipping command %s: %s", name, exc)
                continue
            raise
        registrars.append(module.register)
    for ep in sorted(entry_points(group="havealook.commands"), key=lambda e: e.name):
        try:
            registrars.append(ep.load())
        except ModuleNotFoundError as exc:  # plug-in module not present in this checkout
            logging.getLogger(__name__).debug("skipping command %s: %s", ep.name, exc)
    return registrars


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="havealook",
        description="Have a Look: share what you see with a crowd's cameras "
        "(SOFA store, epipolar point transfer, Zenoh peers).",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for register in _load_registrars():
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (FileNotFoundError, ValueError) as exc:
        # Bad input from the user: one clear line, no traceback.
        print(f"havealook {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
