"""``terrain eval``, ``eval-all``, ``stereo-eval`` and scoring a run: the offline evaluations and their reports."""
