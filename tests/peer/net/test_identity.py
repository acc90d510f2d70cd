"""Members have identities (issue 17, finding 5), over real Zenoh on 127.0.0.1: in-process peers
"amy" (a camera, six photos) and "bo" (a replica), and a raw Zenoh session playing a hostile
MEMBER "mal": it knows the session secret (its messages open) but signs with its own Ed25519 key.
Each test says what the member could do before identities (the finding) and checks it is refused
now; ground truth: the peers' stores, handles, responders and counters."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import replace

import numpy as np
import pytest
import zenoh
from _net_util import SECRET, SampleTap, StillSource, noise_image, raw_session

from peer.config import NetworkConfig
from peer.features import extract_features
from peer.net.launch import wait_until
from peer.net.node import Peer
from peer.net.photos import features_message
from peer.net.replica import FETCH_BURST
from peer.net.wire import MAX_REPLY_BYTES, MAX_REPLY_ITEMS
from peer.net.zenoh_config import free_port, make_config
from protocol import (
    Cancelled,
    GuidanceDone,
    PeerInfo,
    Query,
    Sealer,
    decode,
    keys,
    load_or_create,
    open_envelope,
    session_key,
)
from sofa_store.db import StoreDB

pytestmark = [pytest.mark.network]

SESSION = "ident"
KEY = session_key(SESSION, SECRET)
NET = replace(NetworkConfig(), look_timeout_s=30.0)
BLOCK = zenoh.CongestionControl.BLOCK





@pytest.fixture(scope="module")
def net(tmp_path_factory):
    wd = tmp_path_factory.mktemp("ident")
    seed = f"tcp/127.0.0.1:{free_port()}"
    with Peer(SESSION, SECRET, "amy", zconf=make_config("peer", [seed], []),
              source=StillSource([noise_image(i) for i in range(6)]), db=wd / "amy.db", net=NET) as amy:
        z = raw_session(seed)
        taps = SampleTap()
        z.declare_subscriber(f"havealook/{SESSION}/**", taps)
        with Peer(SESSION, SECRET, "bo", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]),
                  db=wd / "bo.db", net=NET) as bo:
            assert wait_until(lambda: "amy" in bo.present() and "bo" in amy.present(), 20)
            amy.publish_source_photos()
            assert wait_until(lambda: len(bo.photo_ids()) == 6, 30), bo.photo_ids()
            yield {"amy": amy, "bo": bo, "z": z, "taps": taps, "mal": Sealer(), "seed": seed, "wd": wd}
        z.close()


def _rejected(p: Peer) -> int:
    return p.counters.copy()["rejected"]


def test_key_file_made_once_kept_private_and_reused(net, tmp_path) -> None:
    """Each peer's key is beside its store (0600) and the same key on restart: the id stays bound."""
    amy, wd = net["amy"], net["wd"]
    path = wd / "amy.db.key"
    assert path.stat().st_mode & 0o777 == 0o600
    assert load_or_create(path).public == amy.identity.public
    assert amy.wire.identity.public == amy.identity.public
    (tmp_path / "loose.key").write_bytes(load_or_create(tmp_path / "k").private_pem())
    (tmp_path / "loose.key").chmod(0o644)
    with pytest.raises(ValueError, match="readable by others"):
        load_or_create(tmp_path / "loose.key")


def test_publish_under_another_id_is_refused(net) -> None:
    """Before: a member published features under amy's id first; replicas kept the forgery (first
    writer wins) and dropped amy's real photo of that id silently. Now the forgery is refused and
    amy's own photo of that id is stored."""
    amy, bo, z, mal = net["amy"], net["bo"], net["z"], net["mal"]
    fake = features_message("amy", "x1", extract_features(noise_image(77)), None, {})
    rej0 = _rejected(bo)
    z.put(keys.features(SESSION, "amy", "x1"), mal.seal(KEY, fake), congestion_control=BLOCK)
    assert wait_until(lambda: _rejected(bo) > rej0, 10)
    assert "amy.x1" not in bo.photo_ids()
    real = noise_image(78)
    amy.publish_photo("x1", real)
    assert wait_until(lambda: "amy.x1" in bo.photo_ids(), 20)
    view = bo.store_replica.read_view()
    assert np.array_equal(view.features("amy.x1").descriptors, extract_features(real).descriptors)


