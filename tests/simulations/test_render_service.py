"""A world seat rendered by the shared render service (its own process, a Unix socket) gets the
same photos and frames, bit for bit, as a seat that builds its World in-process."""

from __future__ import annotations

import numpy as np
import pytest

from simulations import render_service as rs
from simulations.sources import WorldSource


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    svc = rs.RenderService(tmp_path_factory.mktemp("render"), warm=("park1", 0))
    yield svc
    svc.close()


def test_remote_seat_renders_the_same_photos_and_frames(service, monkeypatch):
    local = WorldSource("park1", seat=1, seats=5, photos_per_seat=2, seed=0)
    for k, v in service.env().items():
        monkeypatch.setenv(k, v)
    remote = WorldSource("park1", seat=1, seats=5, photos_per_seat=2, seed=0)
    try:
        assert isinstance(remote.world, rs.RemoteWorld) and not isinstance(local.world, rs.RemoteWorld)
        assert remote.world.n_photos == local.world.n_photos
        lp, rp = list(local.photos()), list(remote.photos())
        assert [p.photo_id for p in lp] == [p.photo_id for p in rp] and len(lp) == 2
        for a, b in zip(lp, rp, strict=True):
            assert np.array_equal(a.image, b.image) and np.array_equal(a.K, b.K)
        assert np.array_equal(local.frame(), remote.frame())
        turn = np.array([[0.9961947, 0.0, 0.0871557], [0.0, 1.0, 0.0], [-0.0871557, 0.0, 0.9961947]])  # 5 deg yaw
        local.rotate(turn)
        remote.rotate(turn)
        a, b = local.capture(), remote.capture()
        assert a.shape == (720, 1280, 3) and np.array_equal(a, b)
        assert local.report() == remote.report()
    finally:
        remote.close()
        local.close()


def test_a_bad_request_is_an_error_not_a_hang(service):
    w = rs.RemoteWorld(service.address, "park1", 0, bytes.fromhex(service.key))
    try:
        with pytest.raises(RuntimeError, match="out of range"):
            w.photo(10**6)
        assert w.n_photos > 0  # the connection still serves
        assert len(w.bob_cameras(2)) == 2
    finally:
        w.close()


def test_the_service_costs_its_own_process(service):
    mem = service.memory_mb()
    assert mem["peak_rss_mb"] is not None and mem["peak_rss_mb"] > 50  # it holds the World, not the seat


def test_the_service_starts_in_a_folder_not_made_yet(tmp_path):
    svc = rs.RenderService(tmp_path / "not" / "yet")
    try:
        w = rs.RemoteWorld(svc.address, "park1", 0, bytes.fromhex(svc.key))
        assert w.n_photos > 0
        w.close()
    finally:
        svc.close()
