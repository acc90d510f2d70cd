"""Wire protocol: message dataclasses, msgpack codec, authentication, key expressions. No zenoh, cv2 or sqlite here."""
