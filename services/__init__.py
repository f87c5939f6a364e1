"""All I/O: data-set loaders, reports, the zenoh services and the ``terrain`` CLI."""
