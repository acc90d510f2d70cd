"""The event scenario at scale (`havealook crowd`): N peer processes x M photos on loopback Zenoh.

Figures: time from the last photo published to every replica holding all N*M photos (received;
complete = stored, quantised and ranked in its store; agreeing = every replica has finished its
debounced rebuild and all have the same words and ranks fingerprint); latency from a look
request to each responder's first update ("accepted", sent before any compute) and to its first
guidance step, median and worst; answers, claimed successes, successes by ground truth (world
scenes) and false claims; peak memory per peer. The peers are started, asked and stopped by the
scenario harness (simulations.scenario; its observer is the bystander that asks). The real photo
sets are found by simulations.scenario.data.data_dir (--data DIR, $HAVEALOOK_DATA, ../shared/data).
Used by `havealook crowd` and simulations/bench/bench_net.py.

By default the responders are world seats (simulations.sources.WorldSource): cameras that turn,
held by simulated users who follow the overlay, judged by ground truth (P_T in the centre region of
the final view). An event's network: ``routers`` Zenoh routers with the peers as their clients
(simulations.routers), and venue Wi-Fi between each client and its router (``link``,
simulations.link_relay).

Memory, measured from outside each peer process (/proc/PID/status, MiB): ``peak_rss_mb_*`` is the
peer's own VmHWM (its peak resident set: private pages plus the shared libraries it maps, each
counted whole), read from its status file; ``memory_by_phase`` reads VmHWM, VmRSS, RssAnon
(private heap) and RssFile (mapped files, mostly shared libraries) of every peer at each phase's
end. World seats' cameras are rendered by one render service shared by the seats
(simulations.render_service: the simulator, not the phone), whose own peak is reported apart
(``simulator``); ``render_service=False`` renders in each peer as before.
"""

from __future__ import annotations

import contextlib
import os
import statistics
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import cv2

from peer.guidance.planner import NO_OVERLAP
from peer.net.launch import wait_until
from simulations.ground_truth import look_target
from simulations.link_relay import LinkConfig
from simulations.render_service import RenderService
from simulations.scenario import PeerSpec, Scenario, ScenarioConfig, ScenarioError
from simulations.scenario.data import photo_paths
from simulations.sources import seat_arguments, seat_indices
from simulations.world import make_world


def crowd_photos(n: int, size: tuple[int, int] = (480, 360), data: str | Path | None = None) -> list:
    """n overlapping crops (W x H) of the real photo sets (lund-door, herz-jesus-p25 in ``data``,
    see simulations.scenario.data.data_dir) at half size, deterministic."""
    paths = photo_paths("lund-door", data) + photo_paths("herz-jesus-p25", data)
    imgs = [cv2.resize(cv2.imread(str(p)), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA) for p in paths]
    w, h = size
    out = []
    k = 0
    while len(out) < n:
        img = imgs[k % len(imgs)]
        j = k // len(imgs)  # which crop of this photo
        H, W = img.shape[:2]
        fx, fy = [0.0, 1.0, 0.5, 0.0, 1.0, 0.5, 0.25, 0.75][j % 8], [0.0, 1.0, 0.5, 1.0, 0.0, 0.0, 0.5, 0.5][j % 8]
        x0, y0 = int(fx * max(W - w, 0)), int(fy * max(H - h, 0))
        out.append(img[y0 : y0 + h, x0 : x0 + w].copy())
        k += 1
    return out


