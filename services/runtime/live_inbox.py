"""A live stage's inbox: the newest frames win, whole frames go, state is kept (up to a bound).

A live source does not wait for the pipeline: a stage that falls behind must drop something, and what it drops
decides what the frames it keeps can still be. A plain bounded queue that drops its oldest message drops whatever
that is: a right image whose left was already taken (the left is then refused unpaired), an odometry message (the
frames around it are refused for the gap in their pose), a camera_info. ``ros2 bag`` and ``image_transport`` keep a
queue per topic for that reason; here one inbox keeps the order across topics the frame assembly relies on, and
bounds the frames in it instead:

- a message of a *frame* topic (an image, a stage's result) counts towards its frame (its envelope's sequence); when
  a new frame would make more than ``frames`` frames wait, the oldest waiting frame goes, every message of it still
  queued (counted per message, as ``queue_dropped`` on diagnostics), except the frame being taken (some of its
  messages already handed out: it is kept whole, so that no stage waits for half a frame);
- a message of a *state* topic (:data:`schemas.topics.STATE_TOPICS`: odometry, tf, calibration, the learner's
  model) is not dropped for a frame: it is small, and later frames need it. Only beyond :data:`STATE_LIMIT` of them
  (a stage that stopped taking anything) does the oldest go, so the inbox's memory is bounded whatever comes.

The queue's latency is then at most ``frames`` frame periods of frame messages, whatever each stage receives per
frame (two images for the features stage, a dozen results for ros-images).
"""

from __future__ import annotations

import logging
import queue
from collections.abc import Collection
from typing import Any

log = logging.getLogger(__name__)

LIVE_FRAMES = 3
"""Frames whose messages a live stage's inbox holds: queueing adds at most a few frame periods of latency at each
stage."""
STATE_LIMIT = 4096
"""State messages a live inbox holds at most (~3 MB of odometry; ~7 minutes of it at 10 Hz)."""


class LiveInbox(queue.Queue):
    """An unbounded ``queue.Queue`` of envelopes whose frame messages are bounded by :meth:`offer`.

    Parameters
    ----------
    frames : int
        Frames whose messages may wait (>= 1).
    state_topics : collection of str
        Topics not dropped for a frame.
    state_limit : int
        State messages held at most; beyond, the oldest goes.
    """

    def __init__(self, frames: int, state_topics: Collection[str], *, state_limit: int = STATE_LIMIT) -> None:
        if frames < 1 or state_limit < 1:
            raise ValueError(f"frames and state_limit must be >= 1, got {frames} and {state_limit}")
        super().__init__()
        self.frames = frames
        self.state_topics = frozenset(state_topics)
        self.state_limit = state_limit
        self._state = 0  # state messages queued
        self._waiting: dict[int, int] = {}  # sequence -> its frame messages queued, oldest frame first
        self._taking: int | None = None  # the sequence of the frame message handed out last

    def offer(self, env: Any) -> int:
        """Queue ``env`` (it is always queued); returns how many queued messages went to make room."""
        with self.mutex:
            dropped = 0
            if env.topic in self.state_topics:
                if self._state >= self.state_limit:
                    dropped += self._drop_oldest_state()
                self._state += 1
            else:
                seq = env.sequence
                if seq not in self._waiting:
                    while len(self._waiting) >= self.frames and (victim := self._oldest_droppable()) is not None:
                        dropped += self._drop(victim)
                    self._waiting[seq] = 0
                self._waiting[seq] += 1
            self.queue.append(env)
            self.unfinished_tasks += 1
            self.not_empty.notify()
            return dropped

    def _oldest_droppable(self) -> int | None:
        return next((s for s in self._waiting if s != self._taking), None)

    def _drop(self, sequence: int) -> int:
        """Remove the queued frame messages of ``sequence``; how many."""
        before = len(self.queue)
        kept = [e for e in self.queue if e.topic in self.state_topics or e.sequence != sequence]
        self.queue.clear()
        self.queue.extend(kept)
        del self._waiting[sequence]
        gone = before - len(kept)
        log.debug("live: frame %d dropped (%d messages), a newer one came", sequence, gone)
        self.unfinished_tasks -= gone
        return gone

    def _drop_oldest_state(self) -> int:
        for i, e in enumerate(self.queue):
            if e.topic in self.state_topics:
                del self.queue[i]
                self._state -= 1
                self.unfinished_tasks -= 1
                return 1
        return 0

    # queue.Queue's hooks, called under its mutex
    def _put(self, item: Any) -> None:  # a plain put() (not offer): counted as offer counts, never dropping
        if item.topic in self.state_topics:
            self._state += 1
        else:
            self._waiting[item.sequence] = self._waiting.get(item.sequence, 0) + 1
        self.queue.append(item)

    def _get(self) -> Any:
        env = self.queue.popleft()
        if env.topic in self.state_topics:
            self._state -= 1
        else:
            seq = env.sequence
            self._taking = seq
            left = self._waiting.get(seq, 0) - 1
            if left > 0:
                self._waiting[seq] = left
            else:
                self._waiting.pop(seq, None)
        return env
