"""All I/O: the runtime, the streaming services (nodes), files (io), the offline commands and the ``terrain`` CLI."""
