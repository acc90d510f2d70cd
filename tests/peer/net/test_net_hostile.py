"""A session against outsiders, replays, floods and ghost tokens (issue 17), over real Zenoh on
127.0.0.1: in-process peers "amy" (a camera, two photos) and "bo" (a replica keeping JPEGs), and a
raw Zenoh session playing the outsider (no secret) or a member replaying what it recorded.
Ground truth: the photos' own JPEG and descriptor bytes, the counters and stores of the peers."""

from __future__ import annotations

import logging
import sqlite3
import time
from dataclasses import replace

import cv2
import numpy as np
import pytest
import zenoh
from _net_util import SECRET, SampleTap, StillSource, noise_image, raw_session

from peer.config import NetworkConfig
from peer.features import extract_features
from peer.net.launch import wait_until
from peer.net.node import Peer
from peer.net.photos import encode_jpeg, features_message
from peer.net.wire import REJECT_LOG_LINES
from peer.net.zenoh_config import free_port, make_config
from protocol import GuidanceDone, LookRequest, PhotoPublished, Query, Sealer, decode, keys, open_envelope, session_key

pytestmark = [pytest.mark.network]

SESSION = "hostile"
KEY = session_key(SESSION, SECRET)
NET = replace(NetworkConfig(), look_timeout_s=30.0)





class _RejectCount(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines = 0

    def emit(self, record: logging.LogRecord) -> None:
        if "rejected" in record.getMessage():
            self.lines += 1


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    wd = tmp_path_factory.mktemp("hostile")
    seed = f"tcp/127.0.0.1:{free_port()}"
    images = [noise_image(1), noise_image(2)]
    with Peer(SESSION, SECRET, "amy", zconf=make_config("peer", [seed], []), source=StillSource(images),
              db=wd / "amy.db", net=NET) as amy:
        z = raw_session(seed)
        rec = SampleTap()
        z.declare_subscriber("havealook/**", rec)
        with Peer(SESSION, SECRET, "bo", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]),
                  db=wd / "bo.db", net=NET) as bo:
            assert wait_until(lambda: "amy" in bo.present() and "bo" in amy.present(), 20)
            amy.publish_source_photos()
            assert wait_until(lambda: bo.photo_ids() == ["amy.p00", "amy.p01"] and bo.status()["jpegs"] == 2, 30)
            yield {"amy": amy, "bo": bo, "z": z, "rec": rec, "images": images, "seed": seed, "wd": wd}
        z.close()


def test_outsider_reads_nothing_and_gets_nothing(net) -> None:
    """Finding 1: an outsider subscribed to havealook/** and querying every queryable gets 0 bytes of
    photo or feature content (the JPEG and descriptor bytes do not occur in what it receives)."""
    amy, z, rec = net["amy"], net["z"], net["rec"]
    got = rec.all()
    assert any("/features/amy/" in k for k, _ in got) and any("/photo/amy/" in k for k, _ in got)  # it saw traffic
    blob = b"".join(p for _, p in got)
    jpeg = encode_jpeg(net["images"][0], amy.net.photo_jpeg_quality)
    feats = extract_features(net["images"][0])
    for chunk in (jpeg[200:232], jpeg[-64:-32], feats.descriptors.tobytes()[:32],
                  np.ascontiguousarray(feats.keypoints, np.float32).tobytes()[:32]):
        assert chunk not in blob
    assert not any(p.startswith(b"\xff\xd8") for _, p in got)
    # every queryable, asked as an outsider: no payload, a wrong-key Query, a member's Query for another key
    before = amy.counters.copy()["rejected_queries"]
    replies: list[bytes] = []
    asks = [None, Sealer().seal(session_key(SESSION, "guess"), Query(f"havealook/{SESSION}/**")),
            Sealer().seal(KEY, Query(f"havealook/{SESSION}/info/amy"))]
    for payload in asks:
        for r in z.get(f"havealook/{SESSION}/**", payload=payload, timeout=3.0):
            if r.ok is not None:
                replies.append(r.ok.payload.to_bytes())
    assert sum(map(len, replies)) == 0
    assert amy.counters.copy()["rejected_queries"] > before
    # a member's sealed Query naming what it asks is answered (the catch-up path works)
    ok = [r.ok for r in z.get(f"havealook/{SESSION}/info/amy",
                              payload=Sealer().seal(KEY, Query(f"havealook/{SESSION}/info/amy")), timeout=3.0)
          if r.ok is not None]
    assert len(ok) == 1 and decode(open_envelope(KEY, ok[0].payload.to_bytes()).body).peer_id == "amy"


