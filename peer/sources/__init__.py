"""Image sources behind one interface: photo folder, video/webcam, and plug-ins (simulated cameras).

The names below load on first use, so `peer.sources.options` (imported by `havealook --help`)
does not pull in numpy.
"""

from __future__ import annotations

from typing import Any

__all__ = ["ENTRY_POINT_GROUP", "ImageSource", "SourcePhoto", "load_source"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from peer.sources import base

        return getattr(base, name)
    raise AttributeError(f"module 'peer.sources' has no attribute {name!r}")
