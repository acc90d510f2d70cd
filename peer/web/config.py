"""Every default of the web gateway in one frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class WebConfig:
    """Defaults of `havealook web` (sizes in bytes, times in seconds, angles in degrees)."""

    http_host: str = "127.0.0.1"  # a LAN address is the user's explicit choice (--http)
    http_port: int = 8443
    tls: bool = True  # False only for loopback tests (localhost is a secure context)
    max_ws_message: int = 2_000_000  # a larger WebSocket message closes that socket (one log line)
    max_frame_px: int = 1280  # a frame or snap wider or taller than this is refused
    cpu_workers: int = 2  # threads for features, tracker and guidance steps (the machine's cores)
    max_phones: int = 64  # phones connected at once; more are refused (503)
    token_chars: int = 32  # hex characters of the join token
    default_hfov_deg: float = 63.0  # a browser gives no focal length: typical rear camera (26 mm equiv.)
    capture_every_s: float = 1.5  # guidance: a new step from the preview every this long (as ImageSource.dwell_s)
    max_guidance_steps: int = 12  # captures per look before the phone gives up ("budget")
    thumb_width: int = 240  # px of the thumbnails the page shows
    snap_jpeg_quality: int = 90
    status_heartbeat_s: float = 2.0  # phones' PeerInfo re-put (as the Peer's heartbeat)
    cert_days: int = 825  # validity of the self-signed certificate
    phone_queue_max: int = 256  # messages waiting to be sent to one phone; more: it stopped reading, it is closed
    accept_timeout_s: float = 30.0  # a phone offered a look that has not accepted it by then answers "not accepted"
