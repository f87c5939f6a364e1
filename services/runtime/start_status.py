"""What a service does while it starts, for its supervisor: a status file it writes, and the usual time per phase.

Before its zenoh session is open a service cannot say on ``diagnostics`` what it does (``starting: warming up``);
it writes it to the file :data:`STATUS_FILE_ENV` names instead (:func:`signal_phase`: ``forked``, ``opening its zenoh
session`` ...). The supervisor's wait (:func:`services.runtime.launch.wait_ready`) reads it: a new phase is progress,
and the phase is what it names when a service is slow or hung. :class:`StartHistory` keeps how long each service's
phases took in the runs before (``start_times.json`` in the run's log folder), so a phase that takes much longer than
usual is logged by name.
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)

STATUS_FILE_ENV = "TERRAIN_STATUS_FILE"
"""Environment variable naming the file a supervised service writes its current start phase to."""
SLOW_FACTOR = 2.0
"""A phase is slow when it takes over this many times its usual seconds ..."""
SLOW_MARGIN_S = 3.0
"""... and at least this many seconds more (a phase of 0.1 s taking 0.3 s is noise)."""
FIRST_SLOW_S = 10.0
"""With no history, a phase that takes longer than this is slow."""
HISTORY_WEIGHT = 0.5
"""Weight of the newest run in a phase's usual seconds (an exponential average)."""


def signal_phase(what: str) -> None:
    """Tell the supervisor (if any) what this process does now (``opening its zenoh session``); a no-op when no
    supervisor started it. Written whole (a temporary file renamed), so a reader never sees half a line."""
    path = os.environ.get(STATUS_FILE_ENV)
    if not path:
        return
    tmp = f"{path}.tmp"
    try:
        Path(tmp).write_text(what)
        os.replace(tmp, path)
    except OSError as exc:  # a status is a courtesy: never a reason to fail the start
        log.debug("could not write the start status %s: %s", path, exc)


def read_phase(path: Path) -> str | None:
    """The phase in a status file (None: none written yet)."""
    try:
        return path.read_text().strip() or None
    except OSError:
        return None


class StartHistory:
    """The usual seconds of each service's start phases, kept in ``path`` (JSON) across runs.

    Parameters
    ----------
    path : Path
        ``start_times.json`` (missing or unreadable: no history, :data:`FIRST_SLOW_S` is the bound).
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self.usual: dict[str, dict[str, float]] = json.loads(self.path.read_text())
        except (OSError, ValueError):
            self.usual = {}
        self.now: dict[str, dict[str, float]] = {}

    def slow_bound(self, name: str, phase: str) -> float:
        """Seconds after which ``name`` in ``phase`` is slower than usual."""
        usual = self.usual.get(name, {}).get(phase)
        return FIRST_SLOW_S if usual is None else max(SLOW_FACTOR * usual, usual + SLOW_MARGIN_S)

    def usual_text(self, name: str, phase: str) -> str:
        usual = self.usual.get(name, {}).get(phase)
        return "no earlier start known" if usual is None else f"usually {usual:.1f} s"

    def record(self, name: str, phase: str, seconds: float) -> None:
        """``name`` spent ``seconds`` in ``phase`` this run."""
        self.now.setdefault(name, {})[phase] = self.now.get(name, {}).get(phase, 0.0) + seconds

    def save(self) -> None:
        """Fold this run's phases into the usual ones and write them (a write that fails is logged, not raised)."""
        for name, phases in self.now.items():
            usual = self.usual.setdefault(name, {})
            for phase, seconds in phases.items():
                old = usual.get(phase)
                usual[phase] = round(
                    seconds if old is None else HISTORY_WEIGHT * seconds + (1 - HISTORY_WEIGHT) * old, 3
                )
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps(self.usual, indent=1, sort_keys=True))
        except OSError as exc:
            log.warning("could not keep the start times in %s: %s", self.path, exc)
