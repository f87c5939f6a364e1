"""``terrain batch``: regress, evaluate or run a corpus of recordings as Ray tasks, one recording a task, and one
report over them all (:mod:`.fleet` drives Ray; :mod:`.tasks` is what one task runs, the in-process chain of
``terrain regress`` and ``terrain eval recording``; :mod:`.corpus` finds the recordings; :mod:`.report` writes the
corpus report). Ray is the optional ``fleet`` extra; the streaming services never import it."""
