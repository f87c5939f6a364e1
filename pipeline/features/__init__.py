"""Per-pixel and per-patch features: color (§2.3), texture (§2.4), range (§2.5), the patch grid, one frame."""
