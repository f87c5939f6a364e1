"""Proprioception: what the wheels feel (vibration, sinkage) and the terrain classifier that reads it (§5.2)."""
