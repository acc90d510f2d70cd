"""The messages and keys of shared rebuilds (SetState, GenerationPart; set/ and gen/ keys):
round trips, refusals with the field's name, and the existing messages unchanged."""

from __future__ import annotations

import pytest

from protocol import PeerInfo, ProtocolError, decode, encode, keys
from protocol.limits import MAX_GENERATION_PART_BYTES, MAX_GENERATION_PARTS
from protocol.messages import MESSAGE_TYPES, GenerationPart, SetState

H = "0123456789abcdef" * 2


def test_round_trips() -> None:
    st = SetState("ann", H, 12, built_set=H, parts=3, digest=H + H, building=True, timestamp=1.5)
    assert decode(encode(st)) == st
    part = GenerationPart("ann", H, H + H, 2, 3, b"\x00" * 1000, base_generation=4, fingerprint=H[:16], photos=12,
                          timestamp=2.0)
    got = decode(encode(part))
    assert isinstance(got, GenerationPart)
    assert (got.builder, got.index, got.parts, got.chunk, got.base_generation, got.fingerprint) == (
        "ann", 2, 3, b"\x00" * 1000, 4, H[:16])


@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: SetState("ann", "XYZ"), "photo_set"),
        (lambda: SetState("ann", H, built_set=H), "built_set"),  # without parts and digest
        (lambda: SetState("ann", H, parts=MAX_GENERATION_PARTS + 1), "parts"),
        (lambda: SetState("a.b", H), "peer_id"),
        (lambda: GenerationPart("ann", H, H, 3, 3, b""), "index"),
        (lambda: GenerationPart("ann", H, H, 0, 0, b""), "parts"),
        (lambda: GenerationPart("ann", H, H, 0, 1, b"x" * (MAX_GENERATION_PART_BYTES + 1)), "chunk"),
        (lambda: GenerationPart("ann", H, "not hex", 0, 1, b""), "digest"),
    ],
)
def test_malformed_ones_are_refused_naming_the_field(build, field) -> None:
    with pytest.raises(ProtocolError, match=field):
        build()


def test_keys_and_the_existing_messages() -> None:
    assert keys.parse(keys.set_state("s", "ann"), "s") == ("set", ["ann"])
    assert keys.parse(keys.generation_part("s", "ann", 3), "s") == ("gen", ["ann", "3"])
    assert keys.generation_parts("s", "ann") == "havealook/s/gen/ann/*"
    with pytest.raises(ProtocolError):
        keys.parse("havealook/s/gen/ann", "s")  # a part needs its number
    # the messages before shared rebuilds keep their kinds and fields (byte-compatible)
    assert set(MESSAGE_TYPES) == {"query", "peer_info", "photo", "features", "look", "update", "done", "cancel",
                                  "set_state", "generation_part", "setup"}
    info = PeerInfo("ann", photos=1, photo_ids=("p",), timestamp=3.0)
    assert decode(encode(info)) == info
    assert b"photo_set" not in encode(info)