def test_done_from_a_responder_never_asked_is_refused(net) -> None:
    """Before: a member sent GuidanceDone "success" under amy's id (and under ids never asked) and
    the asker took it (its wait() returned at once). Now both are refused; amy's own answer stays."""
    bo, z, mal = net["bo"], net["z"], net["mal"]
    h = bo.look("nobody.q", request_id="rqd")
    assert h.wait(20), h.summary()
    rej0 = _rejected(bo)
    end = time.monotonic() + 15
    while _rejected(bo) < rej0 + 2 and time.monotonic() < end:  # until the route to bo's answer subscriber is up
        for responder in ("amy", "mal"):
            z.put(keys.answer(SESSION, "rqd", responder),
                  mal.seal(KEY, GuidanceDone("rqd", responder, "success", timestamp=time.time())),
                  congestion_control=BLOCK)
        time.sleep(0.2)
    assert _rejected(bo) >= rej0 + 2, bo.counters.copy()
    assert "mal" not in h.done and h.summary()["successes"] == 0
    assert h.done["amy"].outcome.startswith("cannot help")
    h.close()


def test_cancel_of_another_members_look_is_refused(net) -> None:
    """Before: Cancelled.requester was unchecked: anyone cancelled anyone's look. Now a cancel
    signed by another key under the requester's id, and one naming the canceller itself, are
    both refused; the requester's own cancel works."""
    amy, bo, z, mal = net["amy"], net["bo"], net["z"], net["mal"]
    rej0 = _rejected(amy)
    h = bo.look("nobody.c", request_id="rqc")
    assert wait_until(lambda: "amy" in h.done, 20)
    for requester in ("bo", "mal"):
        z.put(keys.cancel(SESSION, "rqc"), mal.seal(KEY, Cancelled("rqc", requester, timestamp=time.time())),
              congestion_control=BLOCK)
    assert wait_until(lambda: _rejected(amy) >= rej0 + 2, 10), amy.counters.copy()
    assert not amy._responder.cancelled("rqc")
    h.cancel("done with it")
    assert wait_until(lambda: amy._responder.cancelled("rqc"), 10)
    h.close()


def test_peer_info_under_another_id_and_presence_claim_are_refused(net) -> None:
    """Before: a member sent PeerInfo under amy's id (bo then fetched the photos it listed) and,
    holding a departed peer's token, made it count as present. Now the PeerInfo is refused (no
    fetch), and a departed peer's id with a token and an info signed by another key is not present."""
    bo, z, mal, seed, wd = net["bo"], net["z"], net["mal"], net["seed"], net["wd"]
    rej0 = _rejected(bo)
    z.put(keys.info(SESSION, "amy"), mal.seal(KEY, PeerInfo("amy", photo_ids=("ghost1",), timestamp=time.time())),
          congestion_control=BLOCK)
    assert wait_until(lambda: _rejected(bo) > rej0, 10)
    time.sleep(0.5)
    assert keys.features(SESSION, "amy", "ghost1") not in bo.store_replica._asked
    with Peer(SESSION, SECRET, "zed", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]),
              db=wd / "zed.db", net=NET):
        assert wait_until(lambda: "zed" in bo.present(), 20)
    assert wait_until(lambda: "zed" not in bo.present(), 20)
    token = z.liveliness().declare_token(keys.peer_token(SESSION, "zed"))
    try:
        rej1 = _rejected(bo)
        for _ in range(3):
            z.put(keys.info(SESSION, "zed"), mal.seal(KEY, PeerInfo("zed", timestamp=time.time())),
                  congestion_control=BLOCK)
        assert wait_until(lambda: _rejected(bo) >= rej1 + 3, 10)
        assert "zed" not in bo.present()
    finally:
        token.undeclare()


