"""FS-Net."""
