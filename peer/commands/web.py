"""`havealook web`: a gateway that phones join from a browser.

    havealook web --session S --secret K [--connect E] [--listen E] [--http HOST:PORT] [--db FILE]
                  [--photos DIR | --world SCENE] [--cert FILE --key FILE] [--json] [--plain-http]

One peer of the session (its own store replica, the usual signing and catch-up) plus an HTTPS +
WebSocket server. Each phone that opens the join URL is a member of the session under its own id.
Prints the join URL on a line of its own (--json: the first line is {"url": ...}), then a QR code
of it; runs until SIGINT/SIGTERM (or --duration seconds). Default --http 127.0.0.1:8443; a LAN
address (e.g. --http 192.168.1.20:8443) is the user's explicit choice. Without --cert/--key the
gateway makes a self-signed certificate once and keeps it in <db>.tls/ (or ./havealook-web.tls/).
"""

from __future__ import annotations

import argparse
import json
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

from peer.commands.peer import guidance_config
from peer.commands.session_options import add_session_arguments, secret_of
from peer.config import NetworkConfig
from peer.net import zenoh_config
from peer.web.config import WebConfig


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("web", help="a gateway that phones join from a browser", description=__doc__,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    add_session_arguments(p)
    d = WebConfig()
    p.add_argument("--id", dest="gateway_id", default=None, help="gateway peer id (default: random)")
    p.add_argument("--http", default=f"{d.http_host}:{d.http_port}", metavar="HOST:PORT",
                   help="address of the web server (default %(default)s; port 0: any free port)")
    p.add_argument("--db", default=None, help="SQLite file of the gateway's store (default: ./<id>.sqlite)")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--photos", metavar="DIR", help="share the photos of this folder from the gateway")
    src.add_argument("--world", metavar="SCENE", help="share a synthetic world seat's photos (plug-in 'world')")
    p.add_argument("--cert", default=None, help="TLS certificate (PEM); with --key")
    p.add_argument("--key", default=None, help="TLS private key (PEM); with --cert")
    p.add_argument("--plain-http", action="store_true",
                   help="no TLS (only for 127.0.0.1: localhost is a secure context, a LAN address is not)")
    p.add_argument("--json", action="store_true", help='first line {"url": ...}, no QR code')
    p.add_argument("--duration", type=float, default=None, help="leave after this many seconds")
    p.add_argument("--guidance", action="append", default=[], metavar="FIELD=VALUE",
                   help="a GuidanceConfig field for the phones' guidance (repeatable)")
    p.set_defaults(func=run)


def parse_http(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"--http {text!r}: expected HOST:PORT")
    return host.strip("[]"), int(port)


def run(args: argparse.Namespace) -> int:
    # heavy imports here, not at the top: they keep `havealook --help` fast
    import segno

    from peer.sources.options import SourceOptions, make_source
    from peer.web.cert import ensure_certificate
    from peer.web.gateway import Gateway

    secret = secret_of(args)
    host, port = parse_http(args.http)
    if args.plain_http and host not in ("127.0.0.1", "localhost", "::1"):
        raise ValueError("--plain-http only on a loopback address: phones give the camera to secure pages only")
    if (args.cert is None) != (args.key is None):
        raise ValueError("--cert and --key go together")
    config = replace(WebConfig(), http_host=host, http_port=port, tls=not args.plain_http)
    gw_id = args.gateway_id or None
    db = args.db or f"{gw_id or 'havealook-web'}.sqlite"
    cert = None
    if config.tls:
        if args.cert:
            cert = (Path(args.cert), Path(args.key))
        else:
            cert = ensure_certificate(Path(db + ".tls"), [host], config.cert_days)
    source = None
    if args.photos or args.world:
        source = make_source(SourceOptions(photos=args.photos, world=args.world))
    net = NetworkConfig()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    gw = Gateway(args.session, secret, gw_id, db=db, zconf=zenoh_config.config_from_args(args, net), net=net,
                 guidance=guidance_config(args.guidance), config=config, cert=cert, source=source)
    url = gw.start()
    try:
        if args.json:
            print(json.dumps({"url": url, "gateway": gw.gateway_id, "session": args.session}), flush=True)
        else:
            print(url, flush=True)
            segno.make(url, error="m").terminal(compact=True)  # the QR code, on stdout
            print(f"gateway {gw.gateway_id} of session {args.session}: open the link above on a phone", flush=True)
        end = None if args.duration is None else time.monotonic() + args.duration
        while not stop.wait(0.2):
            if end is not None and time.monotonic() > end:
                break
    finally:
        gw.stop()
    return 0
