"""The phone side of Have a Look: features, two-view geometry, guidance, live overlay, Zenoh node, CLI."""
