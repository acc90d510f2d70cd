"""Image sources behind one interface: photo folder, video/webcam, and plug-ins (simulated cameras)."""
