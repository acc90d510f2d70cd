"""The join token a gateway URL carries: HMAC-SHA256 of the session name under the session secret.

Whoever has the URL can join (as whoever has the secret); the token reveals nothing of the secret.
"""

from __future__ import annotations

import hashlib
import hmac

_LABEL = b"havealook-web-join:"


def join_token(session: str, secret: str, chars: int = 32) -> str:
    """Hex token (``chars`` characters) for joining ``session`` through a web gateway."""
    mac = hmac.new(secret.encode(), _LABEL + session.encode(), hashlib.sha256).hexdigest()
    return mac[:chars]


def token_ok(given: str | None, expected: str) -> bool:
    """Constant-time comparison; None or a wrong length is simply wrong."""
    if not given or len(given) != len(expected):
        return False
    return hmac.compare_digest(given.encode(), expected.encode())
