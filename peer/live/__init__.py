"""Live preview (paper 3.4): frame-to-frame tracker and the overlay drawn on the preview."""
