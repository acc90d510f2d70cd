"""Scenario: N `havealook peer` processes on loopback Zenoh, driven from this process.

    with Scenario(tmp_path, ScenarioConfig(scene="park1")) as s:
        s.start_world_peers(["alice", "bob", "carol", "dan", "eve"], seats=6)
        s.wait("complete")
        look = s.look("alice")                       # "have a look" at alice's photo
        s.wait("first_step:bob"); s.kill("bob")      # a fault at an event
        s.join("frank", seat=5)                      # a late joiner
        s.wait("look_done"); s.wait("agree")
        r = s.results()                              # ground truth: successes, false claims, timings

The harness process holds the seed (a bystander Peer without a replica listening on a free
loopback port): every peer connects to it, so any peer may die without cutting the others off.
With ScenarioConfig(observer=False) there is no such member (a test that must see only its own
peers in the session): the first peer started listens on the seed endpoint and the others
connect to it; looks are then asked by a peer of the test's own (``look(..., asker=p)``).
In-process peers (``Scenario.local``: Peer objects in this process, for a source object or
configurations of the test's own) join the same session and count in every condition.
A look is asked by the harness about one peer's photo; the photo's owner is not counted among
the responders. Each world seat's guidance is judged against the world's ground truth
(simulations.ground_truth.score_final_view). Every process is stopped on leaving the block, on
an exception, at exit and on SIGINT / SIGTERM (simulations.scenario.processes).
"""

from __future__ import annotations

import json
import logging
import os
import secrets
import signal
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from peer.net.launch import PeerProcess, start_peer
from peer.net.look_handle import LookHandle
from peer.net.node import Peer
from peer.net.secret import SECRET_ENV
from peer.net.zenoh_config import free_port, make_config
from protocol import GuidanceDone
from simulations.ground_truth import look_target, score_final_view
from simulations.link_relay import LinkConfig, RelayProcess, start_relay
from simulations.routers import RouterProcess, start_routers, stop_routers
from simulations.scenario import processes
from simulations.scenario.config import ScenarioConfig
from simulations.scenario.data import photo_paths, real_photos, write_folder
from simulations.scenario.local import LocalPeer
from simulations.sources import seat_arguments, seat_indices
from simulations.world import make_world

log = logging.getLogger("havealook.scenario")

CONDITIONS = ("complete", "agree", "look_done", "quiet", "present:<peer>", "left:<peer>", "first_step[:<peer>]",
              "done[:<peer>]", "accepted[:<peer>]", "t>=<seconds>")


class ScenarioError(RuntimeError):
    """A scenario could not go on (a wait timed out, a peer died early, a bad step)."""


@dataclass
class Event:
    t: float  # seconds since the scenario started
    kind: str  # start, join, kill, pause, resume, restart, leave, hostile, look, accepted, first_step, done, ...
    peer: str = ""  # the peer it concerns ("" for the whole scenario)
    detail: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"t": round(self.t, 2), "kind": self.kind, "peer": self.peer, "detail": self.detail}


@dataclass
class PeerSpec:
    """How to (re)start one peer: its id and its `havealook peer` source arguments."""

    peer_id: str
    source_args: list[str]
    seat: int | None = None  # world seat (None: a photo folder)
    kind: str = "world"  # world | photos | real


@dataclass
class Look:
    """One look request asked by the harness about ``photo_id`` (owner's photo), with ground truth."""

    handle: LookHandle
    owner: str
    photo_id: str
    target_X: np.ndarray | None  # P_T in world coordinates (world peers), else None
    t_asked: float  # scenario time of the put
    seen: dict[str, set[str]] = field(default_factory=dict)  # event kind -> responders already recorded
    t_finished: float | None = None
    gone: set[str] = field(default_factory=set)  # responders seen absent since the look (not awaited)

    def pending(self) -> set[str]:
        """Responders still awaited: expected, not done, never seen absent since the look (one that
        left, even if it is back, restarted or resumed after its lease ran out, never got it)."""
        return self.handle.pending() - self.gone - {self.owner} - set(self.handle.done)

    def responders(self) -> set[str]:
        return set(self.handle.expected) - {self.owner}

    def answers(self) -> list[dict[str, Any]]:
        """Per responder (except the owner): outcome, claimed success, ground truth, first update."""
        out = []
        for who in sorted(self.responders() | (set(self.handle.done) - {self.owner})):
            d: GuidanceDone | None = self.handle.done.get(who)
            truth, off = None, None
            if d is not None and self.target_X is not None:
                report = _report(d.detail)
                if report:
                    truth, off = score_final_view(self.target_X, report)
            out.append({
                "peer": who,
                "answered": d is not None,
                "outcome": None if d is None else d.outcome,
                "steps": None if d is None else d.steps,
                "claimed": bool(d is not None and d.success),
                "success": truth,  # ground truth (None: no ground truth for this responder)
                "offset": off,
                "first_update_s": self.handle.first_update_s.get(who),
                "first_step_s": self.handle.first_step_s.get(who),
            })
        return out


