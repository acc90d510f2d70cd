"""Helpers of the web gateway tests (tests/peer/web): a gateway on loopback, plain http
(localhost is a secure context)."""

from __future__ import annotations

from dataclasses import replace

from peer.config import NetworkConfig
from peer.net.zenoh_config import free_port, make_config
from peer.web.config import WebConfig
from peer.web.gateway import Gateway

SESSION = "webtest"
SECRET = "correct horse battery staple"


def make_gateway(tmp_path, **config) -> tuple[Gateway, str]:
    """An unstarted gateway on 127.0.0.1 (any free HTTP port) and its Zenoh endpoint."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    net = NetworkConfig()
    gw = Gateway(SESSION, SECRET, "gw", db=tmp_path / "gw.sqlite", zconf=make_config("peer", [ep], [], net), net=net,
                 config=replace(WebConfig(), **{"http_port": 0, "tls": False, **config}))
    return gw, ep


