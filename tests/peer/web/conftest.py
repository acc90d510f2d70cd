"""Fixtures of the web gateway tests: a gateway on loopback with its Zenoh peer, and a Python peer
of the same session beside it."""

from __future__ import annotations

import pytest
from _web_util import SECRET, SESSION, make_gateway

from peer.config import NetworkConfig
from peer.net.node import Peer
from peer.net.zenoh_config import free_port, make_config


@pytest.fixture
def gateway(tmp_path):
    gw, ep = make_gateway(tmp_path)
    gw.start()
    gw.endpoint = ep
    try:
        yield gw
    finally:
        gw.stop()


@pytest.fixture
def python_peer(tmp_path, gateway):
    """A Python peer of the session connected to the gateway (its own replica)."""
    net = NetworkConfig()
    p = Peer(SESSION, SECRET, "alice", db=tmp_path / "alice.sqlite",
             zconf=make_config("peer", [f"tcp/127.0.0.1:{free_port()}"], [gateway.endpoint], net), net=net)
    p.open()
    try:
        yield p
    finally:
        p.close()