def crowd_sources(
    n_peers: int, per_peer: int, wd: Path, scene: str | None, seed: int = 0, data: str | Path | None = None
) -> tuple[list[list[str]], list[list[str]]]:
    """`havealook peer` source arguments for each peer, and the ids of the photos each will share."""
    if scene is not None:
        n_world = make_world(scene, seed=seed).n_photos
        srcs, ids = [], []
        for i in range(n_peers):
            idx = seat_indices(n_world, i, n_peers, per_peer)
            if not idx:
                raise ValueError(f"scene {scene} has {n_world} photos: too few for {n_peers} peers")
            srcs.append(seat_arguments(scene, i, n_peers, seed, per_peer))
            ids.append([f"c{j:03d}" for j in idx])
        return srcs, ids
    photos = crowd_photos(n_peers * per_peer, data=data)
    srcs, ids = [], []
    for i in range(n_peers):
        d = wd / f"src{i:02d}"
        d.mkdir(parents=True, exist_ok=True)
        for j in range(per_peer):
            cv2.imwrite(str(d / f"ph{j:02d}.jpg"), photos[i * per_peer + j], [cv2.IMWRITE_JPEG_QUALITY, 90])
        srcs.append(["--photos", str(d)])
        ids.append([f"ph{j:02d}" for j in range(per_peer)])
    return srcs, ids


def count_outcomes(per_responder: list[dict]) -> dict:
    """Outcomes of every responder's answer (Look.answers() rows: "outcome", "claimed", "success"),
    counted apart: {"answers", "no_answer", "claimed" (outcome "success"), "successes_ground_truth"
    (P_T centred in the final view, whatever was said), "false_claims" (claimed, not true),
    "missed" (true, not claimed), "unjudged" (no ground truth), "unconfirmed", "no_overlap",
    "failures" (any other outcome), "by_outcome": {outcome: {"n", "true", "false", "unjudged"}}}.
    Any outcome string counts; a responder that did not answer is "no answer"."""
    out = {"answers": 0, "no_answer": 0, "claimed": 0, "successes_ground_truth": 0, "false_claims": 0,
           "missed": 0, "unjudged": 0, "unconfirmed": 0, "no_overlap": 0, "failures": 0}
    by: dict[str, dict[str, int]] = {}
    for a in per_responder:
        outcome = a.get("outcome")
        truth = a.get("success")  # True / False by ground truth, None: not judged
        row = by.setdefault(str(outcome) if outcome is not None else "no answer",
                            {"n": 0, "true": 0, "false": 0, "unjudged": 0})
        row["n"] += 1
        row["true" if truth is True else "false" if truth is False else "unjudged"] += 1
        if outcome is None:
            out["no_answer"] += 1
            continue
        out["answers"] += 1
        claimed = outcome == "success"
        out["claimed"] += claimed
        out["successes_ground_truth"] += truth is True
        out["false_claims"] += claimed and truth is False
        out["missed"] += (not claimed) and truth is True
        out["unjudged"] += truth is None
        if not claimed:
            key = "unconfirmed" if outcome == "unconfirmed" else "no_overlap" if outcome == NO_OVERLAP else "failures"
            out[key] += 1
    out["by_outcome"] = dict(sorted(by.items()))
    return out


def sum_rebuilds(statuses: list[dict]) -> dict | None:
    """The sum over peers of each status's "rebuilds" object ({"computed", "installed_shared",
    "published"}: counts of dictionary rebuilds, added to the status by the shared-rebuild work);
    None when no status has one (older peers), and a status without one adds nothing."""
    total: dict[str, int] = {}
    seen = 0
    for st in statuses:
        rb = st.get("rebuilds")
        if not isinstance(rb, dict):
            continue
        seen += 1
        for k, v in rb.items():
            if isinstance(v, int | float) and not isinstance(v, bool):
                total[k] = total.get(k, 0) + int(v)
    return dict(total, peers_reporting=seen) if seen else None


MEMORY_FIELDS = ("VmHWM", "VmRSS", "RssAnon", "RssFile")  # of /proc/PID/status, per phase


def process_memory_mb(pid: int) -> dict[str, float]:
    """VmHWM, VmRSS, RssAnon, RssFile of process ``pid`` (/proc/PID/status), MiB; {} when it is gone."""
    out: dict[str, float] = {}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            name = line.split(":", 1)[0]
            if name in MEMORY_FIELDS:
                out[name] = int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        return {}
    return out