def _dones(rec: SampleTap, rid: str, responder: str) -> int:
    n = 0
    for k, p in rec.all():
        if k == keys.answer(SESSION, rid, responder):
            msg = decode(open_envelope(KEY, p).body)
            n += isinstance(msg, GuidanceDone)
    return n


def test_replayed_look_runs_once(net) -> None:
    """Finding 4: a recorded look replayed 20 times (and re-sealed 5 times under the same request id)
    gives one answer from each peer; a replayed answer does not reach the handle twice."""
    amy, bo, z, rec = net["amy"], net["bo"], net["z"], net["rec"]
    h = bo.look("nobody.x", request_id="rq1")
    assert h.wait(20), h.summary()
    look_key = keys.look(SESSION, "bo", "rq1")
    recorded = [p for k, p in rec.all() if k == look_key]
    assert len(recorded) == 1
    rej0 = amy.counters.copy()["rejected"]
    for _ in range(20):
        z.put(look_key, recorded[0], congestion_control=zenoh.CongestionControl.BLOCK)
    fresh = Sealer()
    for _ in range(5):  # a member re-sealing the same request: fresh envelope, same id
        z.put(look_key, fresh.seal(KEY, LookRequest("rq1", "bo", "nobody.x", timestamp=time.time())),
              congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: amy.counters.copy()["rejected"] >= rej0 + 25, 10), amy.counters.copy()
    time.sleep(1.0)
    assert _dones(rec, "rq1", "amy") == 1
    # replaying amy's answer at bo: the handle keeps one final result, the replay is rejected
    ans = [p for k, p in rec.all() if k == keys.answer(SESSION, "rq1", "amy")]
    rej_bo = bo.counters.copy()["rejected"]
    n_updates = len(h.updates.get("amy", []))
    for p in ans:
        z.put(keys.answer(SESSION, "rq1", "amy"), p, congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: bo.counters.copy()["rejected"] >= rej_bo + len(ans), 10)
    assert len(h.updates.get("amy", [])) == n_updates
    h.close()


def test_ghost_tokens_do_not_hold_a_look(net) -> None:
    """Finding 2: liveliness tokens without a verified PeerInfo do not count as present; a look
    with 3 ghosts besides the real peers completes (before: it waited for the ghosts until timeout)."""
    z, seed = net["z"], net["seed"]
    ghosts = [z.liveliness().declare_token(keys.peer_token(SESSION, f"ghost{i}")) for i in range(3)]
    try:
        with Peer(SESSION, SECRET, "cy", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]),
                  replica=False, net=NET) as cy:
            assert wait_until(lambda: cy.present() >= {"amy", "bo"}, 20), cy.present()
            time.sleep(1.0)
            assert cy.present() == {"amy", "bo"}  # tokens alone: not present
            h = cy.look("nobody.y")
            assert h.expected == {"amy", "bo"}
            assert h.wait(20), h.summary()
            h.close()
    finally:
        for g in ghosts:
            g.undeclare()


