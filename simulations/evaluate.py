"""The paper's Experiment 1 (section 5, Table 1) in the synthetic worlds.

Per scene: render the crowd's photos, extract their features (both cached on disk under the output
folder so reruns are fast), build the SOFA store from them (timed: the "dictionary time"), choose
the initial/destination pairs with ground truth (simulations.pairs) and run each pair in closed
loop with the simulated user (simulations.user). A run succeeds, as in the paper, when the true
projection of P_T falls in the centre region of the final view I^m (the region is defined once,
peer.config.OverlayConfig.centre_fraction: the central 20% of width and height) and the session
itself ended with success. Writes a Markdown report with a Table 1 and Figure-1 strips (PNG).
"""

from __future__ import annotations

import json
import logging
import shutil
import sqlite3
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from peer.config import OverlayConfig
from peer.guidance import GuidanceConfig, GuidanceSession
from peer.live.overlay import draw_overlay
from simulations.ground_truth import target_centred, target_offset
from simulations.pairs import Pair, PairConfig, choose_pairs, rotation_to_face
from simulations.photo_cache import PhotoCache, build_store, photo_id, reused_store, store_code_tag, world_code_tag
from simulations.rotating import RotatingCamera
from simulations.user import SimulatedUser, StepRecord, UserConfig, UserRun
from simulations.world import SCENES, make_world

log = logging.getLogger(__name__)

CENTRE_FRACTION = OverlayConfig().centre_fraction

# What a guidance run may raise on a pair the world makes hard (degenerate geometry, too few
# features, a store query on an odd view): the pair fails with the error's name, the others go on.
# Anything else is a bug of the runner and stops the evaluation.
GUIDANCE_ERRORS = (ValueError, ArithmeticError, LookupError, RuntimeError, TypeError, cv2.error, sqlite3.Error)


@dataclass(frozen=True)
class EvalConfig:
    n_pairs: int = 12  # pairs per scene (paper: 12)
    seed: int = 0  # world, pair and user seed
    photos: int | None = None  # use only the first N crowd photos of each scene (None = all)
    user: UserConfig = field(default_factory=UserConfig)  # the simulated user's behaviour
    pairs: PairConfig = field(default_factory=PairConfig)  # pair selection
    destination_as_image: bool = False  # pass I_d as an image (Alice's photo) instead of its store id
    strips: int = 3  # Figure-1 strips written per scene
    cache_dir: str | None = None  # rendered photos + features cache (None: OUT/cache); shareable between runs
    only_pairs: tuple[int, ...] | None = None  # run only these pair indices (quick runs on chosen pairs)
    reuse_store: bool = False  # keep OUT/<scene>/store.sqlite from an earlier run of the same world code


# --- results ---------------------------------------------------------------------------------


@dataclass
class PairResult:
    scene: str
    index: int
    rotation_deg: float  # rotation from I^0 to face P_T (ground truth)
    occluded: bool  # P_T hidden from Bob's seat
    outcome: str  # session outcome: "success" (its claim), any other string (no claim), the user's "budget"
    centred: bool  # ground truth: P_T in the centre region of the final view
    success: bool  # outcome == "success" and centred (the paper's success)
    intermediate_views: int  # views between I^0 and I^m
    captures: int  # views captured after I^0
    frames: int  # preview frames fed
    guidance_seconds: float  # guidance compute time (session start + every capture step)
    feed_seconds: float  # tracker + overlay transfer time over all preview frames
    final_offset: float  # |p_T - centre| / width in the final view (ground truth)
    statuses: list[str]  # StepResult.status of each view, I^0 first
    final_camera: dict = field(default_factory=dict)  # ground-truth camera of the final view (Camera.to_json)
    steps_detail: list[dict] = field(default_factory=list)  # per captured view: guidance diagnostics + truth
    guidance_cpu_seconds: float = 0.0  # process CPU of session start + every capture step (one thread)
    seed: int = 0  # the world seed of this run (world, pairs and user)
    false_claim: bool = False  # the session claimed success while P_T is not centred by ground truth

    @property
    def claimed(self) -> bool:
        """The session itself ended with ``success`` (whatever the ground truth says)."""
        return self.outcome == "success"

    def verdict(self) -> str:
        """One-line wording of the outcome: the session's claim beside the ground truth. Any outcome
        other than "success" (e.g. "unconfirmed", "budget", an error) is no claim and a failure."""
        if self.success:
            return "claimed success, centred by ground truth (success)"
        if self.false_claim:
            return "claimed success, NOT centred by ground truth (false claim)"
        return f"{self.outcome} (no claim), centred by ground truth: {'yes' if self.centred else 'no'} (failure)"

    def name(self) -> str:
        """The run's name in a summary: scene, world seed and pair number."""
        return f"{self.scene} seed {self.seed} pair {self.index}"