def memory_phase(pids: list[int]) -> dict[str, float]:
    """Median over the processes of each MEMORY_FIELDS value, MiB ("VmHWM_max" too), and how many
    processes were read."""
    rows = [m for m in (process_memory_mb(p) for p in pids) if m]
    out: dict[str, float] = {"processes": float(len(rows))}
    for f in MEMORY_FIELDS:
        v = [r[f] for r in rows if f in r]
        if v:
            out[f"{f}_median"] = round(statistics.median(v), 1)
    hwm = [r["VmHWM"] for r in rows if "VmHWM" in r]
    if hwm:
        out["VmHWM_max"] = round(max(hwm), 1)
    return out


@contextlib.contextmanager
def _environment(extra: dict[str, str]) -> Iterator[None]:
    """os.environ with ``extra`` while the block runs (the peer processes started in it inherit it)."""
    old = {k: os.environ.get(k) for k in extra}
    os.environ.update(extra)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _world_target(world, own: list[str], start: int):
    """(photo id, P_T) for a look at a world peer's photo: from ``start`` on, its first photo whose
    centre sees one static surface (as the demo chooses Alice's photo), P_T the 3D point behind it."""
    order = own[start:] + own[:start]
    indices = [int(c[1:]) for c in order]
    j, target_X = look_target(world, indices)
    return order[indices.index(j)], target_X


def run_crowd(
    n_peers: int,
    per_peer: int,
    looks: int,
    max_features: int,
    wd: Path,
    timeout: float = 900.0,
    scene: str | None = None,
    seed: int = 0,
    say: Callable[[str], None] | None = None,
    data: str | Path | None = None,
    routers: int = 0,
    link: LinkConfig | None = None,
    look_timeout_s: float | None = None,
    render_service: bool = True,
) -> dict:
    """Start the crowd, wait for every replica, ask `looks` look requests, return the figures.

    scene None: folder peers with crops of the real photo sets (fixed views, one guidance step);
    scene given: world seats of that synthetic scene (simulated users turn their cameras; a seat
    shares at most its share of the scene's photos, so fewer than per_peer when the crowd is large).
    routers > 0: that many routers, the peers their clients (round robin); link: delay and loss
    between each client and its router (needs routers). look_timeout_s: how long one look's answers
    are awaited (default max(120, 20 s per peer)). render_service: world seats' cameras are
    rendered by one shared process (simulations.render_service) rather than in each peer.
    """
    say = say or (lambda _m: None)
    link = link or LinkConfig()
    sources, photo_ids = crowd_sources(n_peers, per_peer, wd, scene, seed, data)
    ids = [f"peer{i:02d}" for i in range(n_peers)]
    total = sum(len(x) for x in photo_ids)
    t_start = time.time()
    result: dict = {"peers": n_peers, "photos_per_peer": per_peer, "photos": total, "max_features": max_features,
                    "responders": "world seats (turning cameras, simulated users)" if scene is not None
                    else "photo folders (fixed views)", "scene": scene or "real",
                    "routers": routers, "link": link.describe() if routers else "mesh (no routers)"}
    # peers with --no-jpegs (ScenarioConfig.keep_jpegs False); the harness's observer is the seed and the asker
    cfg = ScenarioConfig(scene=scene or "park1", seed=seed, seats=n_peers, photos_per_seat=per_peer,
                         max_features=max_features,
                         look_timeout_s=look_timeout_s if look_timeout_s is not None else max(120.0, 20.0 * n_peers),
                         routers=routers, link_delay_ms=link.delay_ms, link_loss=link.loss,
                         link_stall_ms=link.stall_ms)
    service = RenderService(wd, warm=(scene, seed)) if scene is not None and render_service else None
    result["simulator"] = "render service (one process for every seat)" if service else (
        "in each peer" if scene is not None else "none (photo folders)")
    with contextlib.ExitStack() as stack:
        if service is not None:
            stack.callback(service.close)
            stack.enter_context(_environment(service.env()))
        sc = stack.enter_context(Scenario(wd, cfg, say=None, name="crowd"))
        procs = _run_scenario(sc, result, cfg, ids, sources, photo_ids, total, t_start, n_peers, looks, scene,
                              seed, timeout, routers, say)
        if service is not None:
            result["simulator_memory_mb"] = service.memory_mb()
    result["exit_codes"] = sorted({p.proc.returncode for p in procs})
    return result


