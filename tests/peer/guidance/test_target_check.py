"""The epipolar check of a target carried photo to photo (peer.guidance.target.epipolar_check) on
ground-truth cameras: the true location passes (snapped onto its line), a location off the line or
on the wrong half of the line (behind the photo's camera) is rejected."""

from __future__ import annotations

import numpy as np
from _camera_util import look_at_y_down

from peer.geometry.camera import Camera, fundamental_from_cameras
from peer.geometry.fundamental import TwoView, epipolar_lines
from peer.guidance.target import Located, epipolar_check, propagate

K = np.array([[900.0, 0, 640], [0, 900.0, 360], [0, 0, 1]])


def _look(c, at) -> Camera:
    return look_at_y_down(c, at, K)


def _pair(a: Camera, b: Camera, sign: float = 1.0, seed: int = 0) -> TwoView:
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-5, 5, 200), rng.uniform(-2, 2, 200), rng.uniform(9, 15, 200)]
    pa, za = a.project(X)
    pb, zb = b.project(X)
    inside = np.all(np.abs(pa - [640, 360]) < [640, 360], 1) & np.all(np.abs(pb - [640, 360]) < [640, 360], 1)
    ok = (za > 0) & (zb > 0) & inside
    n = int(ok.sum())
    F = sign * fundamental_from_cameras(a, b)
    return TwoView(F / np.linalg.norm(F), np.arange(n), np.arange(n), pa[ok], pb[ok], n)


def test_true_location_passes_and_is_snapped():
    a, b = _look([0, 0, 0], [0, 0, 12]), _look([3, 0, 1], [0, 0, 12])
    X = np.array([[1.0, 0.5, 11.0]])
    pa, pb = a.project(X)[0][0], b.project(X)[0][0]
    for sign in (1.0, -1.0):  # the sign of an estimated F is arbitrary
        tv = _pair(a, b, sign)
        q = epipolar_check(tv, pa, pb + [0.0, 3.0], tol_px=8.0)
        assert q is not None
        line = epipolar_lines(tv.F, pa[None])[0]
        assert abs(line[:2] @ q + line[2]) < 1e-6  # on the line
        assert np.linalg.norm(q - pb) < 3.0


def test_off_the_line_and_behind_are_rejected():
    a, b = _look([0, 0, 0], [0, 0, 12]), _look([3, 0, 4], [0, 0, 12])
    tv = _pair(a, b)
    X = np.array([[1.0, 0.5, 11.0]])
    pa, pb = a.project(X)[0][0], b.project(X)[0][0]
    line = epipolar_lines(tv.F, pa[None])[0]
    normal = line[:2] / np.linalg.norm(line[:2])
    assert epipolar_check(tv, pa, pb + 30 * normal, tol_px=8.0) is None  # a repeated texture off the line
    # a point of the same ray behind camera b (0.5 m in front of a, 3.5 m behind b): on the line, wrong side
    ray = a.rays(pa[None])[0]
    Xr = a.center + ray * 0.5  # on a's ray, 0.5 m from a: behind b
    pr, zr = b.project(Xr[None])
    assert zr[0] < 0
    assert abs(line[:2] @ pr[0] + line[2]) / np.linalg.norm(line[:2]) < 1e-6
    assert epipolar_check(tv, pa, pr[0], tol_px=8.0) is None
    assert epipolar_check(tv, pa, pb, tol_px=8.0) is not None  # the true one on the same line passes


