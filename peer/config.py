"""Defaults of the peer side, one place for each (frozen dataclasses, a comment on each field).

Sections: features (store helper), guidance (guidance helper), live tracker/overlay (live helper),
network (network helper).
"""

from __future__ import annotations

from dataclasses import dataclass

# --- features -------------------------------------------------------------------------------

# --- guidance -------------------------------------------------------------------------------

# --- live tracker and overlay ---------------------------------------------------------------

# --- network --------------------------------------------------------------------------------
