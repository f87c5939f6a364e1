"""Replay over real zenoh (router on a free loopback port): as fast as possible, paced, lockstep with re-sends."""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter
from dataclasses import replace

import numpy as np
import pytest

from schemas import codec
from schemas import topics as T
from services.cli import build_parser
from services.nodes import replay as replay_mod
from services.nodes.replay import ReplayTimeout, recording_envelopes, replay
from services.runtime.bus import Bus, BusOptions
from services.runtime.node import out
from services.runtime.paths import REPO_ROOT

BEACH = REPO_ROOT / "recordings" / "beach.mcap"
INPUTS = [
    T.LEFT_IMAGE_COMPRESSED,
    T.RIGHT_IMAGE_COMPRESSED,
    T.LEFT_CAMERA_INFO,
    T.RIGHT_CAMERA_INFO,
    T.ODOM,
    T.LEFT_LABELS,
    T.LEFT_DEPTH,
    T.TF_STATIC,
]


def _options(endpoint: str) -> BusOptions:
    return BusOptions(mode="client", connect=(endpoint,))


def _expected(n: int) -> Counter:
    c: Counter = Counter()
    for i, envs in enumerate(recording_envelopes(BEACH)):
        if i >= n:
            break
        c[i] = sum(e.topic in INPUTS for e in envs)
    return c


def _drain(inbox: queue.Queue, want: int, timeout: float = 10.0) -> list:
    got, deadline = [], time.monotonic() + timeout
    while len(got) < want and time.monotonic() < deadline:
        try:
            got.append(inbox.get(timeout=0.2))
        except queue.Empty:
            pass
    return got


def test_fast_replay_delivers_every_message_of_every_frame(router, capsys):
    expected = _expected(6)
    sub = Bus(_options(router))
    inbox: queue.Queue = queue.Queue()
    sub.subscribe(INPUTS, inbox)
    time.sleep(0.5)
    try:
        args = build_parser().parse_args(
            ["service", "replay", str(BEACH), "--fast", "--max-frames", "6", "--connect", router, "--linger", "0.2"]
        )
        assert args.func(args) == 0
        got = _drain(inbox, sum(expected.values()))
    finally:
        sub.close()
    assert Counter(e.sequence for e in got) == expected
    assert all(e.source_time > time.time() - 60 for e in got)  # wall time of publication, not the stamp
    assert "6 frames" in capsys.readouterr().out


def test_real_rate_multiple_paces_frames(router):
    bus = Bus(_options(router))
    try:
        stats = replay(BEACH, bus, rate=10.0, max_frames=4)  # stamps 1 s apart → 0.1 s apart
    finally:
        bus.close()
    assert stats.frames == 4 and stats.resent == 0
    assert 0.28 <= stats.seconds < 3.0


def _answer(bus: Bus, env) -> None:
    """What the map does for a frame in lockstep: a FrameDone with its sequence, source time and session."""
    msg = codec.make(
        "terrain_msgs/msg/FrameDone",
        header=codec.header(0, "odom"),
        sequence=env.sequence,
        stage="map",
        source_publish_time=env.source_time,
        ok=True,
        message="",
    )
    bus.publish(replace(out(T.DONE, msg, env.sequence, env.source_time), source=env.source))


def test_lockstep_waits_for_done_and_resends_a_lost_frame(router):
    seen: list[tuple[str, int]] = []
    stop = threading.Event()
    ready = threading.Event()

    def fake_map() -> None:
        bus = Bus(_options(router))
        inbox: queue.Queue = queue.Queue()
        bus.subscribe([T.LEFT_IMAGE_COMPRESSED, T.TF_STATIC], inbox)
        ready.set()
        skipped = False
        try:
            while not stop.is_set():
                try:
                    env = inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                seen.append((env.topic, env.sequence))
                if env.topic != T.LEFT_IMAGE_COMPRESSED:
                    continue
                if env.sequence == 2 and not skipped:
                    skipped = True  # lose this frame's answer once
                    continue
                _answer(bus, env)
        finally:
            bus.close()

    thread = threading.Thread(target=fake_map, daemon=True)
    thread.start()
    assert ready.wait(5)
    time.sleep(0.5)
    bus = Bus(_options(router))
    try:
        stats = replay(BEACH, bus, rate=None, lockstep=True, timeout_s=1.0, max_frames=5)
    finally:
        bus.close()
        stop.set()
        thread.join(timeout=5)
    assert stats.frames == 5 and stats.resent == 1
    images = [s for t, s in seen if t == T.LEFT_IMAGE_COMPRESSED]
    assert images == [0, 1, 2, 2, 3, 4]  # N+1 only after N's FrameDone; 2 re-sent with the same sequence
    assert [s for t, s in seen if t == T.TF_STATIC] == [0, 2]  # the latched tf_static goes with the re-send
    assert 1.0 <= stats.seconds < 10


