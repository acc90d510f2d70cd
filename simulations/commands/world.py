"""`havealook world ...`: render a synthetic crowd's photos (filled in by the world module)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("world", help="synthetic worlds with ground truth")
    p.set_defaults(func=lambda args: p.print_help() or 2)
