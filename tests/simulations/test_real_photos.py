"""Real photo sets and the virtual phone agree with the ground-truth cameras of herz-jesus-p25."""

from __future__ import annotations

import json

import numpy as np
import pytest

from peer.geometry.camera import fundamental_from_cameras
from simulations.match_quality import epipolar_distance, ratio_matches, sift_features
from simulations.real_photos import VirtualPhone, load_photo_set
from simulations.rotating import yaw_pitch


def test_load_photo_set(shared_data):
    ps = load_photo_set(shared_data / "herz-jesus-p25")
    assert len(ps.names) == 25 and ps.names[0] == "0000.jpg"
    cam = ps.cameras["0000.jpg"]
    assert (cam.width, cam.height) == (1536, 1024)
    assert ps.image("0000.jpg").shape == (1024, 1536, 3)
    assert load_photo_set("herz-jesus-p25", root=shared_data).names == ps.names


def test_bad_sets_give_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="cameras.json"):
        load_photo_set(tmp_path / "nothing")
    (tmp_path / "cameras.json").write_text("{not json")
    with pytest.raises(ValueError, match="malformed"):
        load_photo_set(tmp_path)
    (tmp_path / "cameras.json").write_text(
        json.dumps(
            {
                "cameras": {
                    "a.jpg": {
                        "K": [[1, 0, 0], [0, 1, 0], [0, 0, 1]],
                        "R": np.eye(3).tolist(),
                        "t": [0, 0, 0],
                        "width": 4,
                        "height": 4,
                    }
                }
            }
        )
    )
    ps = load_photo_set(tmp_path)
    with pytest.raises(ValueError, match="cannot read"):
        ps.image("a.jpg")


def test_virtual_phone_crop_geometry(shared_data):
    ps = load_photo_set(shared_data / "herz-jesus-p25")
    img = ps.image("0005.jpg")
    phone = VirtualPhone(img, ps.cameras["0005.jpg"], x0=100, y0=200, width=1280, height=720)
    # unrotated: the frame is exactly the crop
    assert np.array_equal(phone.frame(), img[200:920, 100:1380])
    with pytest.raises(ValueError, match="leaves"):
        VirtualPhone(img, ps.cameras["0005.jpg"], x0=400, y0=0)
    # after a rotation, a world point projects in the phone where H^-1 maps its photo pixel
    phone.rotate(yaw_pitch(8, -3, 1))
    X = np.array([[0.5, 1.0, 10.0], [-2.0, 0.0, 12.0]]) @ ps.cameras["0005.jpg"].R + ps.cameras["0005.jpg"].center
    p_photo, _ = ps.cameras["0005.jpg"].project(X)
    p_phone, _ = phone.camera.project(X)
    q = np.c_[p_phone, np.ones(2)] @ phone.homography().T
    assert np.allclose(q[:, :2] / q[:, 2:3], p_photo, atol=1e-6)


@pytest.mark.realdata
def test_rotated_virtual_phone_matches_ground_truth(shared_data):
    ps = load_photo_set(shared_data / "herz-jesus-p25")
    a, b = "0010.jpg", "0011.jpg"
    phone = VirtualPhone(ps.image(a), ps.cameras[a], x0=128, y0=152)
    frames = phone.rotate(yaw_pitch(6, 4, 3), steps=2)
    assert len(frames) == 2
    view, cam = phone.capture_photo()
    assert view.shape == (720, 1280, 3) and phone.valid().mean() > 0.8
    ka, da = sift_features(view)
    kb, db = sift_features(ps.image(b))
    ia, ib = ratio_matches(da, db)
    assert len(ia) > 200
    d = epipolar_distance(fundamental_from_cameras(cam, ps.cameras[b]), ka[ia], kb[ib])
    import cv2

    _, mask = cv2.findFundamentalMat(ka[ia], kb[ib], cv2.USAC_MAGSAC, 1.0, 0.999)
    inl = mask.ravel() == 1
    assert inl.sum() > 100
    assert np.median(d[inl]) < 1.0
    # the wrong camera (unrotated crop) does not fit: the check can fail
    wrong = ps.cameras[a].cropped(128, 152, 1280, 720)
    d_wrong = epipolar_distance(fundamental_from_cameras(wrong, ps.cameras[b]), ka[ia], kb[ib])
    assert np.median(d_wrong[inl]) > 5.0