def _run_scenario(sc: Scenario, result: dict, cfg: ScenarioConfig, ids: list[str], sources: list[list[str]],
                  photo_ids: list[list[str]], total: int, t_start: float, n_peers: int, looks: int,
                  scene: str | None, seed: int, timeout: float, routers: int, say: Callable[[str], None]) -> list:
    """run_crowd's body inside the running Scenario: fills ``result``; returns the peer processes."""
    mem: dict[str, dict] = {}
    result["memory_by_phase"] = mem
    for i, (pid, src) in enumerate(zip(ids, sources, strict=True)):
        sc.add(PeerSpec(pid, src, i if scene is not None else None, "world" if scene is not None else "photos"))
    procs = list(sc.procs.values())
    pids = [p.proc.pid for p in procs]
    where = f"clients of {routers} router(s)" if routers else "a mesh"
    say(f"{n_peers} peers started ({where}; link: {result['link']}); "
        f"waiting for every replica to hold all {total} photos ...")
    ok = wait_until(lambda: all(p.status() and p.status()["n_photos"] == total for p in procs), timeout, 0.5)
    mem["complete"] = memory_phase(pids)
    say("replicas complete" if ok else "replicas NOT complete within the timeout")
    if ok:  # the last publisher may hold every photo a moment before its status says it published
        wait_until(lambda: all((p.status() or {}).get("published_time") and (p.status() or {}).get(
            "last_ingest_time") for p in procs), 15.0, 0.2)
    sts = [p.status() or {} for p in procs]
    pub = [s.get("published_time") for s in sts]
    last_ing = [s.get("last_ingest_time") for s in sts]
    result["complete"] = ok
    result["replica_sizes"] = sorted({s.get("n_photos", 0) for s in sts})
    last_rcv = [s.get("last_receive_time") for s in sts]
    t_last_photo = max(pub) if ok and all(pub) else None
    if t_last_photo is not None and all(last_ing):
        result["startup_to_last_photo_s"] = t_last_photo - t_start
        # transport: every replica has received every feature set (own ones count as received)
        if all(last_rcv):
            result["last_photo_to_all_received_s"] = max(0.0, max(last_rcv) - t_last_photo)
        # complete: every replica has every photo stored (SQLite, committed), quantised into its
        # current dictionary and placed in its SOFA ranks, i.e. usable by guidance
        result["last_photo_to_all_replicas_s"] = max(last_ing) - t_last_photo
    # settled: every replica has rebuilt after its last photo (no rebuild running or due) and
    # all agree on the words and ranks (same fingerprint): what users eventually see
    if ok:
        say("waiting for every replica to finish its rebuild and agree ...")

        def states() -> list[dict]:
            return [(p.status() or {}).get("store_state", {}) for p in procs]

        def agreed() -> bool:
            st = states()
            return (
                all(x.get("photos") == total and x.get("unsettled") == 0 and not x.get("rebuilding") for x in st)
                and len({x.get("fingerprint") for x in st}) == 1
            )

        agree = wait_until(agreed, timeout, 0.5)
        st = states()
        result["agreed"] = agree
        result["fingerprints"] = len({x.get("fingerprint") for x in st})
        result["words"] = sorted({x.get("words", 0) for x in st})
        result["rebuilds_per_peer_median"] = statistics.median(x.get("rebuilds", 0) for x in st)
        builds = [x.get("last_build_s") for x in st if x.get("last_build_s") is not None]
        if builds:
            result["last_rebuild_s_median"] = statistics.median(builds)
        if agree and t_last_photo is not None:
            result["last_photo_to_all_agree_s"] = max(x["time"] for x in st) - t_last_photo
        mem["agreed"] = memory_phase(pids)
        say("replicas agree" if agree else "replicas do NOT agree within the timeout")
        sts = [p.status() or {} for p in procs]
    rss0 = [s.get("peak_rss_mb") or 0.0 for s in sts]
    result["peak_rss_mb_before_looks_median"] = statistics.median(rss0)
    result["ingest_errors"] = sum(s.get("counters", {}).get("ingest_errors", 0) for s in sts)
    # Look requests from the harness's observer (a bystander, no replica), one at a time.
    acc, step, answers, expected = [], [], 0, 0
    world = None if scene is None else make_world(scene, seed=seed)
    wait_until(lambda: len(sc.present()) >= n_peers, 30)
    for k in range(looks):
        i = (k * 7) % n_peers
        own = photo_ids[i]
        pid = own[(k * 3) % len(own)]
        if world is not None:
            pid, _ = _world_target(world, own, (k * 3) % len(own))
        say(f"look {k + 1}/{looks}: {ids[i]}.{pid}")
        lk = sc.look(ids[i], photo=pid)  # a world seat's photo: P_T behind its centre is the ground truth
        try:
            sc.wait("look_done", timeout_s=cfg.look_timeout_s)
        except ScenarioError:
            lk.handle.cancel("bench timeout")
        h = lk.handle
        # responders: every peer present but the photo's owner (its answer is not awaited)
        expected += len(lk.responders())
        acc += [v for who, v in h.first_update_s.items() if who != lk.owner]
        step += [v for who, v in h.first_step_s.items() if who != lk.owner]
        answers += len(set(h.done) - {lk.owner})
    mem["looks_done"] = memory_phase(pids)
    figures = sc.results()
    result["looks"] = looks
    result["answers"] = f"{answers}/{expected}"
    counts = count_outcomes(figures["per_responder"])
    # claimed (outcome "success"), by ground truth (world seats only) and false claims, kept apart
    result["claimed"] = counts["claimed"]
    if world is not None:
        result["successes_ground_truth"] = counts["successes_ground_truth"]
        result["false_claims"] = counts["false_claims"]
        result["missed"] = counts["missed"]
    for key in ("unconfirmed", "no_overlap", "failures", "no_answer"):
        result[key] = counts[key]
    result["outcomes"] = {k: v["n"] for k, v in counts["by_outcome"].items()}
    result["outcomes_by_truth"] = counts["by_outcome"]
    for name, v in (("first_update", acc), ("first_step", step)):
        if v:
            result[f"{name}_median_s"] = statistics.median(v)
            result[f"{name}_worst_s"] = max(v)
    time.sleep(1.0)  # one more status write with the peak memory after the looks
    time.sleep(5.0)  # the proportional set size is re-read every 5 s
    sts = [p.status() or {} for p in procs]
    rss = [s.get("peak_rss_mb") or 0.0 for s in sts]
    result["peak_rss_mb_median"] = statistics.median(rss)
    result["peak_rss_mb_max"] = max(rss)
    # RSS counts pages shared by several peers (libraries, Zenoh) in each; PSS splits them
    pss = [s.get("pss_mb") or 0.0 for s in sts]
    result["pss_mb_end_median"] = statistics.median(pss)
    result["pss_mb_end_sum"] = sum(pss)
    # rebuilds computed / installed from a shared one / published, summed over the peers (absent: None)
    result["rebuilds"] = sum_rebuilds(sts)
    if sc.relay is not None:
        result["link_stats"] = sc.relay.stats()
    return procs
