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
from typing import TYPE_CHECKING

from peer.cli import UsageError
from peer.commands import add_target_argument

if TYPE_CHECKING:
    import numpy as np

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("guide", help="one guidance step: where the destination's target lies in I0")
    p.add_argument("--db", required=True, help="SOFA store (SQLite file from `havealook store build`)")
    p.add_argument("--initial", required=True, help="Bob's current view I0 (image file)")
    p.add_argument("--destination", required=True, help="Alice's view I_d (image file) or a store photo id")
    add_target_argument(p, "the destination")
    p.add_argument("--K", dest="K", default=None,
                   help="intrinsics of I0: fx,fy,cx,cy or 9 row-major numbers (gives rotation_deg)")
    p.add_argument("--out", default=None, metavar="IMAGE",
                   help="write the initial view with the overlay drawn to this image (.png, .jpg, ...)")
    p.add_argument("--json", action="store_true", help="last stdout line: the result as one JSON object")
    p.set_defaults(func=run)


def parse_target(s: str | tuple[float, float] | None) -> np.ndarray | None:
    """--target as given (the (x, y) of peer.commands.target_type, or its "X,Y" text) -> (2,) px."""
    import numpy as np  # here, not at the top: keeps `havealook --help` fast

    if s is None:
        return None
    if isinstance(s, str):
        try:
            from peer.commands import target_type

            s = target_type(s)
        except argparse.ArgumentTypeError as exc:
            raise UsageError(f"--target: {exc}") from None
    return np.array(s, float)


def parse_K(s: str | None) -> np.ndarray | None:
    """--K "fx,fy,cx,cy" or 9 row-major numbers -> (3, 3) intrinsics (px); UsageError otherwise."""
    import numpy as np  # here, not at the top: keeps `havealook --help` fast

    if s is None:
        return None
    try:
        v = [float(x) for x in s.split(",")]
    except ValueError:
        raise UsageError(f"--K must be fx,fy,cx,cy or 9 numbers, got {s!r}") from None
    if not np.all(np.isfinite(v)):
        raise UsageError(f"--K must be finite numbers, got {s!r}")
    if len(v) == 4:
        return np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]])
    if len(v) == 9:
        return np.array(v, float).reshape(3, 3)
    raise UsageError(f"--K must be fx,fy,cx,cy or 9 numbers, got {len(v)} numbers")


def check_out(out: str | None) -> None:
    """--out must name an image format OpenCV writes (checked before any work is done)."""
    import cv2  # here, not at the top: keeps `havealook --help` fast

    if out and not cv2.haveImageWriter(str(out)):
        raise UsageError(f"--out {out}: no image writer for {Path(out).suffix or 'a name without suffix'!r} "
                         "(use .png or .jpg)")


def check_target(target: np.ndarray | None, width: int, height: int) -> None:
    """The target pixel must lie in the destination photo (width x height px)."""
    if target is not None and not (0 <= target[0] <= width and 0 <= target[1] <= height):
        raise UsageError(f"--target {target[0]:g},{target[1]:g} lies outside the destination photo "
                         f"({width}x{height} px; 0,0 is its top-left corner)")


def draw_result(frame: np.ndarray, state, result) -> np.ndarray:
    """The overlay on a copy of the frame: peer.live's drawing of ``state`` (OverlayState), or a
    minimal one of ``result`` (StepResult) without a state."""
    if state is not None:
        from peer.live.overlay import draw_overlay  # here, not at the top: keeps `havealook --help` fast

        return draw_overlay(frame, state)
    return draw_minimal(frame, result)


def draw_minimal(frame: np.ndarray, result) -> np.ndarray:
    """Lines (inliers green, outliers red), a circle at the point or an arrow towards it."""
    import cv2  # here, not at the top: keeps `havealook --help` fast
    import numpy as np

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
    check_out(args.out)
    # heavy imports here, not at the top: they keep `havealook --help` fast
    import cv2

    from peer.features import extract_features, read_image, require_features
    from peer.guidance import GuidanceSession
    from sofa_store import Store

    frame = read_image(args.initial)
    store = Store(str(db))
    try:
        if Path(args.destination).is_file():
            destination = read_image(args.destination)
            check_target(target, destination.shape[1], destination.shape[0])
        elif args.destination in store.photo_ids():
            destination = args.destination
            f = store.features(destination)
            check_target(target, f.width, f.height)
        else:
            raise FileNotFoundError(f"destination is no image file and no store photo id: {args.destination}")
        try:
            session = GuidanceSession(store, frame, K, destination, target)
        except ValueError:
            # a featureless view fails deep inside the matching; say what is wrong with the input
            for what, img in (("--initial", frame), ("--destination", destination)):
                if not isinstance(img, str):
                    require_features(extract_features(img), f"{what} {getattr(args, what[2:])}")
            raise
        r = session.step_result
        state = session.overlay_state()
    finally:
        store.close()
    if args.out:
        img = draw_result(frame, state, r)
        try:
            ok = cv2.imwrite(str(args.out), img)
        except cv2.error as exc:
            raise OSError(f"cannot write overlay image {args.out}: {exc}") from None
        if not ok:
            raise OSError(f"cannot write overlay image: {args.out} (does its folder exist?)")
    d = r.to_json()
    d["setup_s"] = round(session.setup_s, 3)
    d["outcome"] = session.outcome  # "success" (confirmed), "unconfirmed", a failure, or None (go on)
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
