"""The session's join secret: every message is sealed (ChaCha20-Poly1305) with a key derived from it.

It reaches a process through the environment (SECRET_ENV), not the command line, which other
users of the machine can read; the launcher sets it for the peers it starts.
"""

from __future__ import annotations

import os

SECRET_ENV = "HAVEALOOK_SECRET"


def secret_from(value: str | None) -> str:
    """``value`` if given, else $SECRET_ENV; ValueError when neither is set (or empty)."""
    secret = value if value is not None else os.environ.get(SECRET_ENV, "")
    if not secret:
        raise ValueError(f"a session secret is required (--secret or ${SECRET_ENV})")
    return secret
