"""A look answered by `peer --photos` peers over real Zenoh on 127.0.0.1 (lund-door photos): the peer
whose folder has cameras.json gives a turn in degrees that matches the ground truth; the same kind
of peer without one gives a direction only (rotation_deg None), as every photo peer did before."""

from __future__ import annotations

import shutil
import time
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from _net_util import SECRET, SESSION

from peer.config import NetworkConfig
from peer.geometry.rotation import axis_angle_to_center
from peer.intrinsics import read_cameras_json, read_colmap_text
from peer.net.launch import wait_until
from peer.net.node import ACCEPTED, Peer
from peer.net.zenoh_config import free_port, make_config
from peer.sources.folder import FolderSource

pytestmark = [pytest.mark.network, pytest.mark.slow, pytest.mark.realdata]

SCALE = 0.25  # 1296x1936 -> 324x484: quick SIFT and store on 2 cores
QUIET_NET = replace(NetworkConfig(), keep_jpegs=False)
TARGET = (0.25 * 324, 0.3 * 484)  # Alice's target pixel in her (scaled) photo, off its centre: a real turn


def _copy(src: Path, names: list[str], dest: Path) -> Path:
    dest.mkdir(parents=True)
    for n in names:
        img = cv2.imread(str(src / "images" / n))
        cv2.imwrite(str(dest / n), cv2.resize(img, None, fx=SCALE, fy=SCALE, interpolation=cv2.INTER_AREA))
    return dest


def _true_turn(
    lund: Path, target_name: str, target_px: np.ndarray, live_name: str, K_live: np.ndarray, size: tuple[int, int]
) -> float:
    """Degrees the live camera must turn to centre the scene point at target_px (full-size pixels) of
    the target photo, by ground truth: the model's 3D points seen within 40 px of it (median), projected."""
    model = read_colmap_text(lund / "colmap_ground_truth")
    X = np.array(
        [
            ln.split()[1:4]
            for ln in (lund / "colmap_ground_truth" / "points3D.txt").read_text().splitlines()
            if ln and not ln.startswith("#")
        ],
        float,
    )
    t_cam = model[target_name]
    xc = X @ t_cam.R.T + t_cam.t
    px = xc[:, :2] / xc[:, 2:] * [t_cam.K[0, 0], t_cam.K[1, 1]] + t_cam.K[:2, 2]
    near = (np.linalg.norm(px - target_px, axis=1) < 40) & (xc[:, 2] > 0)
    assert near.sum() >= 5
    P = np.median(X[near], axis=0)
    live = model[live_name]
    q = live.R @ P + live.t
    p_full = q[:2] / q[2] * [live.K[0, 0], live.K[1, 1]] + live.K[:2, 2]
    w, h = size
    return axis_angle_to_center(K_live, p_full * SCALE, np.array([w / 2.0, h / 2.0]))[1]


def test_photo_peer_answers_with_a_turn_in_degrees(shared_data: Path, tmp_path: Path) -> None:
    lund = shared_data / "lund-door"
    names = sorted(p.name for p in (lund / "images").glob("*.JPG"))
    with_k = _copy(lund, names[:6], tmp_path / "alice" / "images")  # live view: DSC_0006
    shutil.copy(lund / "cameras.json", tmp_path / "alice" / "cameras.json")
    no_k = _copy(lund, names[6:], tmp_path / "bob" / "images")  # live view: DSC_0012, no K anywhere
    a_src, b_src = FolderSource(with_k), FolderSource(no_k)
    assert a_src.K is not None and b_src.K is None
    seed = f"tcp/127.0.0.1:{free_port()}"
    with Peer(SESSION, SECRET, "alice", zconf=make_config("peer", [seed], []), source=a_src, net=QUIET_NET) as a:
        with Peer(
            SESSION, SECRET, "bob", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]), source=b_src, net=QUIET_NET
        ) as b:
            a.publish_source_photos()
            b.publish_source_photos()
            for p in (a, b):
                assert p.wait_for_photos(12, 120), p.status()
                assert wait_until(lambda p=p: (p.status()["store_state"].get("words") or 0) > 0, 60)
            with Peer(
                SESSION, SECRET, "asker", zconf=make_config("peer", ["tcp/127.0.0.1:0"], [seed]), replica=False
            ) as asker:
                assert wait_until(lambda: asker.present() >= {"alice", "bob"}, 20)
                time.sleep(0.5)
                h = asker.look("alice.DSC_0001", target=TARGET)
                assert h.wait(120), h.summary()
                ups = {who: [u for u in us if u.state != ACCEPTED] for who, us in h.updates.items()}
                h.close()
    a_step, b_step = ups["alice"][0], ups["bob"][0]
    print(
        f"\nalice: {a_step.state} turn={a_step.rotation_deg} point={a_step.point}; "
        f"bob: {b_step.state} turn={b_step.rotation_deg} point={b_step.point}"
    )
    assert b_step.direction is not None and b_step.rotation_deg is None  # no K: a direction, no degrees
    assert a_step.point is not None and a_step.rotation_deg is not None
    w, h_px = cv2.imread(str(with_k / names[5])).shape[1::-1]
    truth = _true_turn(lund, names[0], np.array(TARGET) / SCALE, names[5], a_src.K, (w, h_px))
    K_gt = read_cameras_json(lund / "cameras.json")[names[5]].K
    np.testing.assert_allclose(a_src.K, np.diag([SCALE, SCALE, 1]) @ K_gt)
    print(f"ground truth turn for alice's view: {truth:.2f} deg")
    assert truth > 5.0  # a real turn, not the centre already
    assert abs(a_step.rotation_deg - truth) < 1.0, (a_step.rotation_deg, truth)
