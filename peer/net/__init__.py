"""The Zenoh node: session config, publishing, replicas, look requests."""
