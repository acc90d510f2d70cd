"""Where a responder's first guidance step goes: the session's setup phases and the step's.

    python -m simulations.bench.bench_first_step --db STORE.sqlite --look peer00.ph00 FRAME.jpg ...

Opens a copy of a crowd peer's store (``havealook crowd --out DIR`` keeps them; the store is only
read) and builds one GuidanceSession per Bob frame for the look, as a responder does, with every
phase timed (wall and process CPU seconds, one BLAS thread as every peer sets): the setup
(quantising I_d, locating the target and carrying it along shared words, the SOFA ranks, the
word-hop graph, the planner) and the first step (features of Bob's view, linking and transfer,
the carry-on to the photos it overlaps, the claim's confirmation). ``--shared`` also builds the
setup once and installs it for every frame (peer.guidance.shared_setup), timing the install and
the step, and checks that the steps are identical to the local ones.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as peer/__init__.py: before numpy is imported

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

from peer.config import GuidanceConfig  # noqa: E402
from peer.features import read_image  # noqa: E402
from peer.guidance import planner as planner_mod  # noqa: E402
from peer.guidance import session as session_mod  # noqa: E402
from peer.guidance import target as target_mod  # noqa: E402
from peer.guidance.photos import SessionPhotos  # noqa: E402
from peer.guidance.planner import StepPlanner  # noqa: E402
from sofa_store import Store  # noqa: E402


class Timers:
    """Inclusive wall / CPU seconds per label, the label prefixed by the phase ("setup" / "step")."""

    def __init__(self) -> None:
        self.phase = "setup"
        self.wall: dict[str, float] = defaultdict(float)
        self.cpu: dict[str, float] = defaultdict(float)
        self._depth: dict[str, int] = defaultdict(int)

    def wrap(self, owner, name: str, label: str) -> None:
        fn = getattr(owner, name)

        def timed(*a, **kw):
            key = f"{self.phase}.{label}"
            self._depth[key] += 1
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                return fn(*a, **kw)
            finally:
                self._depth[key] -= 1
                if self._depth[key] == 0:  # a recursive call is counted once
                    self.wall[key] += time.perf_counter() - t0
                    self.cpu[key] += time.process_time() - c0

        setattr(owner, name, timed)

    def take(self) -> dict[str, tuple[float, float]]:
        out = {k: (self.wall[k], self.cpu[k]) for k in sorted(self.wall)}
        self.wall.clear()
        self.cpu.clear()
        self.phase = "setup"
        return out


def instrument(t: Timers) -> None:
    """Wrap the phases in the modules the session calls them from."""
    orig_capture = session_mod.GuidanceSession.capture

    def capture(self, *a, **kw):
        t.phase = "step"
        return orig_capture(self, *a, **kw)

    session_mod.GuidanceSession.capture = capture
    t.wrap(SessionPhotos, "quantize", "quantize")
    t.wrap(SessionPhotos, "shared_graph", "shared_graph")
    t.wrap(SessionPhotos, "features", "photo_features")
    t.wrap(SessionPhotos, "photo_pair", "photo_pair_F")
    t.wrap(SessionPhotos, "overlap_order", "overlap_order")
    t.wrap(session_mod.GuidanceSession, "_locate_target", "locate_carry")
    t.wrap(session_mod.GuidanceSession, "_word_pairs", "word_pairs")
    t.wrap(session_mod, "carry_targets", "carry_targets")
    t.wrap(target_mod.TargetCarrier, "extend", "carrier_extend")
    t.wrap(session_mod, "target_ranks", "target_ranks")
    t.wrap(session_mod, "word_hops", "word_hops")
    t.wrap(session_mod, "photo_hops", "photo_hops")
    t.wrap(session_mod, "StepPlanner", "planner_init")
    t.wrap(session_mod, "extract_features", "view_features")
    t.wrap(StepPlanner, "step", "planner_step")
    t.wrap(planner_mod, "link_view", "link_view")
    t.wrap(planner_mod, "transfer_supported", "transfer")
    t.wrap(session_mod.GuidanceSession, "_carry_on", "carry_on")
    t.wrap(session_mod.GuidanceSession, "_claim", "claim_confirm")
    t.wrap(session_mod.GuidanceSession, "_carried", "carried")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--db", required=True)
    ap.add_argument("--look", required=True, help="global id of I_d")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--shared", action="store_true", help="also: the setup built once, installed per frame")
    ap.add_argument("frames", nargs="+")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench_first_step_"))
    try:
        db = tmp / "store.sqlite"
        shutil.copy(args.db, db)
        store = Store(str(db))
        view = store.snapshot()
        cfg = GuidanceConfig()
        t = Timers()
        instrument(t)
        rows = []
        shared = None
        if args.shared:
            from peer.guidance.shared_setup import decode_setup, encode_setup, export_setup  # not in older trees

            w0, c0 = time.perf_counter(), time.process_time()
            built = session_mod.GuidanceSession(view, None, None, args.look, target=None, config=cfg)
            data = encode_setup(export_setup(built))
            print(f"setup built once: {time.perf_counter() - w0:.2f} s wall, {time.process_time() - c0:.2f} s CPU, "
                  f"{len(data)} bytes")
            t.take()
        for fpath in args.frames:
            frame = read_image(fpath)
            for mode in ("local", "shared") if args.shared else ("local",):
                if mode == "shared":
                    shared = decode_setup(data, 1 << 24)
                w0, c0 = time.perf_counter(), time.process_time()
                s = session_mod.GuidanceSession(view, frame, None, args.look, target=None, config=cfg,
                                                setup=shared if mode == "shared" else None)
                total = (time.perf_counter() - w0, time.process_time() - c0)
                r = s.step_result
                drop = {"step_s", "setup_s"}
                rows.append({"frame": fpath, "mode": mode, "total": total, "setup_s": s.setup_s, "status": r.status,
                             "outcome": s.outcome, "setup_photos": s.setup_photos, "phases": t.take(),
                             "answer": {k: v for k, v in r.to_json().items() if k not in drop}})
        store.close()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        print(json.dumps(rows))
        return
    for mode in sorted({r["mode"] for r in rows}):
        report(args.look, [r for r in rows if r["mode"] == mode], mode)
    if args.shared:
        same = [a["answer"] == b["answer"] for a, b in zip(rows[0::2], rows[1::2], strict=True)]
        print(f"shared vs local first steps identical: {sum(same)}/{len(same)}")


def report(look: str, rows: list[dict], mode: str) -> None:
    keys = sorted({k for r in rows for k in r["phases"]})
    print(f"{mode}: {len(rows)} sessions for {look}: total wall median "
          f"{statistics.median(r['total'][0] for r in rows):.2f} s, "
          f"CPU {statistics.median(r['total'][1] for r in rows):.2f} s; "
          f"setup median {statistics.median(r['setup_s'] for r in rows):.2f} s")
    for k in keys:
        ws = [r["phases"].get(k, (0.0, 0.0))[0] for r in rows]
        cs = [r["phases"].get(k, (0.0, 0.0))[1] for r in rows]
        print(f"  {k:28s} wall median {statistics.median(ws):7.3f} max {max(ws):7.3f}   "
              f"CPU median {statistics.median(cs):7.3f}")
    for r in rows:
        print(f"  {Path(r['frame']).parent.name}/{Path(r['frame']).name}: {r['status']} outcome={r['outcome']} "
              f"setup {r['setup_s']:.2f} s, total {r['total'][0]:.2f} s, setup photos {r['setup_photos']}")


if __name__ == "__main__":
    main()