def test_lockstep_window_keeps_that_many_frames_in_flight(router):
    """A map that answers a frame only once 3 are waiting sees exactly 3 in flight, and every frame is answered."""
    most_pending, answered = [0], []
    stop, ready = threading.Event(), threading.Event()

    def holding_map() -> None:
        bus = Bus(_options(router))
        inbox: queue.Queue = queue.Queue()
        bus.subscribe([T.LEFT_IMAGE_COMPRESSED], inbox)
        ready.set()
        pending: list = []

        def answer(env) -> None:
            _answer(bus, env)
            answered.append(env.sequence)

        try:
            while not stop.is_set():
                try:
                    pending.append(inbox.get(timeout=0.3))
                except queue.Empty:
                    while pending:  # quiet: the source waits for the last frames
                        answer(pending.pop(0))
                    continue
                most_pending[0] = max(most_pending[0], len(pending))
                if len(pending) == 3:
                    answer(pending.pop(0))
        finally:
            bus.close()

    thread = threading.Thread(target=holding_map, daemon=True)
    thread.start()
    assert ready.wait(5)
    time.sleep(0.5)
    bus = Bus(_options(router))
    try:
        stats = replay(BEACH, bus, rate=None, lockstep=True, window=3, timeout_s=5.0, max_frames=8)
    finally:
        bus.close()
        stop.set()
        thread.join(timeout=5)
    assert stats.frames == 8 and stats.resent == 0
    assert most_pending[0] == 3
    assert answered == list(range(8))
    with pytest.raises(ValueError, match="window"):
        replay(BEACH, bus, lockstep=True, window=0)


def test_lockstep_without_map_gives_up_after_max_resends(router):
    bus = Bus(_options(router))
    try:
        with pytest.raises(ReplayTimeout, match="frame 0"):
            replay(BEACH, bus, rate=None, lockstep=True, timeout_s=0.3, max_frames=2, max_resends=2)
    finally:
        bus.close()


def _looped_odometry(router: str, rate: float | None, frames: int) -> tuple:
    """Replay the traverse's first two frames looped for ``frames`` frames; its stats and the odometry received."""
    sub = Bus(_options(router))
    inbox: queue.Queue = queue.Queue()
    sub.subscribe([T.ODOM], inbox)
    time.sleep(0.5)
    bus = Bus(_options(router))
    try:
        stats = replay(BEACH, bus, rate=rate, loop=True, end_ns=2_000_000_000, max_frames=frames)
        return stats, _drain(inbox, frames)
    finally:
        bus.close()
        sub.close()


def test_loop_keeps_sequences_increasing(router):
    # a 2-frame slice looped: sequences 0, 1, 2, 3 (never repeated, so stages do not drop them as duplicates)
    stats, got = _looped_odometry(router, None, 4)
    assert stats.frames == 4
    assert [e.sequence for e in got] == [0, 1, 2, 3]


@pytest.mark.parametrize("cache_bytes", [replay_mod.LOOP_CACHE_BYTES, 1])
def test_a_looped_pass_sends_what_the_first_read_from_memory_or_again_from_the_file(router, monkeypatch, cache_bytes):
    """Three passes of a 2-frame slice: every pass sends the first's messages, byte for byte (in order on each key:
    zenoh keeps no order across keys); the recording is read once when a pass fits in the loop cache, each pass when
    it does not."""
    per_pass = sum(_expected(2).values())
    reads = []
    read = replay_mod.recording_frames

    def counted(*args, **kwargs):
        reads.append(1)
        return read(*args, **kwargs)

    monkeypatch.setattr(replay_mod, "recording_frames", counted)
    monkeypatch.setattr(replay_mod, "LOOP_CACHE_BYTES", cache_bytes)
    sub = Bus(_options(router))
    inbox: queue.Queue = queue.Queue()
    sub.subscribe(INPUTS, inbox)
    time.sleep(0.5)
    bus = Bus(_options(router))
    try:
        stats = replay(BEACH, bus, rate=None, loop=True, end_ns=2_000_000_000, max_frames=6)
        got = _drain(inbox, 3 * per_pass)
    finally:
        bus.close()
        sub.close()
    assert stats.frames == 6 and len(got) == 3 * per_pass
    by_pass = [
        {t: [e.data for e in got if e.topic == t and e.sequence in (2 * p, 2 * p + 1)] for t in INPUTS}
        for p in range(3)
    ]
    assert by_pass[1] == by_pass[0] and by_pass[2] == by_pass[0]
    assert len(reads) == (1 if cache_bytes > 10**6 else 3)


