"""What the Rerun sink needs besides the node: where the recording goes (sinks, web viewer) and how it is laid out."""
