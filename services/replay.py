"""``replay`` service: a recording → zenoh, frame by frame, at real rate, ×N, as fast as possible, or in lockstep.

Messages are grouped into frames by header stamp (log time); within a frame, calibration and poses go first
(camera_info, tf_static, odometry), then images and labels, so a consumer has what it needs when the image arrives.
Frame ``sequence`` numbers count frames in stamp order and travel with every message of the frame.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

from schemas import topics as T
from services.node import Envelope
from services.recording import open_recording

log = logging.getLogger(__name__)

_FIRST = (T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO, T.TF_STATIC, T.ODOM)


def _priority(topic: str) -> int:
    return 0 if topic in _FIRST else 1


def recording_frames(path: Path, *, namespace: str = T.DEFAULT_NAMESPACE, remap: Mapping[str, str] | None = None,
                     start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[int, list[Envelope]]]:
    """Yield ``(stamp_ns, envelopes)`` per frame of a recording, envelopes with relative topics and the frame's
    sequence; topics outside ``namespace`` (other than the global ``tf_static``) are skipped."""
    rec = open_recording(path, start_ns=start_ns, end_ns=end_ns, remap=remap)
    prefix = namespace + "/" if namespace else ""
    sequence, stamp, group = 0, None, []

    def flush() -> tuple[int, list[Envelope]]:
        nonlocal sequence
        group.sort(key=lambda e: _priority(e.topic))
        for e in group:
            e.sequence = sequence
        sequence += 1
        return stamp, list(group)

    for m in rec.messages():
        if m.topic in T.GLOBAL_TOPICS:
            topic = m.topic
        elif m.topic.startswith(prefix):
            topic = m.topic[len(prefix):]
        else:
            continue
        if stamp is not None and m.log_time_ns != stamp:
            yield flush()
            group.clear()
        stamp = m.log_time_ns
        group.append(Envelope(topic, m.typename, 0, 0.0, m.data))
    if group:
        yield flush()


def stamp_envelopes(envelopes: list[Envelope], source_time: float | None = None) -> list[Envelope]:
    """Set the source publish time (now by default) on a frame's envelopes; returns them."""
    t = time.time() if source_time is None else source_time
    for e in envelopes:
        e.source_time = t
    return envelopes
