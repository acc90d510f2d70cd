"""The image-source interface a peer takes its photos and its live camera from.

A source gives (1) the photos the peer shares with the session and (2) a live camera: preview
frames, captures for guidance steps, intrinsics K when known, and (simulated cameras only) a way
to rotate. ``guide(make_session)`` runs the closed loop of one look request on this camera; the
default loop suits a person holding a real camera (feed preview frames, capture every dwell_s);
simulated sources override it with a simulated user who follows the overlay.

Plug-ins (for example the simulated seat in a synthetic world) are registered under the
entry-point group ``havealook.sources``; ``load_source(name, **kwargs)`` builds one.
"""

from __future__ import annotations

import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from typing import Any, ClassVar

import numpy as np

ENTRY_POINT_GROUP = "havealook.sources"


@dataclass(frozen=True, eq=False)
class SourcePhoto:
    """One photo a source shares."""

    photo_id: str  # id within the peer, [A-Za-z0-9_-]
    image: np.ndarray  # (H, W, 3) uint8 BGR (or (H, W) gray)
    K: np.ndarray | None = None  # (3, 3) intrinsics in pixels when known
    meta: dict[str, Any] = field(default_factory=dict)  # small flat scalars kept in the store


class ImageSource(ABC):
    """Photos to share plus a live camera."""

    kind: ClassVar[str] = "source"  # short name reported in PeerInfo
    can_rotate: ClassVar[bool] = False  # True only for simulated cameras (rotate() works)
    live: ClassVar[bool] = True  # has a camera that can follow guidance (False: photos only)
    dwell_s: float = 1.5  # default guide loop: seconds of preview between two captures

    @abstractmethod
    def photos(self) -> Iterable[SourcePhoto]:
        """The photos this peer shares (deterministic order and ids); may be produced lazily."""

    @property
    def K(self) -> np.ndarray | None:
        """(3, 3) intrinsics of the live camera in pixels, None when unknown."""
        return None

    @abstractmethod
    def frame(self) -> np.ndarray:
        """The current preview frame, (H, W, 3) uint8 BGR."""

    def capture(self) -> np.ndarray:
        """A still for the next guidance step (default: the current frame)."""
        return self.frame()

    def rotate(self, R_delta: np.ndarray) -> None:
        """Turn the camera by R_delta (3, 3) about its centre (simulated cameras only)."""
        raise NotImplementedError(f"{type(self).__name__} cannot be rotated by software")

    def guide(self, make_session: Callable[[np.ndarray], Any], max_steps: int = 8) -> str:
        """Run one look request's closed loop; returns an outcome when it ends before the session does.

        make_session(frame) -> a GuidanceSession-like object (step_result, feed, capture, done,
        outcome) started from the first captured view. A person turns the camera; we feed the
        preview and capture every dwell_s seconds. A source that is not live stops after step 0.
        """
        session = make_session(self.capture())
        if session.done:
            return str(session.outcome)
        if not self.live:
            return "static source: direction given, camera cannot turn"
        for _ in range(max_steps):
            t_end = time.monotonic() + self.dwell_s
            while time.monotonic() < t_end:
                session.feed(self.frame())
            session.capture(self.capture())
            if session.done:
                return str(session.outcome)
        return "budget"

    def report(self) -> dict[str, Any]:
        """JSON-ready facts about the current view sent with a final result (simulations: ground truth)."""
        return {}

    def close(self) -> None:
        """Release the camera (default: nothing to release)."""
        return None

    def __enter__(self) -> ImageSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def load_source(name: str, **kwargs: Any) -> ImageSource:
    """Build the plug-in source registered as ``name`` in the havealook.sources entry points."""
    eps = {ep.name: ep for ep in entry_points(group=ENTRY_POINT_GROUP)}
    if name not in eps:
        raise ValueError(f"no image source plug-in {name!r} (installed: {sorted(eps) or 'none'})")
    try:
        cls = eps[name].load()
    except ModuleNotFoundError as exc:
        raise ValueError(f"image source plug-in {name!r} cannot be loaded: {exc}") from None
    return cls(**kwargs)
