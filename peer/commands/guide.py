"""`havealook guide`: one guidance step from two photos (paper 3.1-3.3).

    havealook guide --db STORE --initial I0.jpg --destination Id.jpg [--target X,Y] [--K fx,fy,cx,cy]
                    [--out overlay.png] [--json]

Prints a human summary; with --json the last stdout line is one JSON object: status ("ok",
"intermediate" or a failure reason), point ([x, y] in I0's pixels, may lie outside it), in_view,
final (the point is P_T itself), support (photo ids), inlier_lines, outlier_lines, direction,
rotation_deg (when --K is given), confidence, timings. --destination may also name a store photo id.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import cv2
import numpy as np

from peer.features import read_image
from peer.guidance import GuidanceSession
from peer.live.overlay import draw_overlay
from sofa_store import Store

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("guide", help="one guidance step: where the destination's target lies in I0")
    p.add_argument("--db", required=True, help="SOFA store (SQLite file from `havealook store build`)")
    p.add_argument("--initial", required=True, help="Bob's current view I0 (image file)")
    p.add_argument("--destination", required=True, help="Alice's view I_d (image file) or a store photo id")
    p.add_argument("--target", default=None, help="target pixel X,Y in the destination (default: its centre)")
    p.add_argument("--K", dest="K", default=None,
                   help="intrinsics of I0: fx,fy,cx,cy or 9 row-major numbers (gives rotation_deg)")
    p.add_argument("--out", default=None, help="write the initial view with the overlay drawn to this image")
    p.add_argument("--json", action="store_true", help="last stdout line: the result as one JSON object")
    p.set_defaults(func=run)


def parse_target(s: str | None) -> np.ndarray | None:
    if s is None:
        return None
    try:
        v = np.array([float(x) for x in s.split(",")], float)
    except ValueError:
        raise ValueError(f"--target must be X,Y (two numbers), got {s!r}") from None
    if v.shape != (2,) or not np.all(np.isfinite(v)):
        raise ValueError(f"--target must be X,Y (two finite numbers), got {s!r}")
    return v


def parse_K(s: str | None) -> np.ndarray | None:
    if s is None:
        return None
    try:
        v = [float(x) for x in s.split(",")]
    except ValueError:
        raise ValueError(f"--K must be fx,fy,cx,cy or 9 numbers, got {s!r}") from None
    if len(v) == 4:
        return np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]])
    if len(v) == 9:
        return np.array(v, float).reshape(3, 3)
    raise ValueError(f"--K must be fx,fy,cx,cy or 9 numbers, got {len(v)} numbers")


def draw_result(frame: np.ndarray, state, result) -> np.ndarray:
    """The overlay on a copy of the frame: peer.live's drawing of ``state`` (OverlayState), or a
    minimal one of ``result`` (StepResult) without a state."""
    if state is not None:
        return draw_overlay(frame, state)
    return draw_minimal(frame, result)


def draw_minimal(frame: np.ndarray, result) -> np.ndarray:
    """Lines (inliers green, outliers red), a circle at the point or an arrow towards it."""
    out = frame.copy() if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
    h, w = out.shape[:2]
    for lines, colour in ((result.inlier_lines, (0, 200, 0)), (result.outlier_lines, (0, 0, 230))):
        for a, b, c in np.asarray(lines, float).reshape(-1, 3):
            if abs(b) > abs(a):
                p0, p1 = (0, -c / b), (w, -(c + a * w) / b)
            else:
                p0, p1 = (-c / a, 0), (-(c + b * h) / a, h)
            try:
                cv2.line(out, tuple(int(round(v)) for v in p0), tuple(int(round(v)) for v in p1), colour, 2)
            except (OverflowError, ValueError) as exc:  # a line too far out to draw
                log.debug("line %s not drawn: %s", (a, b, c), exc)
                continue
    if result.point is not None:
        p = result.point
        if result.in_view:
            cv2.circle(out, (int(p[0]), int(p[1])), 14, (0, 220, 255), 3)
        elif result.direction is not None:
            c = np.array([w / 2, h / 2])
            tip = c + result.direction * 0.4 * min(w, h)
            cv2.arrowedLine(out, tuple(int(v) for v in c), tuple(int(v) for v in tip), (0, 220, 255), 3)
    return out


def run(args: argparse.Namespace) -> int:
    db = Path(args.db)
    if not db.is_file():
        raise FileNotFoundError(f"store not found: {db} (build it with `havealook store build`)")
    target = parse_target(args.target)
    K = parse_K(args.K)
    frame = read_image(args.initial)
    store = Store(str(db))
    try:
        if Path(args.destination).is_file():
            destination = read_image(args.destination)
        elif args.destination in store.photo_ids():
            destination = args.destination
        else:
            raise FileNotFoundError(f"destination is no image file and no store photo id: {args.destination}")
        session = GuidanceSession(store, frame, K, destination, target)
        r = session.step_result
        state = session.overlay_state()
    finally:
        store.close()
    if args.out:
        img = draw_result(frame, state, r)
        if not cv2.imwrite(str(args.out), img):
            raise ValueError(f"cannot write overlay image: {args.out}")
    d = r.to_json()
    d["setup_s"] = round(session.setup_s, 3)
    if r.point is None:
        print(f"guide: {r.status}")
    else:
        kind = "target" if r.final else "intermediate point"
        where = "in view" if r.in_view else "outside the view"
        rot = f", turn {r.rotation_deg:.1f} deg" if r.rotation_deg is not None else ""
        print(f"guide: {kind} at ({r.point[0]:.1f}, {r.point[1]:.1f}) {where}{rot}; "
              f"support {', '.join(r.support) or '-'}; confidence {r.confidence:.2f}")
    if args.json:
        sys.stdout.flush()
        print(json.dumps(d))
    return 0
