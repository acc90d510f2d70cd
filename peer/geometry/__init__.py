"""Two-view geometry: cameras, fundamental matrices, epipolar point transfer, homographies, rotations."""