def test_absurd_held_list_costs_bounded_queries(net) -> None:
    """Before: a PeerInfo listing 4,096 held photos of a departed publisher made a replica send
    4,096 copy queries at once. Now one member's infos cause at most FETCH_BURST gets at once
    (counted: bo's queries reaching the member's queryable)."""
    z = net["z"]
    evil = Sealer()
    asked: list[str] = []
    lock = threading.Lock()

    def on_query(q: zenoh.Query) -> None:
        querier = decode(open_envelope(KEY, q.payload.to_bytes()).body).querier
        if querier == "bo":  # amy keeps a replica too and asks as well
            with lock:
                asked.append(str(q.key_expr))
        q.drop()

    qa = z.declare_queryable(f"havealook/{SESSION}/copy/hoard/**", on_query)
    try:
        held = tuple(f"old.q{i:04d}" for i in range(4096))
        z.put(keys.info(SESSION, "hoard"), evil.seal(KEY, PeerInfo("hoard", held=held, timestamp=time.time())),
              congestion_control=BLOCK)
        assert wait_until(lambda: len(asked) >= 1, 15)
        time.sleep(2.0)
        with lock:
            n = len(asked)
        assert 0 < n <= FETCH_BURST, n
    finally:
        qa.undeclare()


def test_replayed_signed_message_is_refused(net) -> None:
    """A recorded, correctly signed PeerInfo of amy replayed at bo is refused as a replay (signing
    does not make an old message new)."""
    bo, z, taps = net["bo"], net["z"], net["taps"]
    assert wait_until(lambda: len(taps.on(keys.info(SESSION, "amy"))) >= 1, 10)
    recorded = taps.on(keys.info(SESSION, "amy"))[-1]
    time.sleep(0.3)
    rej0 = _rejected(bo)
    for _ in range(5):
        z.put(keys.info(SESSION, "amy"), recorded, congestion_control=BLOCK)
    assert wait_until(lambda: _rejected(bo) >= rej0 + 5, 10)


def test_replies_are_bounded(net) -> None:
    """Finding 1 (amplification): one sealed get on a wildcard of a peer's features or of a
    replica's copies was answered with every photo (6.2 MB for a 24-byte ask). Now at most
    MAX_REPLY_ITEMS messages and MAX_REPLY_BYTES per query."""
    amy, bo, z = net["amy"], net["bo"], net["z"]
    asker = Sealer()
    for sel, owner in ((f"havealook/{SESSION}/features/amy/*", amy), (f"havealook/{SESSION}/copy/bo/*/*", bo)):
        cap0 = owner.counters.copy()["reply_capped"]
        got = [r.ok.payload.to_bytes() for r in z.get(sel, payload=asker.seal(KEY, Query(sel, "asker")), timeout=10.0)
               if r.ok is not None]
        assert len(got) == MAX_REPLY_ITEMS and sum(map(len, got)) <= MAX_REPLY_BYTES, (sel, len(got))
        assert all(decode(open_envelope(KEY, p).body).peer_id == "amy" for p in got)
        assert owner.counters.copy()["reply_capped"] == cap0 + 1


