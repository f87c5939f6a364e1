"""The streaming services: features, classify, fuse, map, replay, capture, record, view."""
