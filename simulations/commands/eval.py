"""`havealook eval`: the paper's Experiment 1 (Table 1) in the synthetic worlds, plus baselines.

    havealook eval [--scenes urban1,...,park3] [--pairs 12] [--seeds 0,1,2 | 0-4 | --seed S] [--photos N]
                   --out DIR [--json] [--baselines homography,sfm] [--real]

Progress goes to stderr; the report is DIR/report.md (Table 1, per-run rows, Figure-1 strips); with
several seeds each seed's runs go to DIR/seed<S>/ and DIR/report.md holds a table per seed and an
overall one (successes by ground truth, 95% Wilson intervals, claimed successes, false claims).
With --json the last stdout line is one JSON object with the same figures.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

# `havealook` loads this module for every command: run() imports the evaluation (worlds, guidance,
# stores, baselines) only when the command is chosen.

ALL_SCENES = "urban1,urban2,urban3,park1,park2,park3"


def _clean(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_clean(x) for x in v]
    return v


def _indices(text: str | None) -> tuple[int, ...] | None:
    if not text:
        return None
    try:
        return tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise ValueError(f"--only-pairs takes comma-separated pair numbers, got {text!r}") from None


def parse_seeds(text: str) -> tuple[int, ...]:
    """World seeds (non-negative) from "0,1,2", a range "0-4" (both ends included) or a mix "0-2,7";
    in the given order. Raises ValueError on anything else, an empty list or a repeated seed."""
    seeds: list[int] = []
    for part in (p.strip() for p in str(text).split(",")):
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if part and (m is None or (m.group(2) is not None and int(m.group(2)) < int(m.group(1)))):
            raise ValueError(f"--seeds takes seeds like 0,1,2 or a range 0-4, got {text!r}")
        if m:
            lo = int(m.group(1))
            seeds += range(lo, int(m.group(2) or lo) + 1)
    if not seeds:
        raise ValueError(f"--seeds is empty: {text!r}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds repeats a seed: {text!r}")
    return tuple(seeds)


def run(args) -> int:
    from simulations.baselines import append_report, run_baselines
    from simulations.evaluate import (
        EvalConfig,
        evaluate_seeds,
        false_claim_lines,
        seeds_summary,
        stderr_progress,
        summary_line,
        write_report,
    )
    from simulations.real_eval import evaluate_real
    from simulations.user import UserConfig
    from simulations.world import SCENES

    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    if not scenes:
        raise ValueError("--scenes is empty")
    if args.pairs < 1:
        raise ValueError(f"--pairs must be at least 1, got {args.pairs}")
    if args.photos is not None and args.photos < 10:
        raise ValueError(f"--photos must be at least 10, got {args.photos}")
    unknown = [s for s in scenes if s not in SCENES]
    if unknown:
        raise ValueError(f"unknown scene(s) {', '.join(unknown)}; known: {', '.join(SCENES)}")
    if args.seeds is not None and args.seed is not None:
        raise ValueError("give --seeds or --seed, not both")
    seeds = parse_seeds(args.seeds) if args.seeds is not None else (args.seed if args.seed is not None else 0,)
    baselines = [b for b in (args.baselines or "").split(",") if b]
    if len(seeds) > 1 and (baselines or args.skip_table):
        raise ValueError("--baselines and --skip-table run on one world seed: give a single --seed")
    out = Path(args.out)
    cfg = EvalConfig(n_pairs=args.pairs, seed=seeds[0], photos=args.photos,
                     user=UserConfig(max_captures=args.max_captures),
                     destination_as_image=args.destination_image, cache_dir=args.cache,
                     only_pairs=_indices(args.only_pairs), reuse_store=args.reuse_store)
    by_seed = {} if args.skip_table else evaluate_seeds(scenes, out, seeds, cfg, progress=stderr_progress)
    results = by_seed.get(seeds[0], [])
    report = out / ("extra.md" if args.skip_table else "report.md")
    summary = {"scenes": [{**r.summary(), "seed": seed} for seed, rs in by_seed.items() for r in rs],
               "report": str(report)}
    if by_seed:
        summary.update(seeds_summary(by_seed))
    if baselines:
        summary["baselines"] = run_baselines(scenes, out, cfg, baselines, progress=stderr_progress,
                                             subset_sizes=[int(v) for v in args.sfm_sizes.split(",") if v])
    if args.real:
        summary["real"] = evaluate_real(out=out / "real", progress=stderr_progress)
    if args.skip_table:
        out.mkdir(parents=True, exist_ok=True)
        report.write_text("# Baselines and real photos\n")
    elif len(seeds) == 1:
        write_report(results, out, cfg)
    if baselines or args.real:
        append_report(report, summary.get("baselines"), summary.get("real"))
    for s in summary["scenes"]:
        print(
            summary_line(f"{s['scene']} seed {s['seed']}", s)
            + f"; photos {s['photos']}, mean intermediate views {s['mean_intermediate_views']:.2f}, "
            f"guidance {s['guidance_seconds_mean']:.2f} s/run, dictionary {s['dictionary_seconds']:.1f} s"
        )
    if by_seed:
        if len(seeds) > 1:
            for s in summary["per_scene"]:
                print(summary_line(f"{s['scene']} over seeds {','.join(map(str, seeds))}", s))
        if len(summary["scenes"]) > 1:
            print(summary_line("overall", summary["overall"]))
        for line in false_claim_lines([p for rs in by_seed.values() for r in rs for p in r.pairs]):
            print(line)
    for name, rows in (summary.get("baselines") or {}).items():
        if name == "homography":
            ok = sum(r["success"] for r in rows)
            print(f"homography baseline: success {ok}/{len(rows)}")
        elif name == "sfm":
            for r in rows:
                if "sfm_success" in r and "ours_success" in r:
                    print(f"sfm {r['size']} photos: SfM {r['sfm_cpu_s']:.0f} s CPU, success {r['sfm_success']}/"
                          f"{r['pairs']}; ours {r['ours_cpu_s']:.0f} s CPU, success {r['ours_success']}/"
                          f"{r['pairs']}; ratio {r['ratio_cpu']:.1f}")
    if "real" in summary:
        print("real photos: " + ", ".join(f"{k} {v}" for k, v in summary["real"].items()))
    print(f"report: {report}")
    if args.json:
        print(json.dumps(_clean(summary), default=float))
    return 0


def register(sub) -> None:
    p = sub.add_parser("eval", help="Experiment 1 (paper Table 1) in the synthetic worlds")
    p.add_argument("--scenes", default=ALL_SCENES, help=f"comma-separated scenes (default {ALL_SCENES})")
    p.add_argument("--pairs", type=int, default=12, help="initial/destination pairs per scene (default 12)")
    p.add_argument("--seed", type=int, default=None, help="one world, pair and user seed (default 0)")
    p.add_argument("--seeds", default=None,
                   help="several world seeds: 0,1,2 or a range 0-4; each its own world, pairs and user")
    p.add_argument("--photos", type=int, default=None, help="use only the first N crowd photos (quick runs)")
    p.add_argument("--max-captures", type=int, default=8, help="captures per run before the user stops")
    p.add_argument("--destination-image", action="store_true",
                   help="pass I_d as an image (Alice's photo) rather than its store id")
    p.add_argument("--baselines", default="", help="also run baselines: homography,sfm (sfm needs pycolmap)")
    p.add_argument("--sfm-sizes", default="20,40,60,80,100,120", help="SfM subset sizes")
    p.add_argument("--skip-table", action="store_true",
                   help="skip Experiment 1 (baselines then use the store and pairs of an earlier run in OUT)")
    p.add_argument("--real", action="store_true", help="also the real-photo transfer error (herz-jesus-p25)")
    p.add_argument("--out", required=True, help="output folder (report.md, results.json, strips, cache)")
    p.add_argument("--cache", default=None, help="photo/feature cache folder (default OUT/cache)")
    p.add_argument("--json", action="store_true", help="last stdout line: one JSON object with the figures")
    p.add_argument("--only-pairs", default=None, help="run only these pair numbers, e.g. 1,5,11 (quick runs)")
    p.add_argument("--reuse-store", action="store_true",
                   help="reuse OUT/<scene>/store.sqlite of an earlier run of the same world code (no dictionary time)")
    p.set_defaults(func=run)
