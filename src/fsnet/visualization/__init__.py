"""Pictures: 3D boxes and axes drawn on colour images, AP curves (used by the callbacks and the commands)."""
