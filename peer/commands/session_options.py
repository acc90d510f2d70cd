"""Command-line options every session command shares (`havealook peer`, `havealook look`)."""

from __future__ import annotations

import argparse

from peer.net import zenoh_config
from peer.net.secret import SECRET_ENV, secret_from


def add_session_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--session", required=True, help="session name, [A-Za-z0-9_-]")
    p.add_argument(
        "--secret",
        default=None,
        help=f"session join secret (default: ${SECRET_ENV}); every message is encrypted and signed with it",
    )
    zenoh_config.add_arguments(p)


def secret_of(args: argparse.Namespace) -> str:
    return secret_from(args.secret)
