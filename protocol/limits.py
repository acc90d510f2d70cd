"""Size and shape limits of the wire protocol, one place for each.

A message over any limit is refused with ProtocolError before it is stored or even fully decoded
(msgpack's own unpacker limits are set from these numbers too).
"""

from __future__ import annotations

MAX_MESSAGE_BYTES = 24 * 1024 * 1024  # whole signed message on the wire (a 12 MP JPEG + 20k features fits)
MAX_JPEG_BYTES = 16 * 1024 * 1024  # one published photo's JPEG
MAX_OVERLAY_BYTES = 512 * 1024  # the small overlay JPEG in a guidance update
MAX_IMAGE_SIDE = 16384  # width/height of a photo, pixels
MAX_FEATURES = 60_000  # keypoints per photo
MAX_ARRAY_BYTES = 16 * 1024 * 1024  # raw bytes of one numpy array
MAX_ARRAY_DIMS = 3  # ndim of one numpy array
MAX_STRING = 4096  # any free-text field (reasons, names), characters
MAX_ID = 64  # photo / peer / request / session ids, characters
MAX_LIST = 4096  # items of any list field
MAX_STEPS = 10_000  # guidance step counter
MAX_CLOCK_SKEW_S = 120.0  # a sealed message's timestamp may differ this much from the receiver's clock
REPLAY_WINDOW = 4096  # sequences per sender remembered below its latest (older ones: stale)
MAX_ORIGINS = 16384  # senders (origins) a receiver's replay guard remembers (least recent dropped)
MAX_GENERATION_PART_BYTES = 4 * 1024 * 1024  # one part of a shared dictionary generation (GenerationPart.chunk)
MAX_GENERATION_PARTS = 64  # parts of one generation at most (~256 MiB compressed: a 2,000-photo store fits)
MAX_GENERATION_BYTES = 1024 * 1024 * 1024  # a generation's content once decompressed (zip-bomb bound)
MAX_SETUP_BYTES = 4 * 1024 * 1024  # one shared guidance setup (GuidanceSetup.body; ~30 kB for 48 photos)
