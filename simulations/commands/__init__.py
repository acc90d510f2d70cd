"""Sub-commands contributed to `havealook` through the havealook.commands entry points."""
