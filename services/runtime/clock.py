"""The data clock a stage keeps: the latest header stamp of its inputs, and each recent frame's stamp.

Everything a run writes is on one clock, the data's (a recording's stamps when replayed, the camera's when live), as
ROS 2 with ``use_sim_time`` has it: a stage's health is stamped with the latest stamp it has seen (the wall time
and that stamp ride along in fields, :data:`WALL_TIME_KEY` and :data:`DATA_CLOCK_KEY`), and a frame a stage refuses
keeps its frame's stamp even when the input that broke it carries none it can read.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from datetime import UTC, datetime
from typing import Any

from schemas import codec

__all__ = ["DATA_CLOCK_KEY", "WALL_TIME_KEY", "DataClock", "envelope_stamp_ns", "wall_time_text"]

WALL_TIME_KEY = "wall_time"
"""The ``diagnostic_msgs/KeyValue`` of a health message that holds the wall time it was made at (ISO 8601, UTC)."""
DATA_CLOCK_KEY = "data_clock_ns"
"""The ``diagnostic_msgs/KeyValue`` of a health message that holds the stage's data clock (its header stamp as the
stage made it, ns): a recording stamps every health message at its log time, and this keeps how far the stage was."""


def wall_time_text(wall_ns: int | None = None) -> str:
    """``wall_ns`` (default: now) as ISO 8601 UTC with microseconds, e.g. ``2026-12-24T05:20:01.123456+00:00``."""
    ns = time.time_ns() if wall_ns is None else wall_ns
    return datetime.fromtimestamp(ns / 1e9, tz=UTC).isoformat(timespec="microseconds")


def envelope_stamp_ns(typename: str, data: bytes | None, msg: Any) -> int | None:
    """The header stamp (ns) of a message, from its decoded form when there is one, else read from its CDR bytes
    (nothing decoded); None for a type without a header in front or bytes too short to say."""
    header = getattr(msg, "header", None)
    if header is not None and hasattr(header, "stamp"):
        return codec.stamp_ns(header)
    if data is None:
        return None
    return codec.header_stamp_ns(data, typename)


class DataClock:
    """The latest stamp seen (:attr:`now_ns`, 0 before any) and the stamps of the last ``capacity`` frames (each
    the stamp of the frame's first stamped input: a result stage's inputs of one frame all carry the frame's).

    Parameters
    ----------
    capacity : int
        Frames whose stamp is remembered (a refusal comes within a few frames of its input).
    """

    def __init__(self, capacity: int = 256) -> None:
        self.now_ns = 0
        self.capacity = capacity
        self._frames: OrderedDict[int, int] = OrderedDict()

    def note(self, sequence: int, stamp_ns: int | None) -> None:
        """An input of frame ``sequence`` stamped ``stamp_ns`` (None or <= 0: no stamp, nothing changes)."""
        if stamp_ns is None or stamp_ns <= 0:
            return
        self.now_ns = max(self.now_ns, stamp_ns)
        if sequence not in self._frames:
            self._frames[sequence] = stamp_ns
            if len(self._frames) > self.capacity:
                self._frames.popitem(last=False)

    def frame_ns(self, sequence: int) -> int:
        """The stamp of frame ``sequence`` (its first input's), else the clock's :attr:`now_ns`."""
        return self._frames.get(sequence, self.now_ns)

    def reset(self) -> None:
        """Start again (a new source session: its sequences count from 0 again, its stamps may lie before the
        old one's)."""
        self.now_ns = 0
        self._frames.clear()
