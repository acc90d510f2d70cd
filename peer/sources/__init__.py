"""Image sources behind one interface: photo folder, video/webcam, and plug-ins (simulated cameras)."""

from peer.sources.base import ENTRY_POINT_GROUP, ImageSource, SourcePhoto, load_source

__all__ = ["ENTRY_POINT_GROUP", "ImageSource", "SourcePhoto", "load_source"]