def _wait_state(pid: int, stopped: bool, timeout_s: float = 5.0) -> bool:
    """Wait until process pid is stopped (state T) or not; False after timeout_s (or without /proc)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except (OSError, IndexError):  # gone, or no /proc
            return False
        if (state in ("T", "t")) == stopped:
            return True
        time.sleep(0.01)
    return False


def _report(detail: str) -> dict[str, Any]:

    try:
        r = json.loads(detail) if detail else {}
    except ValueError:
        return {}
    return r if isinstance(r, dict) else {}


class Scenario:
    """A scripted multi-peer run (see the module docstring); use as a context manager."""

    def __init__(self, workdir: str | Path, config: ScenarioConfig = ScenarioConfig(),  # noqa: B008 (frozen)
                 say: Callable[[str], None] | None = None, name: str = "scenario", session: str | None = None,
                 secret: str | None = None) -> None:
        """workdir: the peers' stores, logs and status files go to workdir/peers; session and secret:
        fresh random ones unless given; say: where the timeline is printed as it happens."""
        self.config = config
        self.name = name
        self.workdir = Path(workdir)
        self.peers_dir = self.workdir / "peers"
        self.session = session or f"scn-{secrets.token_hex(4)}"
        self.secret = secret or secrets.token_hex(16)
        self.say = say or (lambda _m: None)
        self.t0 = time.monotonic()
        self.timeline: list[Event] = []
        self.specs: dict[str, PeerSpec] = {}
        self.procs: dict[str, PeerProcess] = {}  # the current process of each peer id
        self.locals: dict[str, LocalPeer] = {}  # in-process peers (Scenario.local)
        self._seed_owner: str | None = None  # observer=False: the peer listening on the seed endpoint
        self.old_procs: list[PeerProcess] = []  # replaced by a restart
        self.hostiles: dict[str, subprocess.Popen] = {}
        self.paused: set[str] = set()
        self.looks: list[Look] = []
        self.last_status: dict[str, dict[str, Any]] = {}  # the last status seen of each peer (also dead ones)
        self.exit_codes: dict[str, int | None] = {}
        self._seats: int | None = config.seats
        self._world = None
        self._triggers: list[tuple[str, Callable[[], None], str]] = []
        self._reached: dict[str, float] = {}  # condition -> scenario time a wait last saw it hold
        self._observer: Peer | None = None
        self.seed_endpoint = ""
        self.routers: list[RouterProcess] = []  # config.routers > 0: the routers the peers are clients of
        self.relay: RelayProcess | None = None  # config.link_*: the venue Wi-Fi relay in front of them
        self.router_of: dict[str, int] = {}  # peer id -> index of the router it is a client of
        self._closed = False

    # --- lifecycle -------------------------------------------------------------------------------

    def __enter__(self) -> Scenario:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> None:
        """Open the observer (the seed every peer connects to)."""
        self.peers_dir.mkdir(parents=True, exist_ok=True)
        self.t0 = time.monotonic()
        self.seed_endpoint = f"tcp/127.0.0.1:{free_port()}"
        try:
            self._open_network()
        except BaseException:
            if self.relay is not None:
                self.relay.stop()
            stop_routers(self.routers)
            raise
        if self.config.observer:
            if self.routers:  # a client of router 0, directly (the bystander is not behind venue Wi-Fi)
                zconf = make_config("client", [], [self.seed_endpoint])
            else:
                zconf = make_config("peer", [self.seed_endpoint], [])
            self._observer = Peer(self.session, self.secret, "observer", zconf=zconf, replica=False)
            self._observer.open()
        self.event("open", detail=f"session {self.session}, seed {self.seed_endpoint}"
                   + ("" if self.config.observer else " (the first peer started)"))

    def _open_network(self) -> None:
        """Routers and the link relay (config.routers, config.link_*), tracked like the peers."""
        c = self.config
        if c.routers > 0:
            self.routers = start_routers(c.routers, self.peers_dir)
            for r in self.routers:
                processes.register(r.proc)
            self.seed_endpoint = self.routers[0].endpoint
            self.event("routers", detail=", ".join(r.endpoint for r in self.routers))
            link = self.link
            if link.active():
                self.relay = start_relay([r.endpoint for r in self.routers], link, self.peers_dir)
                processes.register(self.relay.proc)
                self.event("link", detail=f"{link.describe()}: relay "
                           + ", ".join(f"{v} -> {k}" for k, v in self.relay.endpoints.items()))
        elif self.link.active():
            raise ScenarioError("link delay/loss stand between phones and routers: it needs routers > 0")

    def close(self) -> None:
        """Stop every process (SIGCONT + SIGTERM at once, SIGKILL after the grace), close the observer."""
        if self._closed:
            return
        self._closed = True
        try:
            for look in self.looks:
                look.handle.close()
            self._refresh_status()
            for lp in reversed(list(self.locals.values())):  # the last joined first, as nested blocks
                lp.close()
            procs = [p.proc for p in self.procs.values()] + [p.proc for p in self.old_procs]
            procs += list(self.hostiles.values())
            self._refresh_status()
            processes.stop_processes(procs, self.config.stop_grace_s)
            for pid, p in self.procs.items():
                self.exit_codes[pid] = p.proc.returncode
            self.event("stop", detail="every process stopped")
        finally:
            if self._observer is not None:
                self._observer.close()
                self._observer = None
            if self.relay is not None:
                self.relay.stop()
                processes.forget(self.relay.proc)
            stop_routers(self.routers)
            for r in self.routers:
                processes.forget(r.proc)

    def now(self) -> float:
        """Seconds since the scenario started."""
        return time.monotonic() - self.t0

    def event(self, kind: str, peer: str = "", detail: str = "") -> Event:
        e = Event(self.now(), kind, peer, detail)
        self.timeline.append(e)
        self.say(f"[{e.t:7.2f} s] {kind}{' ' + peer if peer else ''}{': ' + detail if detail else ''}")
        return e

    # --- peers ---------------------------------------------------------------------------------

    @property
    def world(self) -> Any:
        if self._world is None:
            self._world = make_world(self.config.scene, seed=self.config.seed)
        return self._world

    def world_spec(self, peer_id: str, seat: int, seats: int) -> PeerSpec:
        c = self.config
        return PeerSpec(peer_id, seat_arguments(c.scene, seat, seats, c.seed, c.photos_per_seat), seat, "world")

    def photos_spec(self, peer_id: str, folder: str | Path) -> PeerSpec:
        return PeerSpec(peer_id, ["--photos", str(folder)], None, "photos")

    def real_spec(self, peer_id: str, photo_set: str, indices: Sequence[int], prefix: str | None = None,
                  data: str | Path | None = None) -> PeerSpec:
        """A folder peer sharing photos ``indices`` (in name order) of a real set (found by
        simulations.scenario.data.data_dir: ``data``, $HAVEALOOK_DATA, ../shared/data), downscaled
        by config.real_scale into the scenario's folder; photo ids: the files' names, or
        ``<prefix><k>`` for the k-th one given."""
        try:
            paths = photo_paths(photo_set, data)
        except FileNotFoundError as exc:
            raise ScenarioError(str(exc)) from None
        imgs = real_photos(photo_set, indices, self.config.real_scale, data)
        folder = self.workdir / "sources" / peer_id
        if prefix is not None:
            write_folder(folder, imgs, prefix)
        else:
            folder.mkdir(parents=True, exist_ok=True)
            for i, img in zip(indices, imgs, strict=True):
                cv2.imwrite(str(folder / f"{paths[int(i)].stem}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 92])
        return PeerSpec(peer_id, ["--photos", str(folder)], None, "real")

    def _extra_args(self) -> list[str]:
        c = self.config
        extra = [] if c.keep_jpegs else ["--no-jpegs"]
        if c.max_features is not None:
            extra += ["--max-features", str(c.max_features)]
        if c.guidance_max_steps is not None:
            extra += ["--guidance", f"max_steps={c.guidance_max_steps}"]
        return extra

    @property
    def link(self) -> LinkConfig:
        """The venue Wi-Fi between client peers and routers (config.link_*)."""
        c = self.config
        return LinkConfig(c.link_delay_ms, c.link_loss, c.link_stall_ms, c.seed)

    def _links(self, peer_id: str) -> tuple[str, list[str], list[str]]:
        """(Zenoh mode, listen, connect) of a peer. With routers: a client of router i % N (i: the
        order in which peer ids first joined; the same router again on a restart), through the link
        relay when there is one. Else the seed's own endpoint for the first peer without an observer
        (again when it restarts), else any free port and the seed."""
        if self.routers:
            k = self.router_of.setdefault(peer_id, len(self.router_of) % len(self.routers))
            ep = self.routers[k].endpoint
            return "client", [], [self.relay.endpoints[ep] if self.relay is not None else ep]
        if not self.config.observer and self._seed_owner in (None, peer_id):
            self._seed_owner = peer_id
            return "peer", [self.seed_endpoint], []
        return "peer", ["tcp/127.0.0.1:0"], [self.seed_endpoint]

    def _launch(self, spec: PeerSpec) -> PeerProcess:
        mode, listen, connect = self._links(spec.peer_id)
        p = start_peer(self.session, self.secret, spec.peer_id, self.peers_dir, spec.source_args,
                       listen=listen, connect=connect, mode=mode, extra_args=self._extra_args(),
                       verbose=self.config.verbose)
        processes.register(p.proc)
        return p

    def local(self, peer_id: str, db: str | Path | None = None, **peer_args: Any) -> Peer:
        """An in-process peer (a Peer object, opened) joined to the session over loopback; peer_args
        go to Peer (source, net, store_config, feature_config, guidance, replica, ...); db: its
        SQLite file (default: peers/<id>.sqlite; ":memory:" for none). Closed when the scenario ends."""
        if peer_id in self.procs or peer_id in self.locals:
            raise ScenarioError(f"peer {peer_id} is already in the scenario")
        path = self.peers_dir / f"{peer_id}.sqlite" if db is None else db
        mode, listen, connect = self._links(peer_id)
        peer = Peer(self.session, self.secret, peer_id, db=path, zconf=make_config(mode, listen, connect),
                    **peer_args)
        peer.open()
        self.locals[peer_id] = LocalPeer(peer_id, peer, None if str(path) == ":memory:" else Path(path))
        kind = "in-process" + ("" if peer_args.get("replica", True) else ", no replica")
        self.event("local", peer_id, kind)
        return peer

    def add(self, spec: PeerSpec, kind: str = "start") -> PeerProcess:
        """Start one peer process from its spec."""
        if spec.peer_id in self.locals:
            raise ScenarioError(f"peer {spec.peer_id} is an in-process peer")
        if spec.peer_id in self.procs and self.procs[spec.peer_id].alive():
            raise ScenarioError(f"peer {spec.peer_id} is already running")
        self.specs[spec.peer_id] = spec
        p = self._launch(spec)
        self.procs[spec.peer_id] = p
        self.event(kind, spec.peer_id, " ".join(spec.source_args))
        return p

    def start_world_peers(self, ids: Sequence[str], seats: int | None = None) -> list[PeerProcess]:
        """World seats 0..len(ids)-1 of ``seats`` (default config.seats, else len(ids))."""
        self._seats = seats or self._seats or len(ids)
        if len(ids) > self._seats:
            raise ScenarioError(f"{len(ids)} world peers for {self._seats} seats")
        return [self.add(self.world_spec(pid, i, self._seats)) for i, pid in enumerate(ids)]

    def join(self, peer_id: str, seat: int | None = None, spec: PeerSpec | None = None) -> PeerProcess:
        """A late joiner: the next free world seat (or ``seat``), or the spec given."""
        if spec is None:
            used = {s.seat for s in self.specs.values() if s.seat is not None}
            seats = self._seats or (len(used) + 1)
            if seat is None:
                free = [i for i in range(seats) if i not in used]
                if not free:
                    raise ScenarioError(f"no free world seat of {seats} for {peer_id}")
                seat = free[0]
            spec = self.world_spec(peer_id, seat, seats)
        return self.add(spec, kind="join")

    def proc(self, peer_id: str) -> PeerProcess:
        """The current process of a peer (ScenarioError for an in-process or unknown one)."""
        try:
            return self.procs[peer_id]
        except KeyError:
            what = "an in-process peer (faults need a process)" if peer_id in self.locals else "no peer"
            raise ScenarioError(f"{peer_id!r}: {what} (process peers: {sorted(self.procs)})") from None

    # --- faults ---------------------------------------------------------------------------------

    def kill(self, peer_id: str) -> None:
        """SIGKILL: no chance to clean up."""
        p = self.proc(peer_id)
        self._refresh_status()
        p.proc.send_signal(signal.SIGKILL)
        p.proc.wait(timeout=10)
        self.paused.discard(peer_id)
        self.exit_codes[peer_id] = p.proc.returncode
        self.event("kill", peer_id, "SIGKILL")

    def stop(self, peer_id: str) -> None:
        """A clean leave (SIGTERM, wait)."""
        p = self.proc(peer_id)
        if peer_id in self.paused:
            self.resume(peer_id)
        self._refresh_status()
        code = p.stop(self.config.stop_grace_s)
        self.exit_codes[peer_id] = code
        self.event("leave", peer_id, f"SIGTERM, exit code {code}")

    def pause(self, peer_id: str) -> None:
        """SIGSTOP the peer's process group (its sockets stay open, it answers nothing)."""
        p = self.proc(peer_id)
        processes._signal_group(p.proc.pid, signal.SIGSTOP)
        _wait_state(p.proc.pid, stopped=True)  # the signal is delivered asynchronously
        self.paused.add(peer_id)
        self.event("pause", peer_id, "SIGSTOP")

    def resume(self, peer_id: str) -> None:
        p = self.proc(peer_id)
        processes._signal_group(p.proc.pid, signal.SIGCONT)
        _wait_state(p.proc.pid, stopped=False)
        self.paused.discard(peer_id)
        self.event("resume", peer_id, "SIGCONT")

    def restart(self, peer_id: str) -> PeerProcess:
        """Start the peer again with the same id, source and store file (after a kill or a leave;
        a running one is killed first)."""
        old = self.proc(peer_id)
        if old.alive():
            self.kill(peer_id)
        self.old_procs.append(old)
        self.procs[peer_id] = self._launch(self.specs[peer_id])
        self.event("restart", peer_id, f"same store {old.db.name}")
        return self.procs[peer_id]

    def hostile(self, name: str = "mallory", mode: str = "junk", rate: float = 200.0, duration_s: float = 10.0,
                record_s: float = 5.0) -> subprocess.Popen:
        """Start a hostile member process (simulations.scenario.hostile): junk, forged or replay."""

        out = self.peers_dir / f"{name}.hostile.json"
        log_path = self.peers_dir / f"{name}.log"
        cmd = [sys.executable, "-m", "simulations.scenario.hostile", "--session", self.session, "--connect",
               self.seed_endpoint, "--mode", mode, "--rate", str(rate), "--duration", str(duration_s),
               "--record-s", str(record_s), "--out", str(out)]
        env = dict(os.environ, **{SECRET_ENV: self.secret})
        with open(log_path, "ab") as logf:
            proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, env=env, start_new_session=True)
        processes.register(proc)
        self.hostiles[name] = proc
        self.event("hostile", name, f"{mode}, {rate:g} msg/s for {duration_s:g} s")
        return proc

    def _hostile_counts(self) -> dict[str, dict[str, Any]]:
        """What each hostile member that finished says it sent ({"mode", "sent", "recorded"})."""

        out = {}
        for name in self.hostiles:
            try:
                out[name] = json.loads((self.peers_dir / f"{name}.hostile.json").read_text())
            except (FileNotFoundError, json.JSONDecodeError):  # still running, or stopped before it wrote
                continue
        return out

    # --- looks -----------------------------------------------------------------------------------

    def look(self, owner: str, photo: str | None = None, asker: Peer | None = None,
             target: tuple[float, float] | None = None, world_seat: int | None = None) -> Look:
        """Ask "have a look" about a photo of ``owner`` (default: its first photo whose centre sees
        one static surface, as the demo chooses Alice's; a folder peer: its first photo). asker: the
        Peer that asks (default the observer); target: pixel (x, y) in the photo (None: its centre);
        world_seat: the seat of an in-process world peer (its photos' ground truth)."""
        obs = asker if asker is not None else self._observer_peer()
        spec = self.specs.get(owner)
        if spec is None and owner in self.locals:
            spec = PeerSpec(owner, [], world_seat, "local")
        if spec is None:
            raise ScenarioError(f"no peer {owner!r}")
        target_X = None
        if photo is None and spec.seat is not None:
            seats = self._seats or 1
            idx = seat_indices(self.world.n_photos, spec.seat, seats, self.config.photos_per_seat)
            i_d, target_X = look_target(self.world, idx)
            photo = f"c{i_d:03d}"
        elif photo is None:
            own = (self.last_status.get(owner) or self._member(owner).status() or {}).get("own") or []
            if not own:
                raise ScenarioError(f"peer {owner} has published no photo yet")
            photo = own[0]
        elif spec.seat is not None and photo.startswith("c") and photo[1:].isdigit():
            cam = self.world.crowd_cameras()[int(photo[1:])]
            target_X = self.world.point_at(cam, np.array([cam.width / 2, cam.height / 2]))
        gid = f"{owner}.{photo}"
        h = obs.look(gid, target=target)
        lk = Look(h, owner, gid, None if target is not None else target_X, self.now())
        self.looks.append(lk)
        self.event("look", owner, f"{gid}; responders {', '.join(sorted(lk.responders())) or 'none'}")
        return lk

    def _observer_peer(self) -> Peer:
        if self._observer is None:
            raise ScenarioError("the scenario has no observer (not open, or observer=False: give asker=)")
        return self._observer

    def _member(self, peer_id: str) -> PeerProcess | LocalPeer:
        return self.locals[peer_id] if peer_id in self.locals else self.proc(peer_id)

    def present(self) -> set[str]:
        """Peers present in the session now (see _present)."""
        return self._present()

    def _present(self) -> set[str]:
        """Peers present in the session: as the observer sees it, else as any running peer does."""
        if self._observer is not None:
            return self._observer.present()
        seen: set[str] = set()
        for p in self.running():
            seen |= set((self.last_status.get(p.peer_id) or {}).get("present", ()))
        return seen

    # --- conditions and events -----------------------------------------------------------------

    def when(self, condition: str, action: Callable[[], None], label: str = "") -> None:
        """Run ``action`` once, the first time ``condition`` holds during any wait (a fault at an event
        or a time: "first_step:bob", "t>=30")."""
        self._check(condition)  # a bad condition fails now
        self._triggers.append((condition, action, label or condition))

    def _refresh_status(self) -> None:
        for pid, p in [*self.procs.items(), *self.locals.items()]:
            st = p.status()
            if st is not None:
                self.last_status[pid] = st

    def _poll(self) -> None:
        """Record look answers and presence changes on the timeline; run due triggers."""
        self._refresh_status()
        present = self._present()
        for lk in self.looks:
            h = lk.handle
            if lk.t_finished is None:
                for who in sorted(lk.responders() - present - lk.gone - set(h.done)):
                    lk.gone.add(who)
                    self.event("not_awaited", who, f"absent since the look at {lk.photo_id}")
            for kind, d in (("accepted", h.first_update_s), ("first_step", h.first_step_s), ("done", h.done)):
                seen = lk.seen.setdefault(kind, set())
                for who in sorted(set(d) - seen):
                    seen.add(who)
                    if who == lk.owner:  # the photo's owner is not a responder of its own look
                        continue
                    if kind == "done":
                        msg = h.done[who]
                        self.event("done", who, f"{msg.outcome} after {msg.steps} step(s)")
                    else:
                        self.event(kind, who, f"{d[who]:.2f} s after the look")
            if lk.t_finished is None and not lk.pending():
                lk.t_finished = self.now()
                self.event("look_done", lk.owner, f"{len(h.done)} answer(s) to {lk.photo_id}")
        for p in self.procs.values():
            if not p.alive() and p.peer_id not in self.exit_codes:
                self.exit_codes[p.peer_id] = p.proc.returncode
                self.event("exited", p.peer_id, f"exit code {p.proc.returncode} (see {p.log_path.name})")
        for trig in [] if self._closed else list(self._triggers):
            cond, action, label = trig
            if self._check(cond):
                self._triggers.remove(trig)
                self.event("trigger", detail=label)
                action()

    def running(self) -> list[PeerProcess | LocalPeer]:
        """Peer processes alive and not paused, and the open in-process peers with a replica."""
        procs: list[PeerProcess | LocalPeer] = [p for pid, p in self.procs.items()
                                                if p.alive() and pid not in self.paused]
        return procs + [lp for lp in self.locals.values() if lp.alive() and lp.peer.replica]

    def published(self) -> set[str]:
        """Global ids of every photo any peer published (its own list in its last status)."""
        out: set[str] = set()
        for pid, st in self.last_status.items():
            out |= {f"{pid}.{x}" for x in st.get("own", [])}
        return out

    def _complete(self) -> bool:
        run = self.running()
        want = self.published()
        if not run or not want:
            return False
        sts = [self.last_status.get(p.peer_id) or {} for p in run]
        # every running peer has published all of its photos, and holds everyone's
        return all(st.get("published_time") for st in sts) and all(want <= set(st.get("photos", ())) for st in sts)

    def _agree(self) -> bool:
        if not self._complete():
            return False
        n = len(self.published())
        states = [(self.last_status.get(p.peer_id) or {}).get("store_state", {}) for p in self.running()]
        return (all(x.get("photos") == n and x.get("unsettled") == 0 and not x.get("rebuilding") for x in states)
                and len({x.get("fingerprint") for x in states}) == 1)

    def _check(self, cond: str) -> bool:
        """Whether condition ``cond`` holds now (see CONDITIONS); ScenarioError for an unknown one."""
        name, _, arg = cond.partition(":")
        if name.startswith("t>="):
            return self.now() >= float(name[3:])
        if name == "complete":
            ok = self._complete()
        elif name == "agree":
            ok = self._agree()
        elif name == "quiet":  # every hostile member has finished sending
            ok = all(p.poll() is not None for p in self.hostiles.values())
        elif name == "look_done":
            # once finished, a look stays finished (a responder that comes back later, restarted
            # or resumed, would not answer it again)
            ok = bool(self.looks) and all(lk.t_finished is not None or not lk.pending() for lk in self.looks)
        elif name in ("present", "left"):
            if not arg:
                raise ScenarioError(f"condition {cond!r} needs a peer: {name}:<peer>")
            here = arg in self._present()
            ok = here if name == "present" else not here
        elif name in ("first_step", "done", "accepted"):
            look = self.looks[-1] if self.looks else None
            if look is None:
                return False
            d = {"first_step": look.handle.first_step_s, "done": look.handle.done,
                 "accepted": look.handle.first_update_s}[name]
            ok = (arg in d) if arg else bool(set(d) - {look.owner})
        else:
            raise ScenarioError(f"unknown condition {cond!r} (known: {', '.join(CONDITIONS)})")
        if ok and cond not in self._reached:
            self._reached[cond] = self.now()
        return ok

    def wait(self, cond: str, timeout_s: float | None = None, on_poll: Callable[[], None] | None = None) -> float:
        """Wait until ``cond`` holds (polling, recording events, running triggers; ``on_poll`` is
        called at every poll, e.g. to show progress); returns the scenario time it held;
        ScenarioError on timeout."""
        limit = self.config.wait_timeout_s if timeout_s is None else timeout_s
        end = time.monotonic() + limit
        self._check(cond)
        while True:
            self._poll()
            if on_poll is not None:
                on_poll()
            if self._check(cond):
                t = self.now()
                self._reached[cond] = t  # the latest time a wait saw it (after a fault it may be reached again)
                if cond in ("complete", "agree"):
                    self.event(cond, detail=f"{len(self.published())} photos in {len(self.running())} replicas")
                return t
            if time.monotonic() > end:
                raise ScenarioError(f"{cond} did not hold within {limit:.0f} s ({self._describe()})")
            time.sleep(self.config.poll_s)

    def sleep(self, seconds: float) -> None:
        """Let time pass (polling and triggers go on)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self._poll()
            time.sleep(min(self.config.poll_s, max(0.0, end - time.monotonic())))

    def _describe(self) -> str:
        want = len(self.published())
        parts = []
        for p in [*self.procs.values(), *self.locals.values()]:
            st = self.last_status.get(p.peer_id) or {}
            state = "dead" if not p.alive() else "paused" if p.peer_id in self.paused else "up"
            fp = (st.get("store_state") or {}).get("fingerprint")
            parts.append(f"{p.peer_id} {state} {st.get('n_photos', 0)}/{want} {str(fp)[:8]}")
        return "; ".join(parts)

    # --- results -------------------------------------------------------------------------------

    def results(self) -> dict[str, Any]:
        """Figures with ground truth (see Results keys in the module docs of simulations.scenario)."""
        self._poll()
        answers = [a for lk in self.looks for a in lk.answers()]
        truth = [a for a in answers if a["success"] is not None]
        fu = [a["first_update_s"] for a in answers if a["first_update_s"] is not None]
        sts = [st for st in self.last_status.values()]
        rss = [st.get("peak_rss_mb") for st in sts if st.get("peak_rss_mb")]
        last_pub = max((st.get("published_time") or 0.0 for st in sts), default=0.0)
        faults = [e.t for e in self.timeline if e.kind in ("kill", "restart", "join", "leave", "pause", "resume")]
        t_agree = self._reached.get("agree")
        agree_s = None
        if t_agree is not None:
            # from the last change (the last photo published or the last fault) to agreement
            t_pub = last_pub - (time.time() - self.now()) if last_pub else 0.0
            agree_s = round(t_agree - max([t_pub, *(f for f in faults if f <= t_agree)]), 2)
        r: dict[str, Any] = {
            "session": self.session,
            "peers": len(self.procs) + len(self.locals),
            "photos": len(self.published()),
            "looks": len(self.looks),
            "responders": len(answers),
            "answers": sum(a["answered"] for a in answers),
            "claimed": sum(a["claimed"] for a in answers),
            "judged": len(truth),
            "successes": sum(bool(a["success"]) for a in truth),
            "false_claims": sum(a["claimed"] and a["success"] is False for a in answers),
            "complete": "complete" in self._reached,
            "complete_s": self._reached.get("complete"),
            "agree": t_agree is not None,
            "agree_s": agree_s,
            "first_update_median_s": statistics.median(fu) if fu else None,
            "first_update_worst_s": max(fu) if fu else None,
            "look_s": max((lk.t_finished - lk.t_asked for lk in self.looks if lk.t_finished), default=None),
            "peak_rss_mb_median": statistics.median(rss) if rss else None,
            "peak_rss_mb_max": max(rss) if rss else None,
            "rejected": sum((st.get("counters") or {}).get("rejected", 0) for st in sts),
            "ingest_errors": sum((st.get("counters") or {}).get("ingest_errors", 0) for st in sts),
            "hostile_sent": sum(h.get("sent", 0) for h in self._hostile_counts().values()),
            "duration_s": round(self.now(), 2),
            "routers": len(self.routers),
            "link": asdict(self.link) if self.routers and self.link.active() else None,
            "link_stats": self.relay.stats() if self.relay is not None else None,
            "per_responder": answers,
        }
        return r
