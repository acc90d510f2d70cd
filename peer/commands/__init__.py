"""Sub-commands of `havealook` (one module each, each with register(subparsers))."""