def test_junk_flood_leaves_nothing_behind(net) -> None:
    """Finding 3: a flood of junk (wrong key, right key with garbage, stale) on distinct features
    keys is rejected in bounded time; nothing is remembered or queued for it, the log stays bounded,
    and a look is still answered."""
    bo, z = net["bo"], net["z"]
    counter = _RejectCount()
    logging.getLogger("havealook.peer").addHandler(counter)
    try:
        st0 = bo.status()
        rej0 = st0["counters"]["rejected"]
        wrong, right = Sealer(), Sealer()
        wrong_key = session_key(SESSION, "guess")
        n = 3000
        t0 = time.monotonic()
        for i in range(n):
            k = keys.features(SESSION, "junk", f"k{i}")
            if i % 3 == 0:
                data = wrong.sign(wrong_key, b"\x93\x01\x02" * 20)
            elif i % 3 == 1:
                data = right.sign(KEY, b"\xc1" * 60)  # garbage, right key
            else:
                data = right.sign(KEY, b"\x93\x01\x02", timestamp=1.0)  # stale
            z.put(k, data, congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_until(lambda: bo.status()["counters"]["rejected"] >= rej0 + n, 30), bo.status()["counters"]
        assert time.monotonic() - t0 < 30
        st = bo.status()
        assert st["received_keys"] == st0["received_keys"]  # nothing remembered for unverified keys
        assert not any(g.startswith("junk.") for g in bo.photo_ids())
        # bounded, not one line per message: two peers in this process (amy and bo) log
        assert counter.lines <= 2 * (REJECT_LOG_LINES + 2), counter.lines
        h = bo.look("nobody.z")
        assert h.wait(20), h.summary()
        h.close()
    finally:
        logging.getLogger("havealook.peer").removeHandler(counter)


def test_bad_content_is_not_stored(net) -> None:
    """Finding 6: a member's implausible features and JPEG bombs / truncated JPEGs are refused before
    anything is written (store and photo folder)."""
    bo, z, wd = net["bo"], net["z"], net["wd"]
    img = net["images"][1]
    f = extract_features(img)
    s = Sealer()
    bad_kp = features_message("mal", "far", f, None, {})
    object.__setattr__(bad_kp, "keypoints", np.full_like(bad_kp.keypoints, 3e38))
    bad_k = features_message("mal", "k0", f, np.zeros((3, 3)), {})
    zero = features_message("mal", "zero", f, None, {})
    object.__setattr__(zero, "scales", np.zeros_like(zero.scales))
    jpeg = encode_jpeg(img, 90)
    i = jpeg.index(b"\xff\xc0")  # baseline SOF: patch its height/width to 16000 x 16000
    bomb = jpeg[: i + 5] + (16000).to_bytes(2, "big") * 2 + jpeg[i + 9 :]
    msgs = [
        (keys.features(SESSION, "mal", "far"), bad_kp),
        (keys.features(SESSION, "mal", "k0"), bad_k),
        (keys.features(SESSION, "mal", "zero"), zero),
        (keys.photo(SESSION, "mal", "bomb"), PhotoPublished("mal", "bomb", 16000, 16000, bomb)),
        (keys.photo(SESSION, "mal", "cut"), PhotoPublished("mal", "cut", 320, 240, jpeg[: len(jpeg) // 2])),
        (keys.photo(SESSION, "mal", "tiny"), PhotoPublished("mal", "tiny", 1, 1, b"\xff\xd8\xff\xd9")),
    ]
    rej0 = bo.counters.copy()["rejected"]
    for k, m in msgs:
        z.put(k, s.seal(KEY, m), congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_until(lambda: bo.counters.copy()["rejected"] >= rej0 + len(msgs), 20), bo.counters.copy()
    assert not any(g.startswith("mal.") for g in bo.photo_ids())
    assert not list((wd / "bo.db.photos").glob("mal.*"))


def test_store_errors_are_one_line(tmp_path) -> None:
    """Finding 7: an unusable --db, and a second process on a --db in use, each get one clear line
    (no traceback) and a non-zero exit."""
    import subprocess
    import sys

    photos = tmp_path / "ph"
    photos.mkdir()
    cv2.imwrite(str(photos / "a.jpg"), noise_image(5))
    bad = tmp_path / "bad.db"
    bad.write_bytes(b"garbage!" * 8)
    base = [sys.executable, "-m", "peer.cli", "peer", "--session", "s1", "--secret", "k", "--id", "a",
            "--photos", str(photos)]
    r = subprocess.run([*base, "--db", str(bad), "--duration", "1"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
    assert "error: the store" in r.stderr and "not a usable store file" in r.stderr
    db = tmp_path / "g.db"
    first = subprocess.Popen([*base, "--db", str(db), "--duration", "60"], stdout=subprocess.PIPE, text=True)
    try:
        assert first.stdout is not None and first.stdout.readline().startswith("ready")
        r = subprocess.run([*base, "--db", str(db), "--duration", "1"], capture_output=True, text=True, timeout=120)
        assert r.returncode != 0 and "Traceback" not in r.stderr, r.stderr
        assert "in use by another process" in r.stderr
    finally:
        first.terminate()
        first.wait(30)


def test_ghost_of_a_departed_peer_does_not_block_copies(tmp_path) -> None:
    """Finding 2: a ghost token holding the name of a peer that has left does not stop a late
    joiner from fetching that peer's photos from a replica's copies (before: 0/2, now 2/2)."""
    seed = f"tcp/127.0.0.1:{free_port()}"
    images = [noise_image(11), noise_image(12)]
    with Peer(SESSION + "2", SECRET, "bo", zconf=make_config("peer", [seed], []), db=tmp_path / "bo.db",
              net=NET) as bo:
        with Peer(SESSION + "2", SECRET, "gone", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]),
                  source=StillSource(images), db=tmp_path / "gone.db", net=NET) as gone:
            assert wait_until(lambda: "bo" in gone.present(), 20)
            gone.publish_source_photos()
            assert wait_until(lambda: bo.photo_ids() == ["gone.p00", "gone.p01"], 30)
        assert wait_until(lambda: "gone" not in bo.present(), 20)
        z = raw_session(seed)
        try:
            ghost = z.liveliness().declare_token(keys.peer_token(SESSION + "2", "gone"))
            time.sleep(0.5)
            with Peer(SESSION + "2", SECRET, "dee", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]),
                      db=tmp_path / "dee.db", net=NET) as dee:
                assert wait_until(lambda: dee.photo_ids() == ["gone.p00", "gone.p01"], 30), dee.status()
                assert "gone" not in dee.present()
            ghost.undeclare()
        finally:
            z.close()


def _corrupt_state_blob(db) -> None:
    """Flip bytes inside the store's saved SOFA state: SQLite's pages stay valid (integrity_check
    says ok), the blob does not decode (the finding: BadZipFile on start)."""
    import sqlite3

    conn = sqlite3.connect(str(db))
    with conn:
        (blob,) = conn.execute("SELECT value FROM state WHERE key='sofa'").fetchone()
        bad = bytes(b ^ 0x5A for b in blob[:64]) + blob[64:]
        conn.execute("UPDATE state SET value=? WHERE key='sofa'", [bad])
    conn.close()


N_BURST = 24  # photos the publisher of the burst tests shares


@pytest.fixture(scope="module")
def burst(tmp_path_factory):
    """A publisher process "src" with a folder of 24 photos (a burst for whoever joins)."""
    from peer.net.launch import start_peer, stop_all

    wd = tmp_path_factory.mktemp("burst")
    folder = wd / "src-photos"
    folder.mkdir()
    for i in range(N_BURST):
        img = cv2.resize(noise_image(200 + i), (480, 360), interpolation=cv2.INTER_CUBIC)
        cv2.imwrite(str(folder / f"s{i:02d}.jpg"), img, [cv2.IMWRITE_JPEG_QUALITY, 92])
    seed = f"tcp/127.0.0.1:{free_port()}"
    src = start_peer("burst", SECRET, "src", wd / "peers", ["--photos", str(folder)], listen=[seed],
                     extra_args=["--no-jpegs"])
    try:
        assert wait_until(lambda: len(src.photos()) == N_BURST, 120), src.log()[-2000:]
        yield {"src": src, "seed": seed, "wd": wd}
    finally:
        stop_all([src])


def _settled_print(p) -> tuple | None:
    """(photo set, store fingerprint) of a peer process once its store has settled (rebuilt over
    every photo), else None."""
    st = p.status() or {}
    ss = st.get("store_state", {})
    if ss.get("unsettled") != 0 or ss.get("rebuilding") or "fingerprint" not in ss:
        return None
    return tuple(st["photos"]), ss["fingerprint"]


def _want(burst, peer_id: str) -> set[str]:
    """The photos a joiner's replica must hold: the publisher's N_BURST and its own."""
    return {f"src.s{i:02d}" for i in range(N_BURST)} | {f"{peer_id}.o"}


def _joiner(burst, peer_id: str, *extra: str):
    from peer.net.launch import start_peer

    own = burst["wd"] / f"{peer_id}-photos"
    own.mkdir(exist_ok=True)
    cv2.imwrite(str(own / "o.jpg"), noise_image(300))
    return start_peer("burst", SECRET, peer_id, burst["wd"] / "peers", ["--photos", str(own)],
                      listen=["tcp/127.0.0.1:0"], connect=[burst["seed"]], extra_args=["--no-jpegs", *extra])


@pytest.mark.slow
def test_sigkill_during_a_burst_then_caught_up(burst) -> None:
    """A replica SIGKILLed while a burst of N_BURST photos is ingesting, restarted on the same store:
    integrity_check ok, every blob decodes, the same key (so the same id: the publisher takes it
    back), and it catches up to the publisher's fingerprint."""
    from peer.net.launch import stop_all
    from sofa_store.db import StoreDB

    src = burst["src"]
    # Killed mid-burst: the moment its store (read from here, WAL mode) has committed a first photo
    # of the publisher's N_BURST. That it was still ingesting is read from the store after the kill
    # (fewer than N_BURST committed); on a quiet machine a joiner can commit the whole burst before
    # the kill lands, so it is tried again under a new id (a new store), at most five times: the
    # test always goes on with a replica killed while the burst was ingesting.
    def committed(p) -> int:  # read-only SQL: the running peer holds the store's lock
        if not p.db.exists():
            return 0
        con = sqlite3.connect(f"file:{p.db}?mode=ro", uri=True, timeout=5)
        try:
            return int(con.execute("SELECT count(*) FROM photos WHERE id LIKE 'src.%'").fetchone()[0])
        except sqlite3.OperationalError:  # the schema is not written yet
            return 0
        finally:
            con.close()

    n = N_BURST
    for attempt in range(5):
        name = "vic" if attempt == 0 else f"vic{attempt}"
        vic = _joiner(burst, name)
        try:
            assert wait_until(lambda v=vic: committed(v) >= 1, 120, interval=0.005), vic.log()[-2000:]
        finally:
            vic.kill()
        n = committed(vic)
        if n < N_BURST:
            break
    assert n < N_BURST, "every joiner committed the whole burst before it was killed"
    print(f"killed with {n} of the {N_BURST} burst photos committed (attempt {attempt + 1})")
    try:
        key_before = (vic.db.parent / f"{name}.sqlite.key").read_bytes()
        db = StoreDB(vic.db)
        try:
            assert db.integrity_check() == "ok"
            assert db.check_blobs() == []
        finally:
            db.close()
        vic.status_path.unlink(missing_ok=True)
        vic = _joiner(burst, name)
        assert wait_until(lambda: vic.photos() >= _want(burst, name), 120), vic.log()[-2000:]
        assert wait_until(lambda: name in (src.status() or {}).get("present", []), 30)
        assert (vic.db.parent / f"{name}.sqlite.key").read_bytes() == key_before
        same = wait_until(lambda: _settled_print(vic) is not None and _settled_print(vic) == _settled_print(src), 120)
        assert same, (vic.status(), src.status())
    finally:
        stop_all([vic])
    assert "is another member's id" not in src.log()


@pytest.mark.slow
def test_damaged_store_moved_aside_and_caught_up(burst) -> None:
    """Finding 7: a store whose pages are fine but whose state blob is damaged refused to start
    (BadZipFile). Now: one line naming the damage without the option; with --move-aside-damaged it
    is renamed to <db>.damaged-<time>, a new store catches up from the network (every photo)."""
    import subprocess
    import sys

    from peer.net.launch import stop_all
    from sofa_store.db import StoreDB

    dam = _joiner(burst, "dam")
    try:
        assert wait_until(lambda: dam.photos() >= _want(burst, "dam"), 120), dam.log()[-2000:]
        # its dictionary saved (a joiner among peers that hold photos gets it from the rebuild
        # scheduling, shared or computed, not inside its first ingest: peer.net.shared_rebuild)
        assert wait_until(lambda: ((dam.status() or {}).get("store_state") or {}).get("generation", 0) >= 1
                          and not dam.status()["store_state"].get("rebuilding"), 120), dam.log()[-2000:]
    finally:
        stop_all([dam])
    _corrupt_state_blob(dam.db)
    db = StoreDB(dam.db)
    assert db.integrity_check() == "ok" and db.check_blobs()  # SQLite sees nothing, the blob check does
    db.close()
    r = subprocess.run([sys.executable, "-m", "peer.cli", "peer", "--session", "burst", "--secret", SECRET,
                        "--id", "dam", "--db", str(dam.db), "--photos", str(burst["wd"] / "dam-photos"),
                        "--connect", burst["seed"], "--duration", "1"], capture_output=True, text=True, timeout=120)
    assert r.returncode != 0 and "Traceback" not in r.stderr and "damaged" in r.stderr, r.stderr
    dam.status_path.unlink()
    dam = _joiner(burst, "dam", "--move-aside-damaged")
    try:
        assert wait_until(lambda: dam.photos() >= _want(burst, "dam"), 120), dam.log()[-2000:]
        assert "moved aside" in dam.log()
    finally:
        stop_all([dam])
    aside = list(dam.db.parent.glob("dam.sqlite.damaged-*"))
    assert len(aside) == 1
    db = StoreDB(dam.db)
    try:
        assert db.integrity_check() == "ok" and db.check_blobs() == [] and db.count_photos() >= N_BURST + 1
    finally:
        db.close()
