"""Zenoh key expressions of a session, all in one module.

Layout (every chunk after the session is an id in [A-Za-z0-9_-]):

    havealook/<session>/peer/<peer>                  liveliness token: the peer is present
    havealook/<session>/info/<peer>                  PeerInfo (put on join)
    havealook/<session>/photo/<peer>/<photo>         PhotoPublished (JPEG + metadata)
    havealook/<session>/features/<peer>/<photo>      PhotoFeatures (what replicas ingest)
    havealook/<session>/copy/<relay>/<peer>/<photo>  the same PhotoFeatures served by a replica that
                                                     holds it (catch-up when <peer> has left)
    havealook/<session>/look/<requester>/<request>   LookRequest
    havealook/<session>/answer/<request>/<responder> GuidanceUpdate / GuidanceDone
    havealook/<session>/cancel/<request>             Cancelled
    havealook/<session>/set/<peer>                   SetState (the photo set a replica holds, the
                                                     generation it can share; put with the heartbeat)
    havealook/<session>/gen/<builder>/<part>         GenerationPart of the builder's shared rebuild
                                                     (queried, never put)
    havealook/<session>/setup/<request>/<builder>    GuidanceSetup: a look's guidance setup computed
                                                     once by its builder (put, and served there)

A photo's id in a store replica is global: "<peer>.<photo>" ('.' never occurs in an id, so the
split is unambiguous).
"""

from __future__ import annotations

import re

from protocol.errors import ProtocolError
from protocol.limits import MAX_ID

ROOT = "havealook"
_ID = re.compile(r"[A-Za-z0-9_-]+")


def validate_id(value: object, what: str = "id") -> str:
    """Return ``value`` if it is a valid id chunk, else raise ProtocolError saying why."""
    if not isinstance(value, str):
        raise ProtocolError(f"{what} must be a string, got {type(value).__name__}")
    if not value or len(value) > MAX_ID:
        raise ProtocolError(f"{what} must have 1..{MAX_ID} characters, got {len(value)}")
    if not _ID.fullmatch(value):
        raise ProtocolError(f"{what} {value!r} may only contain A-Z a-z 0-9 _ -")
    return value


def _key(session: str, kind: str, *ids: tuple[str, str]) -> str:
    chunks = [ROOT, validate_id(session, "session"), kind]
    chunks += [validate_id(v, w) for v, w in ids]
    return "/".join(chunks)


def peer_token(session: str, peer: str) -> str:
    return _key(session, "peer", (peer, "peer id"))


def peer_tokens(session: str) -> str:
    return _key(session, "peer") + "/*"


def info(session: str, peer: str) -> str:
    return _key(session, "info", (peer, "peer id"))


def infos(session: str) -> str:
    return _key(session, "info") + "/*"


def photo(session: str, peer: str, photo_id: str) -> str:
    return _key(session, "photo", (peer, "peer id"), (photo_id, "photo id"))


def photos(session: str, peer: str | None = None) -> str:
    """All photos of the session, or of one peer."""
    if peer is None:
        return _key(session, "photo") + "/*/*"
    return _key(session, "photo", (peer, "peer id")) + "/*"


def features(session: str, peer: str, photo_id: str) -> str:
    return _key(session, "features", (peer, "peer id"), (photo_id, "photo id"))


def features_all(session: str, peer: str | None = None) -> str:
    """All feature sets of the session, or of one peer."""
    if peer is None:
        return _key(session, "features") + "/*/*"
    return _key(session, "features", (peer, "peer id")) + "/*"


def copy(session: str, relay: str, peer: str, photo_id: str) -> str:
    """Key of ``peer``'s photo as served by the replica ``relay`` (queried, never put)."""
    return _key(session, "copy", (relay, "peer id"), (peer, "peer id"), (photo_id, "photo id"))


def copies(session: str, relay: str) -> str:
    """Everything the replica ``relay`` serves (its queryable)."""
    return _key(session, "copy", (relay, "peer id")) + "/*/*"


def look(session: str, requester: str, request_id: str) -> str:
    return _key(session, "look", (requester, "peer id"), (request_id, "request id"))


def looks(session: str) -> str:
    return _key(session, "look") + "/*/*"


def answer(session: str, request_id: str, responder: str) -> str:
    return _key(session, "answer", (request_id, "request id"), (responder, "peer id"))


def answers(session: str, request_id: str) -> str:
    return _key(session, "answer", (request_id, "request id")) + "/*"


def cancel(session: str, request_id: str) -> str:
    return _key(session, "cancel", (request_id, "request id"))


def cancels(session: str) -> str:
    return _key(session, "cancel") + "/*"


def set_state(session: str, peer: str) -> str:
    return _key(session, "set", (peer, "peer id"))


def set_states(session: str) -> str:
    return _key(session, "set") + "/*"


def generation_part(session: str, builder: str, part: int) -> str:
    """Key of part ``part`` (0-based) of the generation ``builder`` shares (queried, never put)."""
    return _key(session, "gen", (builder, "peer id"), (str(int(part)), "part"))


def generation_parts(session: str, builder: str) -> str:
    """Everything ``builder`` shares of its generation (its queryable)."""
    return _key(session, "gen", (builder, "peer id")) + "/*"


def setup(session: str, request_id: str, builder: str) -> str:
    """Key of the guidance setup ``builder`` computed for look ``request_id``."""
    return _key(session, "setup", (request_id, "request id"), (builder, "peer id"))


def setups(session: str, request_id: str | None = None) -> str:
    """Every shared guidance setup of the session, or of one look."""
    if request_id is None:
        return _key(session, "setup") + "/*/*"
    return _key(session, "setup", (request_id, "request id")) + "/*"


def setups_by(session: str, builder: str) -> str:
    """Every guidance setup ``builder`` computed (its queryable)."""
    return _key(session, "setup") + "/*/" + validate_id(builder, "peer id")


def parse(key: str, session: str) -> tuple[str, list[str]]:
    """Split a concrete key of ``session`` into (kind, [ids]); ProtocolError if it is not one of ours."""
    parts = str(key).split("/")
    if len(parts) < 4 or parts[0] != ROOT or parts[1] != session:
        raise ProtocolError(f"key {key!r} is not in session {session!r}")
    kind, ids = parts[2], parts[3:]
    arity = {"peer": 1, "info": 1, "photo": 2, "features": 2, "copy": 3, "look": 2, "answer": 2, "cancel": 1,
             "set": 1, "gen": 2, "setup": 2}
    if kind not in arity:
        raise ProtocolError(f"unknown key kind {kind!r} in {key!r}")
    if len(ids) != arity[kind]:
        raise ProtocolError(f"key {key!r}: {kind} takes {arity[kind]} ids, got {len(ids)}")
    for v in ids:
        validate_id(v, f"{kind} key chunk")
    return kind, ids


def global_photo_id(peer: str, photo_id: str) -> str:
    """The id of a peer's photo in every store replica: "<peer>.<photo>"."""
    return f"{validate_id(peer, 'peer id')}.{validate_id(photo_id, 'photo id')}"


def split_global_photo_id(gid: str) -> tuple[str, str]:
    """Inverse of global_photo_id; ProtocolError if ``gid`` is not "<peer>.<photo>"."""
    if not isinstance(gid, str) or gid.count(".") != 1:
        raise ProtocolError(f"global photo id must be '<peer>.<photo>', got {gid!r}")
    peer, pid = gid.split(".")
    return validate_id(peer, "peer id"), validate_id(pid, "photo id")