@dataclass
class SceneResult:
    scene: str
    photos: int  # photos in the store
    pairs: list[PairResult]
    dictionary_seconds: float  # store build: add all photos + rebuild (features cached apart)
    feature_seconds: float  # SIFT over the crowd photos (0 when all came from the cache)
    render_seconds: float  # rendering the crowd photos (0 when cached)

    @property
    def success_rate(self) -> float:
        return float(np.mean([p.success for p in self.pairs])) if self.pairs else float("nan")

    @property
    def mean_intermediate(self) -> float:
        ok = [p.intermediate_views for p in self.pairs if p.success]
        return float(np.mean(ok)) if ok else float("nan")

    @property
    def mean_guidance_seconds(self) -> float:
        return float(np.mean([p.guidance_seconds for p in self.pairs])) if self.pairs else float("nan")

    def summary(self) -> dict:
        return {
            "scene": self.scene,
            "photos": self.photos,
            "pairs": len(self.pairs),
            "successes": int(sum(p.success for p in self.pairs)),
            "success_rate": self.success_rate,
            "mean_intermediate_views": self.mean_intermediate,
            "mean_intermediate_views_all": float(np.mean([p.intermediate_views for p in self.pairs]))
            if self.pairs
            else float("nan"),
            "guidance_seconds_mean": self.mean_guidance_seconds,
            "guidance_seconds_median": float(np.median([p.guidance_seconds for p in self.pairs]))
            if self.pairs
            else float("nan"),
            "dictionary_seconds": self.dictionary_seconds,
            "feature_seconds": self.feature_seconds,
            "large_pairs": int(sum(p.rotation_deg > 100 for p in self.pairs)),
            "large_successes": int(sum(p.success for p in self.pairs if p.rotation_deg > 100)),
            "occluded_pairs": int(sum(p.occluded for p in self.pairs)),
            "occluded_successes": int(sum(p.success for p in self.pairs if p.occluded)),
            "outcomes": _count([p.outcome for p in self.pairs]),
            **_claims(aggregate(self.pairs)),
        }


# --- rates with intervals --------------------------------------------------------------------

Z95 = 1.959963984540054  # two-sided 95% quantile of the standard normal


