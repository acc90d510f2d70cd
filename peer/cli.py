"""`havealook`: the command line of the whole system.

Each sub-command lives in its own module with a ``register(subparsers)`` function that adds its
parser and sets ``func``; this file only assembles them. Peer-side commands are listed here;
commands that need the synthetic worlds (``world``, ``eval``, ``demo``, ``crowd``) come from
``simulations`` through the ``havealook.commands`` entry-point group, so ``peer`` never imports
``simulations``.

What this file does for every command, plug-ins included (``finish_parser`` walks the tree):
``-v/-q/--log-json`` in any position (before or after the sub-command), defaults shown in
``--help``, one-line usage errors (exit 2), and one-line failures (exit 1, no traceback unless
-v). Command modules keep their module-level imports light (argparse, stdlib, peer.config): the
heavy ones happen in their run functions, so ``havealook --help`` stays fast.
"""

from __future__ import annotations

import os

# numpy's OpenBLAS threads spin against each other on a busy 2-core machine (lsqr's vector norms
# became 100x slower in measurements here); one BLAS thread per process unless the user says so.
# Set before any command imports numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import importlib  # noqa: E402
import logging  # noqa: E402
import sqlite3  # noqa: E402
import sys  # noqa: E402
import traceback  # noqa: E402
from collections.abc import Iterator, Sequence  # noqa: E402
from importlib.metadata import entry_points  # noqa: E402

from peer import logs  # noqa: E402

PROG = "havealook"

# Modules inside peer/ that contribute sub-commands (each has register(subparsers)).
BUILTIN_COMMANDS: tuple[str, ...] = (
    "peer.commands.store",
    "peer.commands.guide",
    "peer.commands.peer",
    "peer.commands.look",
    "peer.commands.web",
)

# Packages whose own exception types are expected failures (bad input, a store in use, a
# protocol violation): printed as one line. Any other exception is a bug: one line too, and the
# traceback with -v.
PROJECT_PACKAGES: tuple[str, ...] = ("peer", "sofa_store", "protocol", "simulations")


class UsageError(ValueError):
    """A command-specific check of its options failed (exit 2, like argparse's own errors)."""


class ArgumentParser(argparse.ArgumentParser):
    """argparse with a one-line error: ``havealook guide: error: MESSAGE (see havealook guide --help)``."""

    def error(self, message: str) -> None:  # type: ignore[override]
        logs.print_error(self.prog, f"{message} (see {self.prog} --help)", _json_requested())
        sys.exit(2)


