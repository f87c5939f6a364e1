"""The live inbox: whole frames go, the newest win, state and the frame being taken stay."""

import queue

import pytest

from schemas import topics as T
from services.runtime.live_inbox import LiveInbox
from services.runtime.node import Envelope


def _env(topic: str, sequence: int) -> Envelope:
    return Envelope(topic, "x", sequence, 0.0, b"")


def _drain(inbox: LiveInbox) -> list[tuple[str, int]]:
    out = []
    while True:
        try:
            e = inbox.get_nowait()
        except queue.Empty:
            return out
        out.append((e.topic, e.sequence))


def test_the_oldest_frame_goes_whole_and_state_stays():
    inbox = LiveInbox(2, T.STATE_TOPICS)
    dropped = 0
    for seq in range(4):  # each frame: its odometry, then the two images
        for topic in (T.ODOM, T.LEFT_IMAGE, T.RIGHT_IMAGE):
            dropped += inbox.offer(_env(topic, seq))
    assert dropped == 4  # frames 0 and 1, two images each
    assert _drain(inbox) == [
        (T.ODOM, 0),
        (T.ODOM, 1),
        (T.ODOM, 2),
        (T.LEFT_IMAGE, 2),
        (T.RIGHT_IMAGE, 2),
        (T.ODOM, 3),
        (T.LEFT_IMAGE, 3),
        (T.RIGHT_IMAGE, 3),
    ]


def test_the_frame_being_taken_is_kept_and_its_late_message_queued():
    inbox = LiveInbox(1, T.STATE_TOPICS)
    inbox.offer(_env(T.LEFT_IMAGE, 0))
    assert inbox.get_nowait().sequence == 0  # the stage takes frame 0's left
    assert inbox.offer(_env(T.LEFT_IMAGE, 1)) == 0  # frame 0 is being taken: nothing queued of it to drop
    assert inbox.offer(_env(T.RIGHT_IMAGE, 0)) == 1  # frame 0's right: queued; frame 1 (not begun) goes
    assert inbox.offer(_env(T.LEFT_IMAGE, 2)) == 0  # frame 0's right is kept: frame 2 waits beside it
    assert _drain(inbox) == [(T.RIGHT_IMAGE, 0), (T.LEFT_IMAGE, 2)]
    assert inbox.offer(_env(T.LEFT_IMAGE, 3)) == 0 and inbox.qsize() == 1  # nothing waits: nothing to drop


def test_a_plain_put_counts_towards_its_frame_and_frames_must_be_positive():
    inbox = LiveInbox(1, T.STATE_TOPICS)
    inbox.put(_env(T.LEFT_IMAGE, 0))
    assert inbox.offer(_env(T.LEFT_IMAGE, 1)) == 1 and _drain(inbox) == [(T.LEFT_IMAGE, 1)]
    with pytest.raises(ValueError, match="frames and state_limit must be >= 1"):
        LiveInbox(0, ())


def test_beyond_its_limit_the_oldest_state_message_goes():
    inbox = LiveInbox(1, T.STATE_TOPICS, state_limit=2)
    drops = [inbox.offer(_env(T.ODOM, seq)) for seq in range(3)] + [inbox.offer(_env(T.LEFT_IMAGE, 9))]
    assert drops == [0, 0, 1, 0] and _drain(inbox) == [(T.ODOM, 1), (T.ODOM, 2), (T.LEFT_IMAGE, 9)]
    assert inbox.offer(_env(T.TF, 0)) == 0  # the queue emptied: room again