def wilson_interval(successes: int, runs: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (lower, upper), both in [0, 1], of a success rate ``successes``/``runs``.

    ``z`` is the normal quantile (default: 95% two-sided). ``runs`` = 0 gives (0, 1): no evidence.
    Raises ValueError when the counts are not 0 <= successes <= runs.
    """
    if runs < 0 or successes < 0 or successes > runs:
        raise ValueError(f"need 0 <= successes <= runs, got {successes}/{runs}")
    if runs == 0:
        return 0.0, 1.0
    p = successes / runs
    z2 = z * z
    denom = 1.0 + z2 / runs
    centre = (p + z2 / (2 * runs)) / denom
    half = z / denom * np.sqrt(p * (1 - p) / runs + z2 / (4 * runs * runs))
    lo, hi = max(0.0, centre - half), min(1.0, centre + half)
    if successes == 0:
        lo = 0.0
    if successes == runs:
        hi = 1.0
    return float(lo), float(hi)


def _claims(agg: dict) -> dict:
    keys = ("claimed_successes", "false_claims", "false_claim_runs", "centred_unclaimed", "success_ci95")
    return {k: agg[k] for k in keys}


def _ci(ci) -> str:
    return f"[{ci[0]:.0%}, {ci[1]:.0%}]"


def aggregate(pairs: list[PairResult]) -> dict:
    """Figures of a set of runs: runs, successes by ground truth, claimed successes, false claims
    (claimed, not centred) and the runs that make them (names), runs centred by ground truth without a
    claim (e.g. "unconfirmed"), the count of each session outcome, the success rate (nan when no run)
    and its 95% Wilson interval [lower, upper]."""
    n = len(pairs)
    k = int(sum(p.success for p in pairs))
    return {
        "runs": n,
        "successes": k,
        "claimed_successes": int(sum(p.claimed for p in pairs)),
        "false_claims": int(sum(p.false_claim for p in pairs)),
        "false_claim_runs": [p.name() for p in pairs if p.false_claim],
        "centred_unclaimed": int(sum(p.centred and not p.claimed for p in pairs)),
        "outcomes": _count([p.outcome for p in pairs]),
        "success_rate": k / n if n else float("nan"),
        "success_ci95": list(wilson_interval(k, n)),
    }


def outcome_counts(outcomes: dict[str, int]) -> str:
    """"success 2, unconfirmed 1": each session outcome and its count, most frequent first."""
    return ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items(), key=lambda kv: (-kv[1], kv[0]))) or "none"


def summary_line(label: str, a: dict) -> str:
    """One summary line: successes by ground truth (rate, 95% interval) beside what the sessions claimed
    (claimed successes, false claims), the runs centred without a claim and every session outcome.
    ``a``: an evaluate.aggregate() dict (or a scene summary with "pairs" as its runs)."""
    runs = a.get("runs", a.get("pairs", 0))
    lo, hi = a["success_ci95"]
    rate = f"{a['successes'] / runs:.0%}" if runs else "-"
    return (f"{label}: success (ground truth) {a['successes']}/{runs} ({rate}, 95% interval {lo:.0%}-{hi:.0%}), "
            f"claimed success {a['claimed_successes']}, false claims {a['false_claims']}, centred without a "
            f"claim {a['centred_unclaimed']}; outcomes {outcome_counts(a['outcomes'])}")


def false_claim_lines(pairs: list[PairResult]) -> list[str]:
    """One line per false claim: the run's name and how far the target is from the centre (ground truth)."""
    return [f"false claim: {p.name()} (claimed success; by ground truth P_T is {_fmt(p.final_offset, 3)} of the "
            "width from the centre of the final view)" for p in pairs if p.false_claim]


def _count(xs: list[str]) -> dict:
    out: dict[str, int] = {}
    for x in xs:
        out[x] = out.get(x, 0) + 1
    return out


# --- one pair in closed loop -------------------------------------------------------------------


def run_pair(world, store, pair: Pair, dest_image: np.ndarray, config: EvalConfig,
             guidance_config=None) -> tuple[PairResult, UserRun]:
    """Pair in closed loop with the simulated user; the result is judged on ground truth."""
    gcfg = guidance_config if guidance_config is not None else GuidanceConfig()
    bob = RotatingCamera(world, pair.initial, seed=config.seed * 1000 + pair.index)
    dest = dest_image if config.destination_as_image else photo_id(pair.scene, pair.destination)

    cpu = [0.0]

    def make_session(frame):
        c0 = time.process_time()
        session = GuidanceSession(store, frame, pair.initial.K, dest, target=None, config=gcfg)
        cpu[0] += time.process_time() - c0
        return _CpuTimedSession(session, cpu)

    user = SimulatedUser(bob, config.user, seed=config.seed * 7919 + pair.index)
    try:
        run = user.run(make_session)
    except GUIDANCE_ERRORS as exc:  # a failure of this pair, reported by name
        log.warning("%s pair %d: guidance raised %r", pair.scene, pair.index, exc)
        run = UserRun(outcome=f"error:{type(exc).__name__}: {exc}")
        run.steps.append(StepRecord(bob.camera, run.outcome, False, None, 0.0, 0))
    final = run.final_camera
    X = pair.target_array
    centred = target_centred(final, X)
    res = PairResult(
        scene=pair.scene,
        index=pair.index,
        rotation_deg=pair.rotation_deg,
        occluded=pair.occluded,
        outcome=run.outcome,
        centred=centred,
        success=bool(run.outcome == "success" and centred),
        intermediate_views=run.intermediate_views,
        captures=max(len(run.steps) - 1, 0),
        frames=run.frames,
        guidance_seconds=run.guidance_seconds,
        feed_seconds=run.feed_seconds,
        final_offset=target_offset(final, X),
        statuses=[s.status for s in run.steps],
        final_camera=final.to_json(),
        steps_detail=[step_truth(s, X) for s in run.steps],
        guidance_cpu_seconds=cpu[0],
        seed=config.seed,
        false_claim=bool(run.outcome == "success" and not centred),
    )
    return res, run


class _CpuTimedSession:
    """A GuidanceSession whose capture() process CPU time is added to ``acc[0]``."""

    def __init__(self, session, acc: list[float]) -> None:
        self._s, self._acc = session, acc

    def capture(self, frame):
        c0 = time.process_time()
        try:
            return self._s.capture(frame)
        finally:
            self._acc[0] += time.process_time() - c0

    def __getattr__(self, name):
        return getattr(self._s, name)


def step_truth(step, X: np.ndarray) -> dict:
    """One captured view's guidance diagnostics beside the ground truth of P_T in that view:
    its pixel (the mirror pixel when behind), whether it is behind the camera, its angle from the
    view centre (degrees) and the guidance point's error in pixels (None unless both are in front)."""
    cam = step.camera
    px, z = cam.project(np.asarray(X, float).reshape(1, 3))
    d = dict(getattr(step, "detail", {}) or {})
    d["true_px"] = [float(v) for v in px[0]] if np.all(np.isfinite(px[0])) else None
    d["true_behind"] = bool(z[0] <= 0)
    d["true_angle_deg"] = rotation_to_face(cam, X)
    p = step.point
    d["error_px"] = (float(np.hypot(p[0] - px[0, 0], p[1] - px[0, 1]))
                     if p is not None and z[0] > 0 and not d.get("behind") and np.all(np.isfinite(px[0])) else None)
    return d


# --- figure strips ---------------------------------------------------------------------------


def _panel(img: np.ndarray | None, label: str, width: int) -> np.ndarray:
    if img is None:
        h = int(round(width * 9 / 16))
        p = np.full((h, width, 3), 40, np.uint8)
    else:
        s = width / img.shape[1]
        p = cv2.resize(img, (width, int(round(img.shape[0] * s))), interpolation=cv2.INTER_AREA)
    bar = np.full((24, width, 3), 255, np.uint8)
    cv2.putText(bar, label, (6, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([p, bar])


def mark_target(img: np.ndarray, xy: tuple[float, float]) -> np.ndarray:
    """A copy of img (BGR) with the target pixel xy circled and crossed (red on white, visible on any scene)."""
    out = img.copy()
    r = max(8, int(round(0.03 * img.shape[1])))
    c = (int(round(xy[0])), int(round(xy[1])))
    for colour, th in (((255, 255, 255), max(3, r // 3)), ((0, 0, 255), max(2, r // 6))):
        cv2.circle(out, c, r, colour, th, cv2.LINE_AA)
        cv2.line(out, (c[0] - 2 * r, c[1]), (c[0] - r // 2, c[1]), colour, th, cv2.LINE_AA)
        cv2.line(out, (c[0] + r // 2, c[1]), (c[0] + 2 * r, c[1]), colour, th, cv2.LINE_AA)
        cv2.line(out, (c[0], c[1] - 2 * r), (c[0], c[1] - r // 2), colour, th, cv2.LINE_AA)
        cv2.line(out, (c[0], c[1] + r // 2), (c[0], c[1] + 2 * r), colour, th, cv2.LINE_AA)
    return out


def strip_of(panels: list[tuple[np.ndarray | None, str]], width: int = 320) -> np.ndarray:
    """Panels (BGR image or None, label) side by side, each ``width`` px wide with its label under it;
    a missing image is a dark panel (callers leave out the panels they have nothing for)."""
    ps = [_panel(img, label, width) for img, label in panels]
    h = max(p.shape[0] for p in ps)
    ps = [np.vstack([p, np.full((h - p.shape[0], width, 3), 255, np.uint8)]) for p in ps]
    gap = np.full((h, 4, 3), 255, np.uint8)
    out = ps[0]
    for p in ps[1:]:
        out = np.hstack([out, gap, p])
    return out


def figure_strip(run: UserRun, dest_image: np.ndarray, width: int = 320,
                 target: tuple[float, float] | None = None) -> np.ndarray:
    """Figure 1 of the paper: I^0, I^0 + interface, I^1 + interface, I^m, I_d side by side, with the
    target (pixel x, y of I_d; default its centre) marked in I_d. A run that ended at I^0 (success
    at step 0) has no I^1: its panel is left out rather than drawn blank."""
    def drawn(pair):
        if pair is None:
            return None
        frame, state = pair
        return draw_overlay(frame, state) if state is not None else frame

    h_d, w_d = dest_image.shape[:2]
    xy = target if target is not None else (w_d / 2.0, h_d / 2.0)
    panels: list[tuple[np.ndarray | None, str]] = [(run.images.get("I0"), "I^0"),
                                                   (drawn(run.first_overlay), "I^0 + interface")]
    second = drawn(run.second_overlay) if run.second_overlay is not None else run.images.get("I1")
    if second is not None:
        panels.append((second, "I^1 + interface" if run.second_overlay is not None else "I^1"))
    panels += [(run.images.get("Im"), "I^m"), (mark_target(dest_image, xy), "I_d (target marked)")]
    return strip_of(panels, width)


# --- a scene and the report ------------------------------------------------------------------


def evaluate_scene(scene: str, out: Path, config: EvalConfig = EvalConfig(), progress=None,
                   guidance_config=None) -> SceneResult:
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}; known: {', '.join(SCENES)}")
    say = progress or (lambda msg: None)
    out = Path(out)
    world = make_world(scene, seed=config.seed)
    n_all = len(world.crowd_cameras())
    n = min(config.photos, n_all) if config.photos else n_all
    cache = PhotoCache(Path(config.cache_dir) if config.cache_dir else out / "cache", world, scene, config.seed)
    say(f"{scene}: {n} photos (render + features, cached)")
    scene_dir = out / scene
    scene_dir.mkdir(parents=True, exist_ok=True)
    store = reused_store(scene_dir, n) if config.reuse_store else None
    if store is None:
        store, dict_s = build_store(cache, scene, n, scene_dir / "store.sqlite", progress=say)
        say(f"{scene}: store built in {dict_s:.1f} s; choosing {config.n_pairs} pairs")
    else:
        dict_s = float("nan")  # not measured: the dictionary of an earlier run
        say(f"{scene}: reusing the store of an earlier run in {scene_dir}")
    pcfg = replace(config.pairs, n_pairs=config.n_pairs)
    pairs = choose_pairs(world, scene, seed=config.seed, config=pcfg, n_photos=n)
    (scene_dir / "pairs.json").write_text(json.dumps([p.to_json() for p in pairs], indent=1))
    # The world code these pairs and this store belong to: later runs (baselines) must match it.
    (scene_dir / "world_tag.txt").write_text(world_code_tag() + "\n")
    (scene_dir / "store_tag.txt").write_text(store_code_tag() + "\n")
    if config.only_pairs is not None:
        bad = sorted(set(config.only_pairs) - {p.index for p in pairs})
        if bad:
            raise ValueError(f"{scene}: no pair(s) {bad}; pairs are 0..{len(pairs) - 1}")
        pairs = [p for p in pairs if p.index in set(config.only_pairs)]
    results = []
    try:
        for pair in pairs:
            dest_img, _ = cache.image(pair.destination)
            res, run = run_pair(world, store, pair, dest_img, config, guidance_config)
            results.append(res)
            say(
                f"{scene} pair {pair.index}: rot {pair.rotation_deg:.0f} deg"
                f"{' occluded' if pair.occluded else ''} (seed {config.seed}) -> {res.verdict()}, "
                f"views {res.intermediate_views}, {res.guidance_seconds:.1f} s; statuses {res.statuses}"
            )
            if pair.index < config.strips:
                try:
                    strip = figure_strip(run, dest_img)
                    cv2.imwrite(str(scene_dir / f"strip_{pair.index:02d}.png"), strip)
                except (cv2.error, ValueError, LookupError, OSError) as exc:  # the figure must not lose the row
                    log.warning("%s pair %d: strip failed: %r", scene, pair.index, exc)
                    say(f"{scene} pair {pair.index}: strip failed: {exc}")
    finally:
        store.close()
    return SceneResult(scene, n, results, dict_s, cache.feature_seconds, cache.render_seconds)


def _fmt(v: float, nd: int = 2) -> str:
    return "-" if v is None or not np.isfinite(v) else f"{v:.{nd}f}"


def write_report(results: list[SceneResult], out: Path, config: EvalConfig) -> Path:
    """report.md (Table 1 + per-pair rows + strips) and results.json in out."""
    out = Path(out)
    lines = [
        "# Experiment 1 in simulation (paper Table 1)",
        "",
        f"Seed {config.seed}; {config.n_pairs} pairs per scene; success = the session ended with success "
        f"and the true projection of P_T lies in the centre region of the final view I^m: the central "
        f"{CENTRE_FRACTION:.0%} of width and height (|x - W/2| <= {CENTRE_FRACTION / 2:.0%} W, "
        f"|y - H/2| <= {CENTRE_FRACTION / 2:.0%} H; peer.config.OverlayConfig).",
        "Intermediate views are counted over successful runs (views between I^0 and I^m). Guidance "
        "compute time is the sum of the session's step times per run (features of the view, F of the "
        "supporting set, transfer, planner), without the user's turning or the preview tracker. Dictionary "
        "time is the store build (add every photo + rebuild) from cached features.",
        "",
        "Claimed success: the session ended with success; a false claim is a claimed success whose "
        "target is not centred by ground truth (counted as a failure).",
        "",
        "| scene | photos | success (ground truth) | 95% interval | claimed success | false claims "
        "| mean intermediate views | guidance compute time (s) | dictionary time (s) | > 100 deg ok | occluded ok |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in results:
        s = r.summary()
        lines.append(
            f"| {r.scene} | {r.photos} | {s['successes']}/{s['pairs']} ({s['success_rate']:.0%}) "
            f"| {_ci(s['success_ci95'])} | {s['claimed_successes']} | {s['false_claims']} "
            f"| {_fmt(s['mean_intermediate_views'])} | {_fmt(s['guidance_seconds_mean'])} "
            f"| {_fmt(r.dictionary_seconds, 1)} | {s['large_successes']}/{s['large_pairs']} "
            f"| {s['occluded_successes']}/{s['occluded_pairs']} |"
        )
    lines += ["", "Session outcomes (anything but success is no claim): "
              + "; ".join(f"{r.scene} {outcome_counts(r.summary()['outcomes'])}" for r in results) + "."]
    named = [line for r in results for line in false_claim_lines(r.pairs)]
    lines += ["", *(f"- {line}" for line in named)] if named else []
    lines += ["", "## Runs", "",
              "| scene | pair | rotation (deg) | occluded | session outcome | P_T centred (ground truth) "
              "| success (ground truth) | false claim | views | final offset (share of W) | guidance (s) | statuses |",
              "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        for p in r.pairs:
            lines.append(
                f"| {p.scene} | {p.index} | {p.rotation_deg:.0f} | {'yes' if p.occluded else ''} "
                f"| {p.outcome} | {'yes' if p.centred else 'no'} | {'yes' if p.success else 'no'} "
                f"| {'FALSE CLAIM' if p.false_claim else ''} | {p.intermediate_views} "
                f"| {_fmt(p.final_offset, 3)} | {p.guidance_seconds:.2f} "
                f"| {' > '.join(p.statuses)} |"
            )
    lines += ["", "## Figure strips (I^0, I^0 + interface, I^1 + interface, I^m, I_d)", ""]
    for r in results:
        for f in sorted((out / r.scene).glob("strip_*.png")):
            lines.append(f"![{r.scene} {f.stem}]({r.scene}/{f.name})")
            lines.append("")
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    (out / "results.json").write_text(
        json.dumps(
            {
                "config": {"seed": config.seed, "n_pairs": config.n_pairs, "photos": config.photos,
                           "centre_fraction": CENTRE_FRACTION, "user": asdict(config.user)},
                "scenes": [
                    {**r.summary(), "pairs_detail": [asdict(p) for p in r.pairs]} for r in results
                ],
            },
            indent=1,
            default=float,
        )
    )
    return report


def evaluate(scenes: list[str], out: Path, config: EvalConfig = EvalConfig(), progress=None,
             guidance_config=None) -> list[SceneResult]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for scene in scenes:
        results.append(evaluate_scene(scene, out, config, progress, guidance_config))
        write_report(results, out, config)  # after each scene: a long run leaves partial results
    return results


def stderr_progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def remove_cache(out: Path) -> None:
    shutil.rmtree(Path(out) / "cache", ignore_errors=True)


# --- several world seeds ---------------------------------------------------------------------


def seed_dir(out: Path, seed: int, seeds: tuple[int, ...]) -> Path:
    """Folder of one seed's runs: OUT itself for a single seed (as before), OUT/seed<S> otherwise."""
    return Path(out) if len(seeds) == 1 else Path(out) / f"seed{seed}"


def evaluate_seeds(scenes: list[str], out: Path, seeds: tuple[int, ...], config: EvalConfig = EvalConfig(),
                   progress=None, guidance_config=None) -> dict[int, list[SceneResult]]:
    """Every scene on each world seed (its own world, pairs and user); {seed: [SceneResult per scene]}.

    One seed writes OUT/report.md exactly as evaluate(); several seeds run into OUT/seed<S>/ (each
    with its own report.md and results.json), share one photo/feature cache (config.cache_dir, else
    OUT/cache; entries are per scene and seed) and write the combined OUT/report.md and
    OUT/results.json (write_seeds_report) after each seed.
    """
    if not seeds:
        raise ValueError("no seeds given")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds repeat: {list(seeds)}")
    out = Path(out)
    cache = config.cache_dir or str(out / "cache")
    by_seed: dict[int, list[SceneResult]] = {}
    for seed in seeds:
        cfg = replace(config, seed=seed, cache_dir=cache if len(seeds) > 1 else config.cache_dir)
        by_seed[seed] = evaluate(scenes, seed_dir(out, seed, seeds), cfg, progress, guidance_config)
        if len(seeds) > 1:
            write_seeds_report(by_seed, out, config)
    return by_seed


def seeds_summary(by_seed: dict[int, list[SceneResult]]) -> dict:
    """Figures over seeds: per seed (each scene's summary + the seed's overall aggregate), per scene over
    all seeds (aggregate + per-seed aggregates) and overall (aggregate of every run). See aggregate()."""
    scenes: list[str] = []
    for results in by_seed.values():
        scenes += [r.scene for r in results if r.scene not in scenes]
    per_seed = [
        {"seed": seed, "scenes": [{**r.summary(), "seed": seed} for r in results],
         "overall": aggregate([p for r in results for p in r.pairs])}
        for seed, results in by_seed.items()
    ]
    per_scene = []
    for scene in scenes:
        runs = {seed: [p for r in results if r.scene == scene for p in r.pairs] for seed, results in by_seed.items()}
        per_scene.append({"scene": scene, **aggregate([p for ps in runs.values() for p in ps]),
                          "per_seed": {str(seed): aggregate(ps) for seed, ps in runs.items()}})
    everything = [p for results in by_seed.values() for r in results for p in r.pairs]
    return {"seeds": list(by_seed), "per_seed": per_seed, "per_scene": per_scene, "overall": aggregate(everything)}


def _agg_cells(a: dict) -> str:
    rate = "-" if not a["runs"] else f"{a['success_rate']:.0%}"
    return (f"{a['successes']}/{a['runs']} ({rate}) | {_ci(a['success_ci95'])} | {a['claimed_successes']} "
            f"| {a['false_claims']}")


def write_seeds_report(by_seed: dict[int, list[SceneResult]], out: Path, config: EvalConfig) -> Path:
    """OUT/report.md with a table per seed and an overall table (per scene over all seeds + all runs),
    and OUT/results.json holding seeds_summary(); each seed's runs are in OUT/seed<S>/report.md."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summ = seeds_summary(by_seed)
    head = "| scene | success (ground truth) | 95% interval | claimed success | false claims |"
    rule = "| --- | --- | --- | --- | --- |"
    lines = [
        "# Experiment 1 in simulation (paper Table 1) over world seeds",
        "",
        f"Seeds {', '.join(str(s) for s in by_seed)}; {config.n_pairs} pairs per scene and seed; each seed is "
        "its own world, pairs and simulated user. Success (ground truth): the session ended with success and "
        f"the true projection of P_T lies in the central {CENTRE_FRACTION:.0%} of width and height of the "
        "final view. Claimed success: the session ended with success; a false claim is a claimed success "
        "whose target is not centred by ground truth. Intervals: 95% Wilson score intervals.",
        "",
    ]
    for block in summ["per_seed"]:
        seed = block["seed"]
        lines += [f"## Seed {seed} (runs: [seed{seed}/report.md](seed{seed}/report.md))", "",
                  "| scene | photos | success (ground truth) | 95% interval | claimed success | false claims "
                  "| mean intermediate views |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for s in block["scenes"]:
            a = {**s, "runs": s["pairs"]}
            lines.append(f"| {s['scene']} | {s['photos']} | {_agg_cells(a)} | {_fmt(s['mean_intermediate_views'])} |")
        lines += [f"| all | | {_agg_cells(block['overall'])} | |", ""]
    lines += ["## Overall (every seed)", "", head, rule]
    for s in summ["per_scene"]:
        lines.append(f"| {s['scene']} | {_agg_cells(s)} |")
    lines += [f"| all | {_agg_cells(summ['overall'])} |", ""]
    outcomes = outcome_counts(summ["overall"]["outcomes"])
    lines += [f"Session outcomes (anything but success is no claim): {outcomes}.", ""]
    named = [line for results in by_seed.values() for r in results for line in false_claim_lines(r.pairs)]
    lines += [*(f"- {line}" for line in named), ""] if named else []
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    (out / "results.json").write_text(json.dumps(
        {"config": {"seeds": list(by_seed), "n_pairs": config.n_pairs, "photos": config.photos,
                    "centre_fraction": CENTRE_FRACTION, "user": asdict(config.user)}, **summ},
        indent=1, default=float))
    return report