class _DefaultsMixin:
    """Appends "(default: X)" to an option's help unless the help already names its default, or
    the default says nothing (None, False of a flag, an empty list, SUPPRESS)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if (
            "default" in text.lower()
            or d is None
            or d is argparse.SUPPRESS
            or (isinstance(d, bool) and action.nargs == 0)
            or (isinstance(action, argparse._CountAction) and d == 0)
            or (isinstance(d, (list, tuple)) and not d)
            or isinstance(action, (argparse._HelpAction, argparse._VersionAction))
            or not (action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE))
        ):
            return text
        shown = ",".join(map(str, d)) if isinstance(d, (list, tuple)) else str(d)
        return f"{text} (default: {shown})".strip()


class HelpFormatter(_DefaultsMixin, argparse.HelpFormatter):
    """The help of every sub-command: defaults shown."""


class RawDescriptionHelpFormatter(_DefaultsMixin, argparse.RawDescriptionHelpFormatter):
    """... for commands whose description is laid out by hand (their module docstring)."""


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


def _subparsers(parser: argparse.ArgumentParser) -> Iterator[argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            seen: set[int] = set()
            for child in action.choices.values():  # aliases map to the same parser once
                if id(child) not in seen:
                    seen.add(id(child))
                    yield child


def _add_global_options(parser: argparse.ArgumentParser, depth: int) -> None:
    """-v/-q/--log-json on one parser of the tree. Each depth stores its own counts (a sub-parser
    parses into a fresh namespace, whose values would replace the parent's); main() adds them."""
    have = parser._option_string_actions
    g = parser.add_argument_group("output") if depth else parser
    if "-v" not in have and "--verbose" not in have:
        g.add_argument("-v", "--verbose", dest=f"_verbose{depth}", action="count", default=0,
                       help="more log output on stderr (-vv: debug; tracebacks of errors); any position")
    if "-q" not in have and "--quiet" not in have:
        g.add_argument("-q", "--quiet", dest=f"_quiet{depth}", action="count", default=0,
                       help="less: errors only, no progress (-qq: nothing but the results); any position")
    if "--log-json" not in have:
        g.add_argument("--log-json", dest=f"_log_json{depth}", action="store_true",
                       help="log records on stderr as JSON lines (ts, level, logger, msg)")


def finish_parser(parser: argparse.ArgumentParser, depth: int = 0) -> None:
    """Apply the project's CLI conventions to ``parser`` and every sub-parser below it (plug-ins
    included): the global options and the help formatter that shows defaults."""
    raw = issubclass(parser.formatter_class, argparse.RawDescriptionHelpFormatter)
    parser.formatter_class = RawDescriptionHelpFormatter if raw else HelpFormatter
    _add_global_options(parser, depth)
    parser.set_defaults(_prog=parser.prog)  # the innermost parser's name prefixes a command's errors
    for child in _subparsers(parser):
        finish_parser(child, depth + 1)


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog=PROG,
        description="Have a Look: share what you see with a crowd's cameras "
        "(SOFA store, epipolar point transfer, Zenoh peers).",
        epilog="Every command takes -v/-q/--log-json in any position; `havealook COMMAND --help` for its options.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for register in _load_registrars():
        register(sub)
    finish_parser(parser)
    return parser


_argv: list[str] = []  # the arguments main() parses (argparse errors come before the namespace exists)


def _json_requested() -> bool:
    argv = _argv[: _argv.index("--")] if "--" in _argv else _argv
    return "--log-json" in argv


def _verbosity(args: argparse.Namespace) -> tuple[int, bool]:
    v = q = 0
    json_lines = False
    for key, value in vars(args).items():
        if key.startswith("_verbose"):
            v += value
        elif key.startswith("_quiet"):
            q += value
        elif key.startswith("_log_json"):
            json_lines = json_lines or bool(value)
    return v - q, json_lines


def _expected(exc: BaseException) -> bool:
    """An exception that means bad input or a failed operation, not a bug in the program."""
    if isinstance(exc, (OSError, ValueError, sqlite3.Error, UnicodeError)):
        return True
    module = type(exc).__module__ or ""
    # OpenCV's and Zenoh's errors (a writer missing for an extension, a port in use); no import
    # needed: an exception of theirs exists only once they are imported
    return module.split(".")[0] in (*PROJECT_PACKAGES, "cv2", "zenoh") or type(exc).__name__ == "ZError"


def error_message(exc: BaseException) -> str:
    """One line for an exception a command raised."""
    text = " ".join(str(exc).split())
    if isinstance(exc, FileNotFoundError) and exc.filename and str(exc.filename) not in text:
        text = f"{text}: {exc.filename}"
    if type(exc).__module__.split(".")[0] == "cv2":
        # "OpenCV(5.1.0) /io/.../loadsave.cpp:1091: error: (-2:Unspecified error) could not find ..."
        text = text.split(") ", 2)[-1] if "error: (" in text else text
        text = text.rsplit(" in function", 1)[0]
    if not _expected(exc):
        text = f"unexpected {type(exc).__name__}: {text or '(no message)'}"
    return text or type(exc).__name__


def parse_args(parser: argparse.ArgumentParser, argv: Sequence[str]) -> argparse.Namespace:
    """Parse ``argv`` and add what every command reads: verbosity (-v count minus -q count, from
    any position), verbose (max(verbosity, 0)), quiet (verbosity < 0) and log_json."""
    _argv[:] = list(argv)
    args = parser.parse_args(list(argv))
    verbosity, json_lines = _verbosity(args)
    args.verbosity = verbosity
    args.verbose = max(verbosity, 0)
    args.quiet = verbosity < 0
    args.log_json = json_lines
    return args


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    _argv[:] = argv
    parser = build_parser()
    try:
        args = parse_args(parser, argv)
    except SystemExit as exc:  # --help (0) or a usage error (2, its one line already printed)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    verbosity, json_lines = args.verbosity, args.log_json
    logs.setup(verbosity, json_lines)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    prog = getattr(args, "_prog", None) or f"{PROG} {args.command}"
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        logs.print_error(prog, "interrupted", json_lines)
        return 130
    except UsageError as exc:
        logs.print_error(prog, f"{error_message(exc)} (see {prog} --help)", json_lines)
        return 2
    except Exception as exc:  # noqa: BLE001 - every failure ends in one line; -v shows the traceback
        if verbosity >= 1:
            traceback.print_exc(file=sys.stderr)
        msg = error_message(exc)
        if not _expected(exc):
            msg += " (a bug: rerun with -v for the traceback)" if verbosity < 1 else ""
        logs.print_error(prog, msg, json_lines)
        return 1


if __name__ == "__main__":  # `python -m peer.cli`: run the module commands import (one UsageError class)
    from peer.cli import main as _main

    sys.exit(_main())
