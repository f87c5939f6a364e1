"""The pipeline's health logged as time series: every stage's numeric diagnostics, message rates, frames ended per
second end to end, frames refused, and how long a frame took from the camera to the screen."""

from __future__ import annotations

import time
from datetime import datetime
from typing import Any

import rerun as rr

from schemas import codec
from services.runtime.clock import DATA_CLOCK_KEY, WALL_TIME_KEY
from services.runtime.node import Envelope
from services.viewer.convert import number
from services.viewer.layout import diagnostic_group
from services.viewer.scene import Scene

__all__ = ["RATE_WINDOW_S", "DiagnosticsLogger"]

RATE_WINDOW_S = 3.0
"""Frames/s end to end over this many seconds of wall time."""
_MAX_PATHS = 4096  # entity paths of status keys kept made


class DiagnosticsLogger:
    """``DiagnosticArray`` values, ``FrameDone`` rates and the map's latency on the diagnostics plots.

    Parameters
    ----------
    scene : Scene
        Where to log.
    """

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self._counters: dict[str, tuple[float, float]] = {}  # stage -> wall time, "in" count of its last report
        self._done_times: list[float] = []  # wall times of the frames ended in the last RATE_WINDOW_S
        self._refused = 0
        self._paths: dict[tuple[str, str | None, str | None], str] = {}

    def diagnostics(self, env: Envelope, msg: Any) -> None:
        """Every numeric KeyValue of every status as ``diagnostics/<group>/<stage>/<key>`` (the plot it belongs on:
        :func:`services.viewer.layout.diagnostic_group`), plus ``throughput/<stage>/rate_hz``: messages per second
        from the ``in`` counter between two reports (thousands for the stages that take the 100 Hz wheel messages:
        the layout plots frames/s end to end apart from them)."""
        for status in msg.status:
            name = str(status.name)
            texts = {str(kv.key): str(kv.value) for kv in status.values}
            stamp_s = _wall_s(texts.pop(WALL_TIME_KEY, None), msg)
            texts.pop(DATA_CLOCK_KEY, None)  # a stamp, not a count to plot
            counts = {key: number(value) for key, value in texts.items()}
            for key, value in counts.items():
                if value is not None:
                    self.scene.scalar(self._path(name, key), value)
            received = counts.get("in")
            if received is None or stamp_s <= 0:
                continue
            stage = self._path(name, None)
            previous = self._counters.get(stage)
            self._counters[stage] = (stamp_s, received)
            if previous is not None and stamp_s > previous[0]:
                rate = (received - previous[1]) / (stamp_s - previous[0])
                self.scene.scalar(self._path(name, "rate_hz", group="throughput"), rate)

    def _path(self, name: str, key: str | None, *, group: str | None = None) -> str:
        """The entity of a status's ``key`` (``diagnostics/<group>/<stage>/<key>``; None: the stage's escaped name),
        made once per status name and key (a dozen services report a dozen keys every second)."""
        cached = self._paths.get((name, key, group))
        if cached is None:
            stage = "/".join(rr.escape_entity_path_part(p) for p in name.split("/") if p) or "unnamed"
            if key is None:
                cached = stage
            else:
                where = self.scene.paths.diagnostics(group or diagnostic_group(key))
                cached = f"{where}/{stage}/{rr.escape_entity_path_part(key)}"
            if len(self._paths) >= _MAX_PATHS:  # bounded, whatever names the bus carries
                self._paths.clear()
            self._paths[(name, key, group)] = cached
        return cached

    def frame_done(self, env: Envelope, msg: Any) -> None:
        """End to end: frames ended per second over the last :data:`RATE_WINDOW_S` (a frame ends when the map has
        integrated it, or a stage refused it), and the frames refused so far."""
        now = time.monotonic()
        self._done_times = [t for t in self._done_times if now - t < RATE_WINDOW_S] + [now]
        if len(self._done_times) > 1:
            rate = (len(self._done_times) - 1) / max(now - self._done_times[0], 1e-3)
            self.scene.scalar(f"{self.scene.paths.diagnostics('throughput')}/pipeline/frames_per_s", rate)
        if not msg.ok:
            self._refused += 1
        self.scene.scalar(f"{self.scene.paths.diagnostics('problems')}/pipeline/frames_refused", float(self._refused))

    def map_shown(self, env: Envelope, msg: Any) -> None:
        """The map's latency from the camera to the screen [ms] (the last stage's output), when its source time is
        known."""
        if env.source_time > 0:
            latency = 1000.0 * (time.time() - env.source_time)
            self.scene.scalar(f"{self.scene.paths.diagnostics('latency')}/view/map_shown_ms", latency)


def _wall_s(text: str | None, msg: Any) -> float:
    """The wall time (s) a health message was made at: its :data:`~services.runtime.clock.WALL_TIME_KEY` value,
    else (a service of before it, which stamped its health with the wall clock) its header stamp; 0 when the value
    does not parse (the rate is then not plotted)."""
    if text is not None:
        try:
            return datetime.fromisoformat(text).timestamp()
        except ValueError:
            return 0.0
    return codec.stamp_ns(msg.header) / 1e9
