"""COLMAP text models: lund-door's against its ground-truth cameras.json and its own 3D points; every
camera model's K; quaternions; malformed files give one line naming file and line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from peer.intrinsics import IntrinsicsError, read_cameras_json, read_colmap_text
from peer.intrinsics.camera_info import quat_to_rotation, rotation_to_quat
from peer.intrinsics.colmap_text import read_cameras_txt, read_images_txt


@pytest.fixture(scope="module")
def lund(shared_data: Path) -> Path:
    d = shared_data / "lund-door"
    if not (d / "colmap_ground_truth" / "images.txt").is_file():
        pytest.skip(f"lund-door's COLMAP model not found in {d}")
    return d


@pytest.mark.realdata
def test_lund_door_model_matches_ground_truth_cameras(lund: Path) -> None:
    model = read_colmap_text(lund / "colmap_ground_truth")
    truth = read_cameras_json(lund / "cameras.json")
    assert sorted(model) == sorted(truth) and len(model) == 12
    for name, gt in truth.items():
        got = model[name]
        np.testing.assert_allclose(got.K, gt.K, atol=1e-9)
        np.testing.assert_allclose(got.R, gt.R, atol=1e-6)  # cameras.json has R to about 1e-7
        np.testing.assert_allclose(got.t, gt.t, atol=1e-9)
        assert (got.width, got.height, got.model) == (1296, 1936, "SIMPLE_RADIAL")
        assert got.distortion == pytest.approx((-0.0336422,))
        np.testing.assert_allclose(got.R @ got.R.T, np.eye(3), atol=1e-9)


def _observations(images_txt: Path) -> dict[str, np.ndarray]:
    """image NAME -> (N, 3) x, y, point3D id, parsed here independently of the reader."""
    lines = [ln for ln in images_txt.read_text().splitlines() if not ln.startswith("#")]
    out = {}
    for head, pts in zip(lines[0::2], lines[1::2], strict=True):
        out[head.split()[9]] = np.array(pts.split(), float).reshape(-1, 3)
    return out


@pytest.mark.realdata
def test_lund_door_pose_convention_reprojects_its_3d_points(lund: Path) -> None:
    """x ~ K (R X + t) with R, t world-to-camera: the model's own 3D points land on their observed
    2D points (median < 0.5 px once SIMPLE_RADIAL's k is applied), which a camera-to-world or
    transposed reading would miss by hundreds of pixels."""
    d = lund / "colmap_ground_truth"
    model = read_colmap_text(d)
    pts = {}
    for line in (d / "points3D.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            tok = line.split()
            pts[int(tok[0])] = np.array(tok[1:4], float)
    for name, obs in list(_observations(d / "images.txt").items())[:4]:
        cam = model[name]
        seen = obs[obs[:, 2] >= 0]
        X = np.array([pts[int(i)] for i in seen[:, 2]])
        xc = X @ cam.R.T + cam.t
        xn = xc[:, :2] / xc[:, 2:]
        xn = xn * (1 + cam.distortion[0] * (xn**2).sum(1, keepdims=True))
        px = xn * [cam.K[0, 0], cam.K[1, 1]] + cam.K[:2, 2]
        err = np.linalg.norm(px - seen[:, :2], axis=1)
        assert len(err) > 1000 and np.median(err) < 0.5, (name, np.median(err))


@pytest.mark.parametrize(
    "line, K",
    [
        ("SIMPLE_PINHOLE 640 480 500 320 240", [[500, 0, 320], [0, 500, 240]]),
        ("PINHOLE 640 480 500 510 321 241", [[500, 0, 321], [0, 510, 241]]),
        ("SIMPLE_RADIAL 640 480 500 320 240 0.01", [[500, 0, 320], [0, 500, 240]]),
        ("RADIAL 640 480 500 320 240 0.01 -0.002", [[500, 0, 320], [0, 500, 240]]),
        ("OPENCV 640 480 500 510 321 241 0.01 0.02 0.001 0.002", [[500, 0, 321], [0, 510, 241]]),
        ("opencv_fisheye 640 480 500 510 321 241 0.01 0.02 0.03 0.04", [[500, 0, 321], [0, 510, 241]]),
    ],
)
def test_camera_models_give_k(tmp_path: Path, line: str, K: list) -> None:
    (tmp_path / "cameras.txt").write_text(f"# a comment\n\n7 {line}\n")
    cam = read_cameras_txt(tmp_path / "cameras.txt")[7]
    np.testing.assert_array_equal(cam.K, np.array([*K, [0, 0, 1]], float))
    n_dist = {"SIMPLE_PINHOLE": 0, "PINHOLE": 0, "SIMPLE_RADIAL": 1, "RADIAL": 2}.get(cam.model, 4)
    assert len(cam.distortion) == n_dist and (cam.width, cam.height) == (640, 480)


def test_images_txt_with_empty_observation_lines(tmp_path: Path) -> None:
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    (tmp_path / "images.txt").write_text(
        "# header\n"
        f"1 {' '.join(map(str, q))} 1 2 3 1 a.jpg\n"
        "\n"  # no observations
        "2 1 0 0 0 0 0 0 1 sub/b c.jpg\n"  # a NAME with a folder and a space
        "10.5 20.5 -1 30 40 7\n"
    )
    ims = read_images_txt(tmp_path / "images.txt")
    assert sorted(ims) == ["a.jpg", "sub/b c.jpg"]
    np.testing.assert_allclose(ims["a.jpg"].R, quat_to_rotation(q))
    np.testing.assert_array_equal(ims["a.jpg"].t, [1, 2, 3])
    np.testing.assert_array_equal(ims["sub/b c.jpg"].R, np.eye(3))


def test_quaternions_round_trip() -> None:
    rng = np.random.default_rng(0)
    qs = list(rng.normal(size=(200, 4))) + [np.array([0.0, 1, 0, 0]), np.array([1e-9, 0, 0.6, 0.8])]
    for q in qs:
        q = q / np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        R = quat_to_rotation(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        back = rotation_to_quat(R)
        np.testing.assert_allclose(quat_to_rotation(back), R, atol=1e-12)
        if q[0] > 1e-6:
            np.testing.assert_allclose(back, q, atol=1e-9)


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("# c\n1 SIMPLE_RADIAL 1296 1936 2435.38 648 968\n", 2, "SIMPLE_RADIAL needs 4 parameters, got 3"),
        ("1 KANNALA 10 10 1 2 3\n", 1, "unknown camera model 'KANNALA'"),
        ("\n\n1 PINHOLE 640 480 500 five 320 240\n", 3, "not a number"),
        ("1 PINHOLE 640\n", 1, "expected CAMERA_ID MODEL WIDTH HEIGHT"),
        ("1 PINHOLE 640 480 500 500 320 240\n1 PINHOLE 640 480 500 500 320 240\n", 2, "appears twice"),
        ("1 SIMPLE_PINHOLE 640 480 -5 320 240\n", 1, "focal length must be positive"),
    ],
)
def test_malformed_cameras_txt_names_file_and_line(tmp_path: Path, text: str, line: int, words: str) -> None:
    p = tmp_path / "cameras.txt"
    p.write_text(text)
    with pytest.raises(IntrinsicsError) as exc:
        read_cameras_txt(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}:{line}: ") and words in msg and "\n" not in msg, msg


@pytest.mark.parametrize(
    "text, line, words",
    [
        ("1 1 0 0 0 0 0 0 1\n\n", 1, "expected IMAGE_ID QW"),
        ("# c\n1 1 0 0 x 0 0 0 1 a.jpg\n\n", 2, "not a number"),
        ("1 0 0 0 0 0 0 0 1 a.jpg\n\n", 1, "quaternion"),
        ("1 1 0 0 0 0 0 0 1 a.jpg\n\n2 1 0 0 0 0 0 0 1 a.jpg\n\n", 3, "appears twice"),
    ],
)
def test_malformed_images_txt_names_file_and_line(tmp_path: Path, text: str, line: int, words: str) -> None:
    p = tmp_path / "images.txt"
    p.write_text(text)
    with pytest.raises(IntrinsicsError) as exc:
        read_images_txt(p)
    assert str(exc.value).startswith(f"{p}:{line}: ") and words in str(exc.value), str(exc.value)


def test_image_naming_a_missing_camera(tmp_path: Path) -> None:
    (tmp_path / "cameras.txt").write_text("1 SIMPLE_PINHOLE 640 480 500 320 240\n")
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 0 2 a.jpg\n\n")
    with pytest.raises(IntrinsicsError, match="names camera 2, not in cameras.txt"):
        read_colmap_text(tmp_path)


def test_cameras_json_is_the_same_convention(tmp_path: Path) -> None:
    """A cameras.json written from a COLMAP model (as ../shared/data does) reads back to the same K, R, t."""
    K = [[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]
    R = quat_to_rotation([0.9, 0.1, -0.3, 0.2])
    doc = {"cameras": {"a.jpg": {"K": K, "R": R.tolist(), "t": [1, 2, 3], "width": 640, "height": 480}}}
    (tmp_path / "cameras.json").write_text(json.dumps(doc))
    got = read_cameras_json(tmp_path / "cameras.json")["a.jpg"]
    np.testing.assert_array_equal(got.K, K)
    np.testing.assert_array_equal(got.R, R)
