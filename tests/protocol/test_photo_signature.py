"""A publisher's signature of its photo's content (protocol.identity.photo_statement / sign_photo /
check_photo): it survives the codec, breaks on any change of the content, binds the publisher id
to its key (trust on first use), and a signed message cannot be half-signed."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from protocol import PhotoFeatures, ProtocolError, decode, encode
from protocol.identity import Identity, Pins, check_photo, photo_statement, sign_photo

SESSION = "s1"


def _photo(peer: str = "ava", photo: str = "p0", seed: int = 0) -> PhotoFeatures:
    rng = np.random.default_rng(seed)
    n = 50
    return PhotoFeatures(
        peer, photo, 640, 480,
        keypoints=(rng.random((n, 2)) * 400).astype(np.float32),
        descriptors=rng.integers(0, 255, (n, 128), dtype=np.uint8),
        scales=(rng.random(n) * 8).astype(np.float16),
        angles=(rng.random(n) * 360).astype(np.float16),
        K=np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
        timestamp=1.7e9 + 0.25,
        meta={"source": "cam", "f": 1.5},
    )


def test_signed_photo_survives_the_codec_and_pins_its_publisher() -> None:
    ava = Identity()
    msg = decode(encode(sign_photo(ava, SESSION, _photo())))
    assert msg.signer == ava.public and len(msg.signature) == 64
    pins = Pins()
    check_photo(SESSION, msg, pins)
    assert pins.get("ava") == ava.public  # trust on first use
    # float32 scales of the same float16 values (as a store holds them) give the same statement
    assert photo_statement(SESSION, replace(msg, scales=msg.scales.astype(np.float32))) == photo_statement(SESSION, msg)


@pytest.mark.parametrize("change", [
    {"photo_id": "p1"}, {"width": 641}, {"timestamp": 1.7e9}, {"meta": {"source": "cam", "f": 1.25}}, {"K": None},
    {"keypoints": "shift"}, {"descriptors": "flip"},
])
def test_any_change_of_the_content_breaks_the_signature(change) -> None:
    signed = sign_photo(Identity(), SESSION, _photo())
    if change.get("keypoints") == "shift":
        change = {"keypoints": signed.keypoints + np.float32(0.5)}
    elif change.get("descriptors") == "flip":
        d = signed.descriptors.copy()
        d[0, 0] ^= 1
        change = {"descriptors": d}
    with pytest.raises(ProtocolError, match="does not verify"):
        check_photo(SESSION, replace(signed, **change), Pins())
    with pytest.raises(ProtocolError, match="does not verify"):  # nor in another session
        check_photo("s2", signed, Pins())


def test_another_key_unsigned_and_half_signed_are_refused() -> None:
    ava, mal = Identity(), Identity()
    pins = Pins()
    check_photo(SESSION, sign_photo(ava, SESSION, _photo()), pins)
    with pytest.raises(ProtocolError, match="ava is another member's id"):
        check_photo(SESSION, sign_photo(mal, SESSION, _photo(photo="p9", seed=9)), pins)
    real = sign_photo(ava, SESSION, _photo())
    with pytest.raises(ProtocolError, match="does not verify"):  # ava's key and signature on other content
        check_photo(SESSION, replace(_photo(photo="p9", seed=9), signer=real.signer, signature=real.signature), pins)
    with pytest.raises(ProtocolError, match="not signed by its publisher"):
        check_photo(SESSION, _photo(photo="p8"), pins)
    with pytest.raises(ProtocolError, match="signer and signature"):
        replace(_photo(), signer=ava.public)
    assert pins.get("ava") == ava.public
