"""The recorder over real zenoh: bytes stored as received, header-stamp log times, splitting into readable files."""

from __future__ import annotations

import threading
import time

import pytest

from schemas import codec
from schemas import topics as T
from services.io.recording import open_recording
from services.nodes.record import DEFAULT_TOPICS, SplitRecorder, record, resolve_topics
from services.nodes.replay import recording_envelopes
from services.runtime.bus import Bus, BusOptions
from services.runtime.node import out
from services.runtime.paths import REPO_ROOT

BEACH = REPO_ROOT / "recordings" / "beach.mcap"


def _frames(n: int) -> list:
    envs = []
    for i, frame in enumerate(recording_envelopes(BEACH)):
        if i >= n:
            break
        envs += frame
    return envs


def _run_recorder(options, path, n_expected, **kw):
    result, ready = {}, threading.Event()

    def target():
        result["stats"] = record(options, path, ready=ready, max_messages=n_expected, duration_s=20, **kw)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    assert ready.wait(10)
    time.sleep(0.5)
    return thread, result


def test_default_topics_leave_out_bulky_intermediates():
    assert T.DISPARITY not in DEFAULT_TOPICS and T.POINTS not in DEFAULT_TOPICS
    assert T.CLASS_IMAGE["color"] not in DEFAULT_TOPICS and T.CLASS["color"] in DEFAULT_TOPICS
    assert {T.MAP, T.MAP_OCCUPANCY, T.MAP_CELLS, T.DONE, T.DIAGNOSTICS, T.TF_STATIC} <= set(DEFAULT_TOPICS)
    assert T.DISPARITY in resolve_topics(None, all_topics=True)
    assert resolve_topics(["rover/terrain/map", "/terrain/done"]) == (T.MAP, T.DONE)
    with pytest.raises(ValueError, match=r"\*"):
        resolve_topics(["terrain/*"])


def test_recorded_bytes_are_identical_and_stamped(router, tmp_path):
    options = BusOptions(mode="client", connect=(router,))
    envs = _frames(3)
    done = codec.make("terrain_msgs/msg/FrameDone", header=codec.header(2_000_000_000, "odom"), sequence=2,
                      stage="map", source_publish_time=0.0, ok=True, message="")
    envs.append(out(T.DONE, done, 2, 0.0))
    recorded = [e for e in envs if e.topic in DEFAULT_TOPICS]
    path = tmp_path / "run.mcap"
    thread, result = _run_recorder(options, path, len(recorded))
    pub = Bus(options)
    t_pub = time.time()
    try:
        for e in envs:
            e.source_time = t_pub
            pub.publish(e)
        pub.publish(out(T.DISPARITY, done, 2, t_pub))  # not a default topic: not recorded
        thread.join(timeout=20)
    finally:
        pub.close()
    stats = result["stats"]
    assert stats.files == [path] and stats.messages == len(recorded)
    rec = open_recording(path)
    back = list(rec.messages())
    assert len(back) == len(recorded)
    want = {(T.topic(e.topic), e.encode()) for e in recorded}
    assert {(m.topic, m.data) for m in back} == want
    for m in back:
        assert m.topic != T.topic(T.DISPARITY)
        expected_stamp = 0 if m.topic == T.TF_STATIC else m.decode().header.stamp.sec * 1_000_000_000
        assert m.log_time_ns == expected_stamp  # header stamps (tf_static: its transform's)
        assert abs(m.publish_time_ns / 1e9 - t_pub) < 1e-3
    meta = dict(rec.summary().metadata)["terrain record"]
    assert meta["part"] == "0" and "terrain/done" in meta["topics"]


def test_splitting_by_size_and_time_gives_readable_parts(router, tmp_path):
    options = BusOptions(mode="client", connect=(router,))
    envs = [e for e in _frames(4) if e.topic in DEFAULT_TOPICS]
    thread, result = _run_recorder(options, tmp_path / "big.mcap", len(envs), split_bytes=250_000)
    pub = Bus(options)
    try:
        for e in envs:
            pub.publish(e)
        thread.join(timeout=20)
    finally:
        pub.close()
    files = result["stats"].files
    assert len(files) >= 3
    assert [f.name for f in files[:2]] == ["big_0000.mcap", "big_0001.mcap"]
    counts = [sum(1 for _ in open_recording(f).messages()) for f in files]
    assert sum(counts) == len(envs) and all(counts)

    # by time, in process (the splitting logic does not depend on the transport): one file per 1 s frame
    rec = SplitRecorder(tmp_path / "t.mcap", split_ns=1_000_000_000)
    for e in envs:
        rec.write(e)
    rec.close()
    assert [f.name for f in rec.stats.files] == [f"t_{i:04d}.mcap" for i in range(4)]
    for i, f in enumerate(rec.stats.files):
        assert {m.log_time_ns for m in open_recording(f).messages()} == {i * 1_000_000_000}


def test_health_is_logged_on_the_recordings_clock(tmp_path):
    """Diagnostics carry the wall clock; in the file they sit at the latest data time, so a replayed run spans the
    traverse, not 1970 to today (health from before the first frame waits for it)."""
    from services.runtime.node import NodeStats, diagnostics_envelope

    wall = time.time_ns()
    data = [out(T.DONE, codec.make("terrain_msgs/msg/FrameDone", header=codec.header(s, "odom"), sequence=i,
                                   source_publish_time=0.0, message=""), i, 0.0)
            for i, s in enumerate((5_000_000_000, 5_500_000_000))]
    health = [diagnostics_envelope("map", NodeStats(), wall + k) for k in range(4)]
    rec = SplitRecorder(tmp_path / "t.mcap")
    for env in (health[0], health[1], data[0], health[2], data[1], health[3]):
        rec.write(env, received_ns=wall)
    rec.close()
    got = [(m.topic, m.log_time_ns) for m in open_recording(tmp_path / "t.mcap").messages()]
    assert got == [("rover/diagnostics", 5_000_000_000)] * 2 + [("rover/terrain/done", 5_000_000_000),
                   ("rover/diagnostics", 5_000_000_000), ("rover/terrain/done", 5_500_000_000),
                   ("rover/diagnostics", 5_500_000_000)]
    first = next(m for m in open_recording(tmp_path / "t.mcap").messages() if m.topic == "rover/diagnostics")
    assert codec.stamp_ns(first.decode().header) == wall  # the wall time is kept in the message

    only_health = SplitRecorder(tmp_path / "h.mcap")  # no data ever: written at receipt time when closing
    only_health.write(health[0], received_ns=wall)
    only_health.close()
    assert [m.log_time_ns for m in open_recording(tmp_path / "h.mcap").messages()] == [wall]
