"""Where the real photo sets are found (simulations.scenario.data), `crowd --data` errors, and the
harness's in-process peers refusing process faults."""

from __future__ import annotations

from pathlib import Path

import pytest

from peer.net.launch import wait_until
from simulations.scenario import Scenario, ScenarioConfig, ScenarioError
from simulations.scenario.data import DATA_ENV, data_dir, real_photos, write_folder


def _fake_sets(root: Path) -> Path:
    """root/shared/data/lund-door/images with two tiny photos."""
    import numpy as np

    d = root / "shared" / "data"
    write_folder(d / "lund-door" / "images", [np.full((40, 60, 3), v, np.uint8) for v in (50, 150)], "p")
    return d


def test_data_dir_order_given_env_then_cwd(tmp_path, monkeypatch) -> None:
    data = _fake_sets(tmp_path)
    monkeypatch.delenv(DATA_ENV, raising=False)
    assert data_dir(data, "lund-door") == data
    with pytest.raises(FileNotFoundError, match=r"photo set 'nope' not found; looked in .* \(--data\)"):
        data_dir(data, "nope")
    monkeypatch.setenv(DATA_ENV, str(data))
    assert data_dir(None, "lund-door") == data
    monkeypatch.setenv(DATA_ENV, str(tmp_path / "missing"))
    with pytest.raises(FileNotFoundError, match=rf"\${DATA_ENV}\): give --data DIR or set \${DATA_ENV}"):
        data_dir(None, "lund-door")
    monkeypatch.delenv(DATA_ENV)
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")  # ../shared/data from the current directory
    assert data_dir(None, "lund-door") == Path.cwd().parent / "shared" / "data"
    imgs = real_photos("lund-door", [1, 0], scale=0.5)
    assert [im.shape for im in imgs] == [(20, 30, 3)] * 2 and imgs[0].mean() > imgs[1].mean()


def test_crowd_without_the_photo_sets_is_a_one_line_error(tmp_path, monkeypatch, capsys) -> None:
    from peer.cli import main

    monkeypatch.delenv(DATA_ENV, raising=False)
    # the photo-folder crowd (--scene real) needs the real sets; the default world crowd does not read --data
    assert main(["crowd", "--scene", "real", "--data", str(tmp_path / "none")]) == 1
    assert capsys.readouterr().err.strip().splitlines() == [
        f"havealook crowd: error: photo set 'lund-door' not found; looked in {tmp_path / 'none'} (--data): "
        f"give --data DIR or set ${DATA_ENV}"]
    # --data with a world scene (the default) is refused in one line, before any peer starts
    assert main(["crowd", "--data", str(tmp_path / "none")]) != 0
    assert capsys.readouterr().err.strip().splitlines() == [
        "havealook crowd: error: --data is where the real photo sets are, for --scene real (not --scene urban3)"]


def test_in_process_peers_join_and_refuse_process_faults(tmp_path) -> None:
    with Scenario(tmp_path, ScenarioConfig(observer=False)) as s:
        a = s.local("ann", db=":memory:")
        b = s.local("ben", db=":memory:")
        s.wait("present:ann", timeout_s=30)  # seen by ben (no observer: the peers' own view)
        # and ben by ann: presence needs a verified heartbeat each way, which comes up to 2 s apart
        assert a.wire is not None and wait_until(lambda: "ben" in a.present(), 30), (a.present(), b.present())
        with pytest.raises(ScenarioError, match="in-process peer"):
            s.kill("ann")
        with pytest.raises(ScenarioError, match="already in the scenario"):
            s.local("ann")
        with pytest.raises(ScenarioError, match="no observer"):
            s.look("ann", photo="x")
    assert a.wire is None and b.wire is None  # closed with the scenario