def test_relayed_copy_needs_its_publishers_signature(tmp_path, caplog) -> None:
    """Before: a copy was signed by the relay only, so a member serving copies vouched for photos of
    a peer that had left: a late joiner stored a forged "ava" photo served by mal. Now the
    publisher signs each photo's content, the signature travels with every copy, and the late joiner
    refuses a copy under mal's key, one with ava's key but a signature of other content, and an
    unsigned one; it still gets ava's real photos from the honest relay hal."""
    session, key = "identcp", session_key("identcp", SECRET)
    seed = f"tcp/127.0.0.1:{free_port()}"
    leaf = ["tcp/127.0.0.1:0"]
    with Peer(session, SECRET, "hal", zconf=make_config("peer", [seed], []), db=tmp_path / "hal.db", net=NET) as hal:
        with Peer(session, SECRET, "ava", zconf=make_config("peer", leaf, [seed]), db=tmp_path / "ava.db",
                  source=StillSource([noise_image(i) for i in (10, 11, 12)]), net=NET) as ava:
            assert wait_until(lambda: "ava" in hal.present(), 20)
            ava.publish_source_photos()
            real = [f"ava.p{i:02d}" for i in range(3)]
            assert wait_until(lambda: set(real) <= set(hal.photo_ids()), 30), hal.photo_ids()
            ava_key = ava.identity.public
        assert wait_until(lambda: "ava" not in hal.present(), 20)
        z, mal = raw_session(seed), Sealer()
        try:
            sel = keys.copy(session, "hal", "ava", "p00")
            got: list[bytes] = []
            end = time.monotonic() + 20
            while not got and time.monotonic() < end:  # until the new session's route to hal's queryable is up
                got = [r.ok.payload.to_bytes() for r in z.get(sel, payload=mal.seal(key, Query(sel, "mal")),
                                                               timeout=5.0) if r.ok is not None]
                time.sleep(0.3)
            assert got, "hal served no copy of ava.p00"
            genuine = decode(open_envelope(key, got[0]).body)  # hal's copy carries ava's own signature
            assert genuine.signer == ava_key and len(genuine.signature) == 64
            f = extract_features(noise_image(99))
            forged = {
                "f0": features_message("ava", "f0", f, None, {}, sign=(mal.identity, session)),  # mal's key
                "f1": replace(features_message("ava", "f1", f, None, {}), signer=ava_key,
                              signature=genuine.signature),  # ava's key, her signature of another photo
                "f2": features_message("ava", "f2", f, None, {}),  # unsigned
            }

            def serve(q: zenoh.Query) -> None:
                for pid, msg in forged.items():
                    k = keys.copy(session, "mal", "ava", pid)
                    if q.key_expr.intersects(k):
                        q.reply(k, mal.seal(key, msg))
                q.drop()

            qa = z.declare_queryable(f"havealook/{session}/copy/mal/**", serve)
            with Peer(session, SECRET, "lia", zconf=make_config("peer", leaf, [seed]), db=tmp_path / "lia.db",
                      net=NET) as lia:
                assert lia.wire is not None
                # every rejection a line of its own (by default a sender's later ones are only counted,
                # once a minute), so that each forgery's reason can be checked
                lia.wire.rejects.interval_s = 0.0
                assert wait_until(lambda: set(real) <= set(lia.photo_ids()), 40), lia.photo_ids()
                with caplog.at_level(logging.WARNING, logger="havealook"):
                    end = time.monotonic() + 30
                    while lia.counters.copy().get("unvouched", 0) < 3 and time.monotonic() < end:
                        info = PeerInfo("mal", held=tuple(f"ava.{p}" for p in forged), timestamp=time.time())
                        z.put(keys.info(session, "mal"), mal.seal(key, info), congestion_control=BLOCK)
                        time.sleep(0.5)
                    assert lia.counters.copy().get("unvouched", 0) >= 3, lia.counters.copy()
                    time.sleep(1.0)
                assert not any(g.startswith("ava.f") for g in lia.photo_ids()), lia.photo_ids()
                text = caplog.text
                assert "copy/mal/ava/f0: ava is another member's id" in text
                assert "copy/mal/ava/f1: photo ava.f1: its content signature" in text
                assert "copy/mal/ava/f2: photo ava.f2 is not signed by its publisher" in text
                view = lia.store_replica.read_view()
                want = hal.store_replica.read_view()
                for g in real:
                    assert np.array_equal(view.features(g).descriptors, want.features(g).descriptors)
                assert set(real) <= set(lia.store_replica._signatures)  # stored signed: lia serves them on
            qa.undeclare()
        finally:
            z.close()
    sigs = StoreDB(str(tmp_path / "lia.db"))
    try:
        assert {g: b[:32] for g, b in sigs.signatures().items() if g in real} == {g: ava_key for g in real}
    finally:
        sigs.close()
