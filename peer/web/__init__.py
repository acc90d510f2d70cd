"""The web gateway: phones join a session from a browser (`havealook web`).

- config.WebConfig: every default of the gateway.
- token: the join token (HMAC of the session secret) a URL carries.
- cert: the self-signed certificate the gateway creates and keeps (browsers give the camera to
  secure pages only).
- overlay: an OverlayState as vector primitives for the page's canvas, and its data-state.
- phone: one phone as a member of the session (presence, its photos, its guidance).
- gateway: one Peer plus the HTTPS/WebSocket server (aiohttp) the phones talk to.
"""
