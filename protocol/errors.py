"""The one error type of the wire protocol."""

from __future__ import annotations


class ProtocolError(ValueError):
    """A message is malformed, unknown, too large, of another version, or fails authentication.

    A subclass of ValueError so that CLI code reporting bad input catches it too.
    """
