"""``terrain bench`` and ``terrain overload``: what the pipeline costs and how it holds under a fast source."""
