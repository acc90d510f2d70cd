"""protocol.keys: one module for every key expression; ids validated; keys parse back."""

from __future__ import annotations

import pytest

from protocol import ProtocolError, keys


def test_layout() -> None:
    assert keys.photo("s", "alice", "p1") == "havealook/s/photo/alice/p1"
    assert keys.features("s", "alice", "p1") == "havealook/s/features/alice/p1"
    assert keys.features_all("s") == "havealook/s/features/*/*"
    assert keys.features_all("s", "bob") == "havealook/s/features/bob/*"
    assert keys.peer_token("s", "alice") == "havealook/s/peer/alice"
    assert keys.look("s", "alice", "r1") == "havealook/s/look/alice/r1"
    assert keys.answer("s", "r1", "bob") == "havealook/s/answer/r1/bob"
    assert keys.answers("s", "r1") == "havealook/s/answer/r1/*"
    assert keys.cancel("s", "r1") == "havealook/s/cancel/r1"
    assert keys.copy("s", "bob", "alice", "p1") == "havealook/s/copy/bob/alice/p1"
    assert keys.copies("s", "bob") == "havealook/s/copy/bob/*/*"


BAD_IDS = ["", "a/b", "*", "**", "a b", "a.b", "@x", "a#", "a?b", "é", "x" * 65, None, 3]


@pytest.mark.parametrize("bad", BAD_IDS)
def test_bad_ids_rejected(bad) -> None:
    with pytest.raises(ProtocolError):
        keys.photo("s", "alice", bad)
    with pytest.raises(ProtocolError):
        keys.photo(bad, "alice", "p")


def test_parse_round_trip() -> None:
    assert keys.parse(keys.photo("s", "a", "p"), "s") == ("photo", ["a", "p"])
    assert keys.parse(keys.answer("s", "r", "b"), "s") == ("answer", ["r", "b"])
    assert keys.parse(keys.peer_token("s", "a"), "s") == ("peer", ["a"])
    assert keys.parse(keys.copy("s", "b", "a", "p"), "s") == ("copy", ["b", "a", "p"])


@pytest.mark.parametrize(
    "key", ["other/s/photo/a/p", "havealook/t/photo/a/p", "havealook/s/photo/a", "havealook/s/nope/a",
            "havealook/s/photo/a/p/q", "havealook/s/photo/a/p.q", "havealook/s/copy/b/a",
            "havealook/s/copy/b/a/p/q"]
)
def test_parse_refuses_foreign_keys(key: str) -> None:
    with pytest.raises(ProtocolError):
        keys.parse(key, "s")


def test_global_photo_id() -> None:
    gid = keys.global_photo_id("alice", "p-1")
    assert gid == "alice.p-1"
    assert keys.split_global_photo_id(gid) == ("alice", "p-1")
    for bad in ["alice", "a.b.c", ".b", "a.", "a/b.c"]:
        with pytest.raises(ProtocolError):
            keys.split_global_photo_id(bad)
