"""services.runtime.clock: health stamped on the data clock with the wall time in a field; a refused frame keeps
its frame's stamp."""

from __future__ import annotations

import time
from datetime import datetime

import numpy as np

from schemas import codec
from schemas import topics as T
from schemas.images import image_msg
from services.runtime.clock import DATA_CLOCK_KEY, WALL_TIME_KEY, DataClock, envelope_stamp_ns
from services.runtime.node import Envelope, Node, collect, out
from services.runtime.sessions import SessionGate

S = 1_700_000_000_000_000_000  # a recording's clock (2023), far from the wall's


def _image(stamp_ns: int, sequence: int) -> Envelope:
    msg = image_msg(np.zeros((2, 3, 3), np.uint8), stamp_ns=stamp_ns, frame_id="left")
    return out(T.LEFT_IMAGE, msg, sequence, time.time())


def test_the_clock_is_the_latest_stamp_and_a_frame_keeps_its_first():
    clock = DataClock(capacity=2)
    assert (clock.now_ns, clock.frame_ns(0)) == (0, 0)
    clock.note(0, S + 5)
    clock.note(0, S + 9)  # a later input of the same frame: the frame keeps its first stamp
    clock.note(1, S + 3)  # late arrival: the clock does not go back
    clock.note(2, None)
    clock.note(2, 0)  # unstamped inputs change nothing
    assert (clock.now_ns, clock.frame_ns(0), clock.frame_ns(1), clock.frame_ns(2)) == (S + 9, S + 5, S + 3, S + 9)
    clock.note(3, S + 20)  # capacity 2: frame 0 forgotten, asked for it the clock answers
    assert (clock.frame_ns(0), clock.frame_ns(3)) == (S + 20, S + 20)
    clock.reset()
    assert (clock.now_ns, clock.frame_ns(3)) == (0, 0)


def test_a_stamp_is_read_from_the_message_or_its_bytes_alone():
    env = _image(S + 7, 0)
    data = env.encode()
    assert envelope_stamp_ns(env.typename, None, env.msg) == S + 7
    assert envelope_stamp_ns(env.typename, data, None) == S + 7
    assert envelope_stamp_ns("terrain_msgs/msg/NoSuchType", data, None) is None
    assert envelope_stamp_ns(env.typename, data[:6], None) is None


class _Breaks(Node):
    """A result stage whose frame 2 input breaks it (bytes that decode yet make no sense)."""

    name = "breaks"
    ends_bad_frames = True
    inputs = (T.LEFT_IMAGE,)

    def handle(self, env):
        if env.sequence == 2:
            raise ValueError("frame 2 makes no sense")
        return ()


def test_health_is_on_the_data_clock_and_says_the_wall_time():
    node = _Breaks()
    collect(node, [_image(S + 1_000, 0), _image(S + 2_000, 1)])
    before = time.time()
    health = node.diagnostics().decode()
    assert codec.stamp_ns(health.header) == S + 2_000  # the recording's clock, not 2026's
    values = {kv.key: kv.value for kv in health.status[0].values}
    assert values[DATA_CLOCK_KEY] == str(S + 2_000)  # said in a value too: a recording stamps health as logged
    made = datetime.fromisoformat(values[WALL_TIME_KEY]).timestamp()
    assert before - 1 <= made <= time.time() + 1
    assert datetime.fromisoformat(values[WALL_TIME_KEY]).utcoffset().total_seconds() == 0
    given = node.diagnostics(wall_ns=1_766_550_000_123_456_000).decode()
    assert {kv.key: kv.value for kv in given.status[0].values}[WALL_TIME_KEY] == "2025-12-24T04:20:00.123456+00:00"


def test_a_frame_refused_for_bad_input_keeps_its_frames_stamp():
    out_envs = collect(_Breaks(), [_image(S + 1_000, 1), _image(S + 3_000, 2)])
    done = [e.decode() for e in out_envs if e.topic == T.DONE]
    assert [(d.sequence, d.ok) for d in done] == [(2, False)]
    assert codec.stamp_ns(done[0].header) == S + 3_000  # not 0 (1970)


def test_a_new_session_starts_the_clock_again():
    node = _Breaks()
    node.gate = SessionGate(quiet_s=0.0)  # a session quiet for no time may be followed by another
    first = [_image(S + 9_000, 0)]
    first[0].source = 0x1111
    collect(node, first)
    again = [_image(S + 1_000, 0)]
    again[0].source = 0x2222
    collect(node, again)
    assert node.clock.now_ns == S + 1_000  # a replay from the start: the clock follows it back
