"""What every running service stands on: the node shape, the zenoh bus, router, supervisor, config, paths."""
