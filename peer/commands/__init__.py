"""Sub-commands of `havealook` (one module each, each with register(subparsers)), and the option
types they share (one spelling and one parser per option across commands).

Light on purpose (stdlib only): every command module imports it while `havealook --help` runs.
"""

from __future__ import annotations

import argparse


def target_type(text: str) -> tuple[float, float]:
    """``--target X,Y``: a pixel (x right, y down, in px of the photo it names), one argument with
    a comma (spaces allowed: "X, Y"). argparse turns the error into a one-line usage error."""
    parts = [p for p in str(text).replace(" ", ",").split(",") if p]
    try:
        x, y = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (two numbers, pixels), got {text!r}") from None
    if not all(v == v and abs(v) != float("inf") for v in (x, y)):
        raise argparse.ArgumentTypeError(f"expected X,Y (two finite numbers, pixels), got {text!r}")
    return x, y


def add_target_argument(p: argparse.ArgumentParser, what: str = "the destination") -> None:
    """The one ``--target X,Y`` option of every command that takes a target pixel."""
    p.add_argument("--target", type=target_type, default=None, metavar="X,Y",
                   help=f"target pixel in {what}, px from its top-left corner (default: its centre; a negative "
                   "value needs the = form: --target=-5,10)")
