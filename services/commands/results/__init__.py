"""``terrain regress`` and ``terrain export-map``: what a run wrote, compared with a baseline or drawn."""
