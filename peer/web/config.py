"""Every default of the web gateway in one frozen dataclass."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class WebConfig:
    """Defaults of `havealook web` (sizes in bytes, times in seconds, angles in degrees)."""

    http_host: str = "127.0.0.1"  # a LAN address is the user's explicit choice (--http)
    http_port: int = 8443
    tls: bool = True  # False only for loopback tests (localhost is a secure context)
    max_ws_message: int = 12_000_000  # a larger WebSocket message closes that socket (one log line); a
    # phone's photo shared through the page's file input is 2-8 MB
    max_frame_px: int = 1280  # a frame or snap wider or taller than this is refused; an upload is downscaled to it
    max_upload_px: int = 8192  # an uploaded photo wider or taller than this is refused
    cpu_workers: int = 2  # threads for snaps' features and the frames' overlays (decode + tracker)
    step_workers: int = 1  # threads for guidance steps, shared by every phone (peer.web.steps); with
    # 2 cores one, so the frame workers keep a core for the overlays
    max_phones: int = 64  # phones connected at once; more are refused (503)
    token_chars: int = 32  # hex characters of the join token
    default_hfov_deg: float = 63.0  # a browser gives no focal length: typical rear camera (26 mm equiv.);
    # an uploaded photo's EXIF focal length wins; a guiding phone's preview refines it (focal_*)
    focal_min_turn_deg: float = 3.0  # a preview homography joins the focal estimate after this much turn
    focal_min_homographies: int = 2  # homographies (one per guidance step) before the focal is refined
    focal_range: tuple[float, float] = (0.4, 2.5)  # accepted estimate / default focal; else kept default
    # guidance steps: only when the phone needs one (PhoneGuidance.step_due), never more often than
    # step_min_interval_s: tracking lost; the tracked final point centred (to claim it); an
    # intermediate point (the way on) every capture_every_s; a final point that came into view,
    # or after a turn of step_turn_deg, or step_max_age_s old (a fresher, more precise transfer)
    capture_every_s: float = 1.5  # an intermediate point: next step after this long (as ImageSource.dwell_s)
    step_min_interval_s: float = 0.5
    step_turn_deg: float = 8.0
    step_max_age_s: float = 6.0
    # the preview tracker of each phone (overlay of every frame between steps): cheaper than the
    # default TrackerConfig (640 px, 500 corners); without K (free homographies, for the focal
    # estimate). Measured over a 16 deg pan at 640x480 in park1 (3 points against the true H):
    # 640 px/500 corners with K 0.18 px max error; 320/200 with K 0.33 px, without K 1.54 px (p50 0.38),
    # at ~0.3-0.45x the time of the default

    preview_work_width: int = 320
    preview_max_corners: int = 200
    preview_min_distance: int = 6  # corner_min_distance at that width
    preview_redetect_below: int = 130
    preview_lk_window: int = 11
    # the phone's rotation (DeviceOrientation, sent with each frame): seeds the preview tracker and
    # carries the overlay while it is lost; ignored for a guidance once it disagrees with the image
    # by more than orientation_max_disagree_deg on orientation_distrust_after frames in a row
    orientation_max_disagree_deg: float = 4.0
    orientation_distrust_after: int = 8
    max_guidance_steps: int = 12  # captures per look before the phone gives up ("budget")
    thumb_width: int = 240  # px of the thumbnails the page shows
    snap_jpeg_quality: int = 90
    status_heartbeat_s: float = 2.0  # phones' PeerInfo re-put (as the Peer's heartbeat)
    cert_days: int = 825  # validity of the self-signed certificate
    phone_queue_max: int = 256  # messages waiting to be sent to one phone; more: it stopped reading, it is closed
    accept_timeout_s: float = 30.0  # a phone offered a look that has not accepted it by then answers "not accepted"