@pytest.mark.parametrize("ahead_bytes", [None, 1, 0])
def test_the_first_frame_goes_once_the_read_ahead_is_full(router, monkeypatch, ahead_bytes):
    """As ``ros2 bag play`` fills its read-ahead queue before it plays: the first 4 s of the traverse are read whole
    before their first frame is sent (the default, 64 MB); with a read-ahead of one byte, or none, the frames are
    read one at a time as they go. Every frame is sent either way."""
    read, reads, read_at_send = replay_mod.recording_frames, [], []

    def counted(*args, **kwargs):
        for frame in read(*args, **kwargs):
            reads.append(frame.sequence)
            yield frame

    send = replay_mod._Sender.send

    def noted(self, envs, sequence, extra):
        read_at_send.append(len(reads))
        return send(self, envs, sequence, extra)

    monkeypatch.setattr(replay_mod, "recording_frames", counted)
    monkeypatch.setattr(replay_mod._Sender, "send", noted)
    bus = Bus(_options(router))
    try:
        stats = replay(BEACH, bus, rate=None, end_ns=4_000_000_000, read_ahead_bytes=ahead_bytes)
    finally:
        bus.close()
    assert stats.frames == 4 and len(read_at_send) == len(reads) >= 4
    if ahead_bytes is None:
        assert set(read_at_send) == {len(reads)}  # all read before the first went
    else:
        assert read_at_send == list(range(1, len(reads) + 1))


def test_bad_rate_is_refused(router):
    bus = Bus(_options(router))
    try:
        with pytest.raises(ValueError, match="rate"):
            replay(BEACH, bus, rate=0)
    finally:
        bus.close()


def test_bus_knows_whether_anyone_subscribes(router):
    """The matching status the stages use to skip optional outputs follows subscribers as they come and go."""
    pub, sub = Bus(_options(router)), Bus(_options(router))
    try:
        assert not pub.has_subscribers(T.CLASS_IMAGE["color"])
        sub.subscribe([T.CLASS_IMAGE["color"]], queue.Queue())
        deadline = time.monotonic() + 5
        while not pub.has_subscribers(T.CLASS_IMAGE["color"]) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.has_subscribers(T.CLASS_IMAGE["color"])
        assert not pub.has_subscribers(T.CLASS_IMAGE["texture"])
    finally:
        sub.close()
        pub.close()


def test_replay_of_a_file_that_is_no_recording_says_so_before_looking_for_a_router(tmp_path):
    import subprocess
    import sys
    import time

    bad = tmp_path / "BAD.mcap"
    bad.write_bytes(b"not an mcap at all")
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "services.cli", "service", "replay", str(bad), "--connect", "tcp/127.0.0.1:1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "not an MCAP file, ROS 1 bag or rosbag2 folder" in proc.stderr
    assert time.monotonic() - t0 < 20  # not the 60 s a missing router would cost


def test_lockstep_gives_up_a_frame_nobody_answers_and_goes_on(router):
    """Frame 1 is never answered (a stage lost it): after max_resends it is given up and listed, and the run ends."""
    import threading

    from schemas import codec
    from services.runtime.node import out

    bus, answerer = Bus(_options(router)), Bus(_options(router))
    inbox, dones = queue.Queue(), queue.Queue()
    answerer.subscribe([T.LEFT_IMAGE_COMPRESSED], inbox)
    answerer.subscribe([T.DONE], dones)
    stop = threading.Event()
    stamps: dict[int, int | None] = {}

    def answer() -> None:  # a map that answers every frame but 1
        while not stop.is_set():
            try:
                env = inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            stamps[env.sequence] = codec.header_stamp_ns(env.data, env.typename)
            if env.sequence != 1:
                done = codec.make("terrain_msgs/msg/FrameDone", sequence=env.sequence, stage="map", ok=True)
                answerer.publish(replace(out(T.DONE, done, env.sequence, 0.0), source=env.source))

    thread = threading.Thread(target=answer, daemon=True)
    thread.start()
    time.sleep(0.5)
    try:
        stats = replay(BEACH, bus, rate=None, lockstep=True, timeout_s=0.3, max_frames=3, max_resends=2)
    finally:
        stop.set()
        thread.join()
        bus.close()
        answerer.close()
    assert stats.frames == 3 and stats.resent == 2 and list(stats.given_up) == [1]
    assert "for frame 1 after 2 re-sends of 0.3 s" in stats.given_up[1]
    ends = [m for m in (dones.get(timeout=5).decode() for _ in range(3)) if m.stage == "replay"]
    assert [(m.sequence, m.ok) for m in ends] == [(1, False)] and ends[0].message.startswith("given_up: no FrameDone")
    assert codec.stamp_ns(ends[0].header) == stamps[1] > 0  # a frame given up keeps its stamp (not 1970)


def test_a_paced_loop_keeps_the_frame_period_across_its_seam(router):
    """The traverse's first two frames looped at 10x (stamps 1 s apart: a frame every 0.1 s): each pass's first frame
    comes one period after the last of the pass before, as from a camera, not right behind it."""
    _, got = _looped_odometry(router, 10.0, 6)
    sent = [e.source_time for e in got]
    gaps = np.diff(sent)
    assert [e.sequence for e in got] == list(range(6)) and gaps.shape == (5,)
    assert np.all(gaps > 0.07), gaps  # the seams (after frames 1 and 3) included
