"""cameras.json: read, found beside a folder, and one clear line naming file and line when malformed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from peer.intrinsics import IntrinsicsError, find_cameras_json, read_cameras_json
from peer.intrinsics.cameras_json import known_K

K = [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]


def _write(p: Path, cameras: dict) -> Path:
    p.write_text(json.dumps({"convention": "x ~ K (R X + t)", "cameras": cameras}, indent=1))
    return p


def test_read_and_find(tmp_path: Path) -> None:
    (tmp_path / "images").mkdir()
    _write(tmp_path / "cameras.json", {"a.jpg": {"K": K, "width": 640, "height": 480}, "b.jpg": {"K": K}})
    assert find_cameras_json(tmp_path / "images") == tmp_path / "cameras.json"  # the parent's
    cams = read_cameras_json(tmp_path / "cameras.json")
    assert cams["a.jpg"].width == 640 and cams["b.jpg"].width is None and not cams["a.jpg"].has_pose
    np.testing.assert_array_equal(known_K(tmp_path / "images")["b.jpg"], K)
    assert known_K(tmp_path / "images" / "nothing-here") == {}  # no cameras.json: no K, no error


@pytest.mark.parametrize(
    "text, line, words",
    [
        ('{"cameras": {"a.jpg": {"K": [[1,0,0],[0,1,0],[0,0,1]]},\n}}', 2, "not valid JSON"),
        ("[1, 2]", 1, '"cameras"'),
        (
            '{\n "cameras": {\n  "a.jpg": {"K": [[1,0,0],[0,1,0],[0,0,1]]},\n  "b.jpg": {"R": 1}\n }\n}',
            4,
            "'b.jpg': entry has no K",
        ),
        ('{"cameras": {\n"a.jpg": {"K": [[1,0],[0,1]]}}}', 2, "K must be 3x3"),
        ('{"cameras": {\n"a.jpg": {"K": [[1,0,0],[0,1,0],[0,0,1]], "R": [[1,0,0],[0,1,0],[0,0,1]]}}}', 2, "R and t"),
        ('{"cameras": {\n\n"a.jpg": {"K": [[1,0,0],[0,1,0],[0,0,1]], "width": -3}}}', 3, "width must be a positive"),
        ('{"cameras": {"a.jpg": {"K": [[0,0,0],[0,1,0],[0,0,1]]}}}', 1, "positive focal"),
    ],
)
def test_malformed_names_file_and_line(tmp_path: Path, text: str, line: int, words: str) -> None:
    p = tmp_path / "cameras.json"
    p.write_text(text)
    with pytest.raises(IntrinsicsError) as exc:
        read_cameras_json(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}:{line}: ") and words in msg and "\n" not in msg, msg


def test_missing_file_given(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="cameras file not found"):
        known_K(tmp_path, tmp_path / "nope.json")