def test_propagate_with_check_drops_a_wrong_hop():
    """A hop whose local match lands on a look-alike elsewhere is dropped by the check."""
    rng = np.random.default_rng(1)
    kp = rng.uniform(0, 600, (80, 2))
    desc = rng.normal(size=(80, 16)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    shift = np.array([40.0, 0.0])
    feats = {"a": (kp, desc), "b": (kp + shift, desc)}
    seed = {"a": Located(np.array([300.0, 300.0]), 20, 0.0, 0.0, 0.0)}
    got = propagate(seed, feats, radius_px=200, min_local=8)
    assert "b" in got and np.allclose(got["b"][0].point, [340.0, 300.0], atol=1.0)
    refused = propagate(seed, feats, radius_px=200, min_local=8, check=lambda j, k, pj, pk: None)
    assert "b" not in refused
    kept = propagate(seed, feats, radius_px=200, min_local=8, check=lambda j, k, pj, pk: pk + [0.0, 1.0])
    assert np.allclose(kept["b"][0].point, [340.0, 301.0], atol=1.0)


def _checker(pairs: dict[tuple[str, str], TwoView]):
    def check(a, b, pa, pb):
        tv = pairs.get((a, b))
        return None if tv is None else epipolar_check(tv, pa, pb, tol_px=8.0)

    check.has_geometry = lambda a, b: (a, b) in pairs
    return check


def _liner(pairs: dict[tuple[str, str], TwoView]):
    def line(a, b, p):
        tv = pairs.get((a, b))
        return None if tv is None else epipolar_lines(tv.F, np.asarray(p, float)[None])[0]

    return line


def test_second_line_from_another_photo_when_the_root_has_no_geometry():
    """I_d (the root) seen from too far to share an F with the photo receiving the target: the
    second epipolar line comes from another photo already holding it, so the target still gets
    there, and a look-alike along the first line is still refused."""
    from peer.guidance.target import _checked

    X = np.array([[1.0, 0.5, 11.0]])
    cams = {"root": _look([0, 0, 0], [0, 0, 12]), "src": _look([3, 0, 1], [0, 0, 12]),
            "other": _look([-1, -4, 2], [0, 0, 12]), "dst": _look([6, 0, 3], [0, 0, 12])}
    px = {k: c.project(X)[0][0] for k, c in cams.items()}
    pairs = {(a, "dst"): _pair(cams[a], cams["dst"]) for a in ("src", "other")}
    check = _checker(pairs)
    root = ("root", px["root"])
    others = [("other", px["other"]), ("src", px["src"])]
    line = epipolar_lines(pairs[("src", "dst")].F, px["src"][None])[0]
    along = np.array([-line[1], line[0]]) / np.linalg.norm(line[:2])

    def loc(p):
        return Located(np.asarray(p, float), 20, 0.0, 0.0, 0.0)

    true = _checked(loc(px["dst"] + [1.0, 1.0]), check, "src", "dst", px["src"], root, others)
    assert true is not None and np.linalg.norm(true.point - px["dst"]) < 3.0
    # 60 px along the first line: that line alone accepts it, the second refuses it
    slid = loc(px["dst"] + 60.0 * along)
    assert check("src", "dst", px["src"], slid.point) is not None
    assert _checked(slid, check, "src", "dst", px["src"], root, others) is None
    # no photo with a geometry to dst but the source: no second line, refused (as without others)
    assert _checked(loc(px["dst"]), check, "src", "dst", px["src"], root, [("src", px["src"])]) is None
    assert _checked(loc(px["dst"]), check, "src", "dst", px["src"], root) is None



def test_a_carried_location_needs_a_line_at_an_angle():
    """A target carried to a photo lies on its source's line but may be anywhere along it.
    (Those from an affine fit that no line can pin are kept as leaves, see the end.)
    A second photo behind the source, on nearly the same ray, gives nearly the same line and so
    cannot pin the point: with ``pin_deg`` it does not count, and a point 200 px along the line
    is refused unless a line at an angle agrees (one from a photo off to the side refuses it)."""
    from peer.geometry.ept import crossing_deg as _crossing_deg
    from peer.guidance.target import _checked

    X = np.array([[1.0, 0.5, 11.0]])
    src_c = np.array([3.0, 0.0, 1.0])
    cams = {"src": _look(src_c, [0, 0, 12]), "behind": _look(X[0] + 1.4 * (src_c - X[0]) + [0, 0.08, 0], [0, 0, 12]),
            "side": _look([-1, -4, 2], [0, 0, 12]), "dst": _look([6, 0, 3], [0, 0, 12])}
    px = {k: c.project(X)[0][0] for k, c in cams.items()}
    pairs = {(a, "dst"): _pair(cams[a], cams["dst"]) for a in ("src", "behind", "side")}
    check = _checker(pairs)
    check.line = _liner(pairs)
    first, behind = check.line("src", "dst", px["src"]), check.line("behind", "dst", px["behind"])
    assert _crossing_deg(first, behind) < 1.0 and _crossing_deg(first, check.line("side", "dst", px["side"])) > 10.0
    along = np.array([-first[1], first[0]])

    def loc(p, similar=True):
        return Located(np.asarray(p, float), 3, 0.0, 0.0, 0.0, similar=similar)

    slid = px["dst"] + 200.0 * along
    only_behind = [("behind", px["behind"])]
    # without the angle rule the line from behind vouches for the slid point
    assert _checked(loc(slid), check, "src", "dst", px["src"], None, only_behind) is not None
    assert _checked(loc(slid), check, "src", "dst", px["src"], ("root", px["src"]), only_behind) is not None
    # with it: no line at an angle -> refused; a side line at an angle -> refused (it disagrees)
    assert _checked(loc(slid), check, "src", "dst", px["src"], ("root", px["src"]), only_behind, pin_deg=3.0) is None
    both = only_behind + [("side", px["side"])]
    assert _checked(loc(slid), check, "src", "dst", px["src"], ("root", px["src"]), both, pin_deg=3.0) is None
    true = _checked(loc(px["dst"] + [1.0, 0.0]), check, "src", "dst", px["src"], ("root", px["src"]), both, pin_deg=3.0)
    assert true is not None and np.linalg.norm(true.point - px["dst"]) < 3.0
    # a location from an affine fit of many matches: refused when a line at an angle disagrees; when
    # nothing can pin it, kept by the lines it has but as a leaf (the target goes no further from it)
    assert _checked(loc(slid, similar=False), check, "src", "dst", px["src"], ("root", px["src"]), both,
                    pin_deg=3.0) is None
    leaf = _checked(loc(slid, similar=False), check, "src", "dst", px["src"], ("root", px["src"]), only_behind,
                    pin_deg=3.0)
    assert leaf is not None and leaf.leaf
    kept = _checked(loc(px["dst"], similar=False), check, "src", "dst", px["src"], ("root", px["src"]), both,
                    pin_deg=3.0)
    assert kept is not None and not kept.leaf


def test_direct_location_from_few_matches_needs_a_second_direct_photo():
    """Photos matched to I_d directly: one located by a few matches' similarities is only on I_d's
    line; another direct photo with a geometry to it at an angle keeps the true point and drops
    one slid 200 px along the line; with no such photo it is dropped; affine ones are kept."""
    from peer.guidance.target import pinned_direct

    X = np.array([[1.0, 0.5, 11.0]])
    cams = {"id": _look([3, 0, 1], [0, 0, 12]), "side": _look([-1, -4, 2], [0, 0, 12]),
            "dst": _look([6, 0, 3], [0, 0, 12])}
    px = {k: c.project(X)[0][0] for k, c in cams.items()}
    pairs = {(a, "dst"): _pair(cams[a], cams["dst"]) for a in ("id", "side")}
    check = _checker(pairs)
    check.line = _liner(pairs)
    line = check.line("id", "dst", px["id"])
    along = np.array([-line[1], line[0]])

    def direct(p_dst, side=True):
        d = {"id": Located(px["id"], 10**6, 0.0, 0.0, 0.0),
             "dst": Located(np.asarray(p_dst, float), 3, 0.0, 0.0, 0.0, similar=True, line=line)}
        if side:
            d["side"] = Located(px["side"], 20, 0.0, 0.0, 0.0)
        return d

    kept = pinned_direct(direct(px["dst"]), check, "id", 3.0)
    assert set(kept) == {"id", "dst", "side"} and np.linalg.norm(kept["dst"].point - px["dst"]) < 3.0
    assert set(pinned_direct(direct(px["dst"] + 200.0 * along), check, "id", 3.0)) == {"id", "side"}
    assert set(pinned_direct(direct(px["dst"], side=False), check, "id", 3.0)) == {"id"}
    assert set(pinned_direct(direct(px["dst"] + 200.0 * along), check, "id", 0.0)) == {"id", "dst", "side"}


def test_the_target_is_not_carried_on_from_a_leaf():
    """A photo whose location no second line could pin is a leaf: the target is not carried from it
    to further photos, nor is it a reference for their checks."""
    from peer.guidance.target import _refs

    rng = np.random.default_rng(2)
    kp = rng.uniform(0, 600, (80, 2))

    def unit(n):
        d = rng.normal(size=(n, 16)).astype(np.float32)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    desc_bc = unit(80)  # c matches b only; a looks like neither
    feats = {"a": (kp, unit(80)), "b": (kp + [40.0, 0.0], desc_bc), "c": (kp + [80.0, 0.0], desc_bc)}
    a = Located(np.array([300.0, 300.0]), 30, 0.0, 0.0, 0.0)

    def b(leaf):
        return Located(np.array([340.0, 300.0]), 20, 0.0, 0.0, 0.0, leaf=leaf)

    got = propagate({"a": a, "b": b(False)}, feats, radius_px=200, min_local=8)
    assert np.allclose(got["c"][0].point, [380.0, 300.0], atol=1.0)
    assert "c" not in propagate({"a": a, "b": b(True)}, feats, radius_px=200, min_local=8)
    assert [r[0] for r in _refs({"a": (a, 0), "b": (b(True), 1)})] == ["a"]


def test_the_target_is_carried_on_later_from_photos_that_hold_it():
    """propagate(start=...) carries on from photos an earlier call reached (hops counted on), as the
    session does for the photos a new view overlaps: c gets the target from b (carried earlier),
    exactly where a chain a -> b -> c puts it."""
    rng = np.random.default_rng(3)
    kp = rng.uniform(0, 600, (80, 2))
    desc = rng.normal(size=(80, 16)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    other = rng.normal(size=(80, 16)).astype(np.float32)
    other /= np.linalg.norm(other, axis=1, keepdims=True)
    a = {"a": Located(np.array([300.0, 300.0]), 30, 0.0, 0.0, 0.0)}
    first = propagate(a, {"a": (kp, other), "b": (kp + [40.0, 0.0], desc)}, radius_px=200, min_local=8)
    assert "b" not in first  # a looks like nothing else
    b = Located(np.array([340.0, 300.0]), 20, 0.0, 0.0, 0.0)
    feats = {"a": (kp, other), "b": (kp + [40.0, 0.0], desc), "c": (kp + [70.0, 10.0], desc)}
    got = propagate(a, feats, radius_px=200, min_local=8, start={"b": (b, 2)})
    assert np.allclose(got["c"][0].point, [370.0, 310.0], atol=1.0) and got["c"][1] == 3
    assert got["b"] == (b, 2) and got["a"][1] == 0
    assert "c" not in propagate(a, {k: feats[k] for k in "ac"}, radius_px=200, min_local=8)  # not from a
