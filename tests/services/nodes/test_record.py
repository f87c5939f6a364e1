"""The recorder over real zenoh: bytes stored as received, header-stamp log times, splitting into readable files."""

from __future__ import annotations

import queue
import threading
import time

import numpy as np
import pytest

from schemas import codec
from schemas import topics as T
from services.io.recording_reader import open_recording
from services.nodes.record import DEFAULT_TOPICS, FLUSH_S, HOLD_S, SplitRecorder, record, resolve_topics
from services.nodes.replay import recording_envelopes
from services.runtime.bus import Bus, BusOptions
from services.runtime.node import out
from services.runtime.paths import REPO_ROOT
from tests.services.small_disk import small_disk  # noqa: F401 - the fixture

BEACH = REPO_ROOT / "recordings" / "beach.mcap"


WHEELS = {*T.WHEEL_IMU.values(), *T.WHEEL_STATE.values()}


def _frames(n: int) -> list:
    """The first ``n`` frames' envelopes, without the wheels' 100 Hz samples (stamped between the frames)."""
    envs = []
    for i, frame in enumerate(recording_envelopes(BEACH)):
        if i >= n:
            break
        envs += [e for e in frame if e.topic not in WHEELS]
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
    done = codec.make(
        "terrain_msgs/msg/FrameDone",
        header=codec.header(2_000_000_000, "odom"),
        sequence=2,
        stage="map",
        source_publish_time=0.0,
        ok=True,
        message="",
    )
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
    odoms = [e for e in recorded if e.topic == T.ODOM]
    assert stats.files == [path] and stats.messages == len(recorded) and stats.derived == len(odoms) == 3
    rec = open_recording(path)
    back = list(rec.messages())
    assert len(back) == len(recorded) + len(odoms)  # each odometry followed by the /tf it states
    want = {(T.topic(e.topic), e.encode()) for e in recorded}
    assert {(m.topic, m.data) for m in back if m.topic != T.TF} == want
    for m in back:
        assert m.topic != T.topic(T.DISPARITY)
        msg = m.decode()
        head = msg.transforms[0].header if m.topic in (T.TF_STATIC, T.TF) else msg.header
        assert m.log_time_ns == codec.stamp_ns(head)  # header stamps (tf, tf_static: the first transform's)
        assert m.log_time_ns in (0, 10**9, 2 * 10**9)  # the traverse's frames 0..2 (tf_static: frame 0)
        assert m.publish_time_ns == m.log_time_ns  # one clock: the data clock, not the source wall time
    tfs = [m.decode().transforms[0] for m in back if m.topic == T.TF]
    assert [(t.header.frame_id, t.child_frame_id) for t in tfs] == [("odom", "base_link")] * 3
    assert [codec.stamp_ns(t.header) for t in tfs] == [codec.stamp_ns(e.decode().header) for e in odoms]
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
    assert sum(counts) == len(envs) + sum(e.topic == T.ODOM for e in envs) and all(counts)  # + the derived /tf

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
    data = [
        out(
            T.DONE,
            codec.make(
                "terrain_msgs/msg/FrameDone",
                header=codec.header(s, "odom"),
                sequence=i,
                source_publish_time=0.0,
                message="",
            ),
            i,
            0.0,
        )
        for i, s in enumerate((5_000_000_000, 5_500_000_000))
    ]
    health = [diagnostics_envelope("map", NodeStats(), wall + k) for k in range(4)]
    rec = SplitRecorder(tmp_path / "t.mcap")
    for env in (health[0], health[1], data[0], health[2], data[1], health[3]):
        rec.write(env, received_ns=wall)
    rec.close()
    got = [(m.topic, m.log_time_ns) for m in open_recording(tmp_path / "t.mcap").messages()]
    assert got == [("rover/diagnostics", 5_000_000_000)] * 2 + [
        ("rover/terrain/done", 5_000_000_000),
        ("rover/diagnostics", 5_000_000_000),
        ("rover/terrain/done", 5_500_000_000),
        ("rover/diagnostics", 5_500_000_000),
    ]
    first = next(m for m in open_recording(tmp_path / "t.mcap").messages() if m.topic == "rover/diagnostics")
    first = first.decode()
    assert codec.stamp_ns(first.header) == 5_000_000_000  # stamped as logged: the header stamps run with the log
    assert {kv.key: kv.value for kv in first.status[0].values}["data_clock_ns"] == str(wall)  # what it said, kept

    only_health = SplitRecorder(tmp_path / "h.mcap")  # no data ever: written at receipt time when closing
    only_health.write(health[0], received_ns=wall)
    only_health.close()
    assert [m.log_time_ns for m in open_recording(tmp_path / "h.mcap").messages()] == [wall]


def test_health_of_a_service_without_a_clock_yet_is_stamped_at_the_recordings(tmp_path):
    """A service that has seen no data stamps its health 0 (its ``starting`` health, what it says while it waits):
    recorded as it came it put 1970 into every timeline of the header stamps (Rerun's ros2_timestamp), and the
    services' own clocks ran the topic's stamps backwards. The recorder stamps health at its log time; the status,
    the stage's clock and the wall time it was made at stay in its values."""
    from services.runtime.clock import DATA_CLOCK_KEY, WALL_TIME_KEY
    from services.runtime.node import NodeStats, diagnostics_envelope, starting_envelope

    done = out(
        T.DONE,
        codec.make(
            "terrain_msgs/msg/FrameDone",
            header=codec.header(7_000_000_000, "odom"),
            sequence=0,
            source_publish_time=0.0,
            message="",
        ),
        0,
        0.0,
    )
    waiting = diagnostics_envelope("learn", NodeStats(), 0, wall_ns=1_766_550_000_000_000_000)
    clocked = diagnostics_envelope("map", NodeStats(), 6_500_000_000)  # a stage's own data clock: kept
    rec = SplitRecorder(tmp_path / "t.mcap")
    for env in (starting_envelope("fuse", "warming up"), done, waiting, clocked):
        rec.write(env)
    rec.close()
    health = [m.decode() for m in open_recording(tmp_path / "t.mcap").messages() if m.topic == "rover/diagnostics"]
    assert [(h.status[0].name, codec.stamp_ns(h.header)) for h in health] == [
        ("fuse", 7_000_000_000),
        ("learn", 7_000_000_000),
        ("map", 7_000_000_000),
    ]
    assert health[0].status[0].message == "starting: warming up"
    values = {kv.key: kv.value for kv in health[1].status[0].values}
    assert values[WALL_TIME_KEY] == "2025-12-24T04:20:00.000000+00:00" and values["in"] == "0"
    assert [{kv.key: kv.value for kv in h.status[0].values}[DATA_CLOCK_KEY] for h in health] == [
        "0",
        "0",
        "6500000000",
    ]  # the map's own clock, kept


def test_a_frames_late_results_are_written_in_log_time_order(tmp_path, monkeypatch):
    """The map's outputs of frame k can arrive after frame k+1's inputs: held and written in log-time order, a
    message goes out once the log time is REORDER_NS past it, or it has waited HOLD_S."""
    import services.io.split_recorder as record_mod

    def done(i: int, stamp: int):
        msg = codec.make("terrain_msgs/msg/FrameDone", header=codec.header(stamp, "odom"), sequence=i)
        return out(T.DONE, msg, i, 0.0)

    r = record_mod.REORDER_NS
    rec = SplitRecorder(tmp_path / "o.mcap")
    for i, stamp in ((1, r // 2), (0, 0)):  # frame 1's before frame 0's
        rec.write(done(i, stamp))
    assert rec.stats.messages == 0  # both held: neither is REORDER_NS behind the latest log time
    rec.write(done(2, 5 * r // 4))
    assert rec.stats.messages == 1  # frame 0: 1.25 REORDER_NS behind
    rec.write(done(4, 2 * r))
    assert rec.stats.messages == 2  # frame 1: 1.5 REORDER_NS behind; frame 2 0.75, still held
    monkeypatch.setattr(record_mod, "HOLD_S", 0.0)
    rec.flush()  # held long enough: out
    assert rec.stats.messages == 4
    rec.close()
    assert [m.log_time_ns for m in open_recording(tmp_path / "o.mcap").messages()] == [0, r // 2, 5 * r // 4, 2 * r]


def _odometry(stamp_ns: int, x: float, child: str = "base_link"):
    from services.io.pose_messages import odometry_msg

    pose = np.eye(4)
    pose[:3, 3] = (x, 0.5, 0.0)
    return odometry_msg(pose, stamp_ns=stamp_ns, child_frame_id=child)


def test_odometry_is_recorded_with_the_tf_it_states_until_a_tf_comes(tmp_path):
    """/tf odom -> base_link from each odometry (same log time) so viewers can place base_link; a foreign /tf passes
    through as it came and its pair is no longer derived; other pairs still are."""
    from schemas.geometry import tf_message
    from services.io.pose_messages import transform_stamped

    foreign = np.eye(4)
    foreign[:3, 3] = (9.0, 9.0, 0.0)
    envs = [
        out(T.ODOM, _odometry(1_000_000_000, 1.0), 1, 0.0),
        out(
            T.TF,
            tf_message(
                [transform_stamped(foreign, stamp_ns=1_500_000_000, frame_id="odom", child_frame_id="base_link")]
            ),
            1,
            0.0,
        ),
        out(T.ODOM, _odometry(2_000_000_000, 2.0), 2, 0.0),
        out(T.ODOM, _odometry(3_000_000_000, 3.0, child="mast"), 3, 0.0),
    ]
    rec = SplitRecorder(tmp_path / "t.mcap")
    for env in envs:
        rec.write(env)
    rec.close()
    assert (rec.stats.messages, rec.stats.derived, rec.stats.per_topic) == (4, 2, {T.ODOM: 3, T.TF: 3})
    got = list(open_recording(tmp_path / "t.mcap").messages())
    assert [(m.topic, m.log_time_ns) for m in got] == [
        ("rover/odom", 1_000_000_000),
        ("tf", 1_000_000_000),  # derived
        ("tf", 1_500_000_000),  # the foreign one, as it came
        ("rover/odom", 2_000_000_000),  # odom -> base_link now comes from the foreign tf: none derived
        ("rover/odom", 3_000_000_000),
        ("tf", 3_000_000_000),
    ]  # odom -> mast is not delivered: derived
    assert got[2].data == envs[1].encode()
    first, last = got[1].decode().transforms, got[5].decode().transforms
    assert len(first) == 1 and (first[0].header.frame_id, first[0].child_frame_id) == ("odom", "base_link")
    t = first[0].transform
    assert (t.translation.x, t.translation.y, t.rotation.w) == (1.0, 0.5, 1.0)
    assert codec.stamp_ns(first[0].header) == 1_000_000_000
    assert last[0].child_frame_id == "mast" and last[0].transform.translation.x == 3.0


def test_the_recorder_survives_what_anyone_on_the_bus_sends(router, tmp_path):
    """An unknown type (11 bytes) and another known type on a recorded topic are counted and skipped; the
    recorder goes on and records the real FrameDone after them."""
    from services.runtime.node import Envelope

    options = BusOptions(mode="client", connect=(router,))
    path = tmp_path / "run.mcap"
    thread, result = _run_recorder(options, path, 1)
    intruder = Bus(options)
    try:
        intruder.publish(Envelope(T.DONE, "foo_msgs/msg/Bar", 0, 0.0, b"\x00\x01\x00\x00garbage"))
        intruder.publish(out(T.DONE, _odometry(0, 1.0), 0, 0.0))
        done = codec.make("terrain_msgs/msg/FrameDone", header=codec.header(10**9, "odom"), sequence=1, ok=True)
        time.sleep(0.3)
        intruder.publish(out(T.DONE, done, 1, 0.0))
        thread.join(timeout=20)
    finally:
        intruder.close()
    stats = result["stats"]
    assert stats.messages == 1 and sorted(stats.skipped) == [
        "terrain/done: foo_msgs/msg/Bar is not a type of this topic (terrain_msgs/msg/FrameDone)",
        "terrain/done: nav_msgs/msg/Odometry is not a type of this topic (terrain_msgs/msg/FrameDone)",
    ]
    (back,) = list(open_recording(path).messages())
    assert back.typename == "terrain_msgs/msg/FrameDone" and back.decode().sequence == 1


def test_a_type_without_a_schema_on_a_topic_of_no_type_is_skipped(tmp_path):
    from services.runtime.node import Envelope

    rec = SplitRecorder(tmp_path / "x.mcap")
    rec.write(Envelope("their/topic", "foo_msgs/msg/Bar", 0, 0.0, b"\x00\x01\x00\x00garbage"), received_ns=5)
    rec.close()
    assert rec.stats.messages == 0 and list(rec.stats.skipped.values()) == [1]
    assert "no schema for foo_msgs/msg/Bar" in next(iter(rec.stats.skipped))


# ------------------------------------------------------------------------ faults: a kill, a full disk, garbage


def _left_frames(path) -> int:
    """Left images readable in a copy of a file being written (0 while it is not yet readable)."""
    snapshot = path.with_name(f"snapshot-{path.name}")
    try:
        snapshot.write_bytes(path.read_bytes())
        return sum(m.topic == "rover/stereo/left/image_raw/compressed" for m in open_recording(snapshot).messages())
    except Exception:  # not yet a readable MCAP: nothing flushed
        return 0
    finally:
        snapshot.unlink(missing_ok=True)


def _wait_for(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.25)
    return True


def _recorder_killed_mid_run(tmp_path, out_path) -> dict:
    """The recorder service writing ``out_path`` (a folder, or a bare ``.mcap``) under a supervisor: 8 frames
    replayed, ``kill -9`` once at least 6 are flushed, restarted, 8 more frames; returns the exit codes at stop."""
    from services.nodes import replay as replay_mod
    from services.runtime.launch import running_pipeline, wait_ready
    from services.runtime.router import free_endpoint
    from services.runtime.supervisor import ServiceSpec, Supervisor

    endpoint = free_endpoint()
    first = out_path / f"{out_path.name}_0.mcap" if out_path.suffix != ".mcap" else out_path
    specs = [
        ServiceSpec("router", ["service", "router", "--listen", endpoint]),
        ServiceSpec("record", ["service", "record", "--out", str(out_path), "--connect", endpoint]),
    ]
    sup = Supervisor(specs, log_dir=tmp_path / "logs", max_restarts=3, window_s=120)
    start_ns = open_recording(BEACH).summary().start_ns
    with running_pipeline(sup, endpoint) as run:
        assert replay_mod.replay(BEACH, run.bus, rate=4.0, max_frames=8).frames == 8
        assert _wait_for(lambda: _left_frames(first) >= 6, 30), "the recorder flushed < 6 frames in 30 s"
        sup.kill("record")
        assert _wait_for(lambda: (sup.poll(), sup.restarts()["record"])[1] == 1, 30)
        wait_ready(run.bus, {"record"}, sup)
        stats = replay_mod.replay(BEACH, run.bus, rate=4.0, max_frames=8, start_ns=start_ns + 8 * 10**9 - 10**8)
        assert stats.frames == 8
        time.sleep(HOLD_S + FLUSH_S + 0.5)  # the restarted recorder writes what it holds, and flushes
    return sup.exit_codes


def test_a_restarted_recorder_continues_the_killed_ones_results(tmp_path):
    """kill -9 of the recorder service mid-run: the supervisor restarts it, the new file continues the cut one
    (``continues``), and the results reader reads both, oldest first, every left frame once."""
    from services.io.recording_format import head_metadata
    from services.io.recording_parts import recording_parts
    from services.io.results import read_results

    out_path = tmp_path / "rec.mcap"
    codes = _recorder_killed_mid_run(tmp_path, out_path)
    assert codes["record"] == 0
    aside = tmp_path / "rec.crashed-0.mcap"
    assert recording_parts(out_path) == [aside, out_path]
    assert head_metadata(out_path)["terrain record"]["continues"] == "rec.crashed-0.mcap"
    assert head_metadata(aside)["terrain record"]["continues"] == ""
    left = "rover/stereo/left/image_raw/compressed"
    before = [m.log_time_ns for m in open_recording(aside).messages() if m.topic == left]
    after = [m.log_time_ns for m in open_recording(out_path).messages() if m.topic == left]
    assert len(before) >= 6 and len(after) == 8 and not set(before) & set(after)
    res = read_results(out_path, topics=(T.LEFT_LABELS,))
    assert [p.path for p in res.parts] == [aside, out_path] and res.parts[0].truncation is not None
    assert len(res.labels) == len(before) + len(after)  # each frame's labels once, from both parts


def test_a_restarted_recorder_continues_the_killed_ones_folder_with_its_next_part(tmp_path):
    """kill -9 of the recorder service writing a rosbag2 folder (what ``terrain demo`` records): the restarted one
    writes ``rec_1.mcap`` after the cut ``rec_0.mcap`` (continuing it), metadata.yaml lists both, the results reader
    reads both, every left frame once, and the folder recovered opens in rosbags' AnyReader."""
    from services.io.recording_bags import bag_info
    from services.io.recording_format import head_metadata
    from services.io.recover import recover
    from services.io.results import read_results

    folder = tmp_path / "rec"
    codes = _recorder_killed_mid_run(tmp_path, folder)
    assert codes["record"] == 0
    assert sorted(p.name for p in folder.iterdir()) == ["metadata.yaml", "rec_0.mcap", "rec_1.mcap"]
    info = bag_info(folder)
    assert info["relative_file_paths"] == ["rec_0.mcap", "rec_1.mcap"]
    assert head_metadata(folder / "rec_1.mcap")["terrain record"]["continues"] == "rec_0.mcap"
    res = read_results(folder, topics=(T.LEFT_LABELS,))
    assert [p.path.name for p in res.parts] == ["rec_0.mcap", "rec_1.mcap"] and res.parts[0].truncation is not None
    assert len(res.labels) >= 6 + 8  # each frame's labels once, from both parts
    every = sum(1 for _ in open_recording(folder).messages())
    assert info["message_count"] == every  # the cut part counted up to its cut, as read
    recover(folder, tmp_path / "fixed")
    assert len(_any_reader(tmp_path / "fixed")) == every


@pytest.mark.usefixtures("small_disk")
def test_a_full_disk_stops_the_recording_not_the_recorder(tmp_path):
    """The recorder service writing onto a full 1 MB tmpfs: one ERROR naming the file and the error, it goes on
    consuming (``dropped.disk_full`` on its health), the file stays readable, and it exits 0 at stop."""
    from services.io.results import read_results
    from services.nodes import replay as replay_mod
    from services.runtime.launch import running_pipeline
    from services.runtime.router import free_endpoint
    from services.runtime.supervisor import ServiceSpec, Supervisor

    endpoint = free_endpoint()
    out_path = tmp_path / "disk" / "rec.mcap"
    specs = [
        ServiceSpec("router", ["service", "router", "--listen", endpoint]),
        ServiceSpec("record", ["service", "record", "--out", str(out_path), "--connect", endpoint]),
    ]
    sup = Supervisor(specs, log_dir=tmp_path / "logs", max_restarts=1, window_s=120)
    health: list[dict[str, str]] = []
    with running_pipeline(sup, endpoint) as run:
        inbox = queue.Queue()
        run.bus.subscribe([T.DIAGNOSTICS], inbox)
        assert replay_mod.replay(BEACH, run.bus, rate=4.0, max_frames=12).frames == 12  # ~230 kB a frame
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not any(h.get("dropped.disk_full", "0") != "0" for h in health):
            sup.poll()  # raises ServiceFailed should the recorder die
            health += _record_health(inbox)
        assert sup.running["record"].process.poll() is None  # still running
    assert sup.exit_codes["record"] == 0 and sup.restarts()["record"] == 0
    full = next(h for h in health if h.get("dropped.disk_full", "0") != "0")
    assert int(full["dropped.disk_full"]) > 0 and int(full["dropped"]) >= int(full["dropped.disk_full"])
    log_lines = (tmp_path / "logs" / "record.log").read_text().splitlines()
    errors = [line for line in log_lines if "ERROR" in line.split()[:3]]
    assert len(errors) == 1 and str(out_path) in errors[0] and "No space left on device" in errors[0], errors
    messages = list(open_recording(out_path).messages())  # readable, up to its last complete chunk
    frames = {m.log_time_ns for m in messages if m.topic == "rover/stereo/left/image_raw/compressed"}
    assert 1 <= len(frames) < 12
    res = read_results(out_path, topics=(T.LEFT_LABELS,))
    assert "No space left on device" in res.stopped and len(res.labels) >= len(frames) - 1


def _record_health(inbox) -> list[dict[str, str]]:
    """The recorder's health values among the diagnostics that came within 0.5 s."""
    found = []
    try:
        while True:
            env = inbox.get(timeout=0.5)
            for status in env.decode().status:
                if status.name == "record":
                    found.append({kv.key: kv.value for kv in status.values})
    except queue.Empty:
        return found


def test_an_undecodable_result_is_recorded_counted_and_skipped_by_the_readers(router, tmp_path):
    """Garbage CDR with the right type name on fused/bayes from another zenoh client: the recorder records it at
    the recording's clock and counts it; the results reader counts and skips it; the real FrameDone reads."""
    from services.io.results import read_results
    from services.runtime.node import Envelope

    options = BusOptions(mode="client", connect=(router,))
    path = tmp_path / "run.mcap"
    thread, result = _run_recorder(options, path, 3)
    intruder = Bus(options)
    garbage = b"\x00\x01\x00\x00" + np.random.default_rng(3).integers(0, 256, 300, dtype=np.uint8).tobytes()
    try:
        done = [
            codec.make(
                "terrain_msgs/msg/FrameDone", header=codec.header(s * 10**9, "odom"), sequence=s, stage="map", ok=True
            )
            for s in (1, 2)
        ]
        intruder.publish(out(T.DONE, done[0], 1, 0.0))
        time.sleep(0.3)
        intruder.publish(Envelope(T.FUSED["bayes"], T.TOPIC_TYPES[T.FUSED["bayes"]], 1, 0.0, garbage))
        time.sleep(0.3)
        intruder.publish(out(T.DONE, done[1], 2, 0.0))
        thread.join(timeout=20)
    finally:
        intruder.close()
    stats = result["stats"]
    assert stats.messages == 3 and stats.undecodable == {T.FUSED["bayes"]: 1} and not stats.skipped
    got = [(m.topic, m.log_time_ns) for m in open_recording(path).messages()]
    assert got == [
        ("rover/terrain/done", 10**9),
        ("rover/terrain/fused/bayes", 10**9),  # at the clock then
        ("rover/terrain/done", 2 * 10**9),
    ]
    res = read_results(path)
    assert res.done == {1, 2} and not res.classes
    assert res.skipped == {"rover/terrain/fused/bayes": {"undecodable": 1}}


# ------------------------------------------------------------------------------------------------ rosbag2 folders


def _any_reader(folder):
    """Every message of ``folder`` through rosbags' own reader (folder mode), decoded: [(topic, log time, msg)]."""
    from rosbags.highlevel import AnyReader

    with AnyReader([folder], default_typestore=codec.TYPESTORE) as reader:
        return [(c.topic, t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages()]


def _frame_envelopes(n: int, *, resend: int | None = None):
    """The first ``n`` frames (no wheels), frame ``resend`` published twice (what lockstep does with a late frame:
    the same bytes, sequence and session)."""
    frames = []
    for i, frame in enumerate(recording_envelopes(BEACH)):
        if i >= n:
            break
        frame = [e for e in frame if e.topic not in WHEELS]
        frames.append(frame)
        if i == resend:
            frames.append(list(frame))
    return frames


def test_a_folder_is_a_rosbag2_bag_on_one_clock_with_one_tf_per_stamp(tmp_path):
    """``record`` into a folder: metadata.yaml and <name>_0.mcap, opened by rosbags' AnyReader in folder mode
    (every message decoded, its counts those of metadata.yaml); publish time is the log time for every message; a
    re-sent frame is recorded once (its odometry derives no second /tf: before, 8 /tf for 7 stamps), counted; a
    refused frame's FrameDone stamped 0 (an older service's) is at the data clock, not at 1970."""
    from services.io.recording_bags import bag_info

    folder = tmp_path / "run"
    rec = SplitRecorder(folder, topics=DEFAULT_TOPICS)
    frames = _frame_envelopes(7, resend=1)
    for i, frame in enumerate(frames):
        for env in frame:
            rec.write(env)
        if i == 7:  # after frame 6 (6 s, past REORDER_NS: a stamp of 0 is no longer the clock's): a refusal
            done = codec.make(
                "terrain_msgs/msg/FrameDone",
                header=codec.header(0, "odom"),
                sequence=1,
                stage="fuse",
                ok=False,
                message="bad_input: x",
            )
            rec.write(out(T.DONE, done, 1, 0.0))
    rec.close()
    resent = len(frames[1])
    assert rec.stats.duplicates == resent and rec.stats.derived == 7
    assert sorted(p.name for p in folder.iterdir()) == ["metadata.yaml", "run_0.mcap"]
    info = bag_info(folder)
    assert info["relative_file_paths"] == ["run_0.mcap"] and info["custom_data"]["duplicates"] == str(resent)
    got = _any_reader(folder)
    assert len(got) == info["message_count"] == rec.stats.messages + rec.stats.derived
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {topic: sum(1 for t, _, _ in got if t == topic) for topic in counts}
    tf = [
        (m.transforms[0].header.frame_id, m.transforms[0].child_frame_id, codec.stamp_ns(m.transforms[0].header))
        for t, _, m in got
        if t == "/tf"
    ]
    assert tf == [("odom", "base_link", s * 10**9) for s in range(7)]  # one per stamp
    back = list(open_recording(folder).messages())
    assert all(m.publish_time_ns == m.log_time_ns for m in back)
    refusal = next(m for m in back if m.topic == T.topic(T.DONE) and not m.decode().ok)
    assert refusal.log_time_ns == 6 * 10**9  # the data clock when it came (frame 6's stamp)
    assert min(m.log_time_ns for m in back) == 0  # the traverse's frame 0 is stamped 0: that is its clock
    assert [m.log_time_ns for m in back] == sorted(m.log_time_ns for m in back)


def test_a_folder_split_and_continued_after_a_kill_lists_every_part(tmp_path, monkeypatch):
    """Split parts and a killed recorder's continuation are the next parts of the folder (<name>_1.mcap ...), each
    listed in metadata.yaml (rewritten as each part opens, so the killed one's folder already reads); the readers read
    them all, oldest first, each message once; ``terrain recover`` makes the cut part whole for rosbags' reader; a
    finished recording's folder is moved aside, not continued."""
    from services.io import split_recorder as record_mod
    from services.io.recording_bags import bag_info
    from services.io.recording_format import head_metadata
    from services.io.recover import recover
    from services.io.results import read_results

    monkeypatch.setattr(record_mod, "HOLD_S", 0.0)  # each flush writes what it holds (a second later in a run)
    folder = tmp_path / "run"
    frames = _frame_envelopes(6)
    killed = SplitRecorder(folder, topics=DEFAULT_TOPICS, split_bytes=150_000)
    for frame in frames[:3]:
        for env in frame:
            killed.write(env)
        killed.flush()  # never closed: what a kill -9 leaves after its last flush
    cut = sorted(p.name for p in folder.glob("*.mcap"))
    assert len(cut) >= 2 and bag_info(folder)["relative_file_paths"] == cut  # readable as the kill left it
    assert sum(1 for _ in open_recording(folder).messages()) > 0  # up to the last part's cut (rosbags: no footer)
    again = SplitRecorder(folder, topics=DEFAULT_TOPICS)
    for frame in frames[3:]:
        for env in frame:
            again.write(env)
    again.close()
    names = [f"run_{i}.mcap" for i in range(len(cut) + 1)]
    assert sorted(p.name for p in folder.glob("*.mcap")) == sorted(names)
    info = bag_info(folder)
    assert info["relative_file_paths"] == names and [f["path"] for f in info["files"]] == names
    assert head_metadata(folder / names[-1])["terrain record"]["continues"] == cut[-1]
    every = list(open_recording(folder).messages())
    assert info["message_count"] == sum(f["message_count"] for f in info["files"]) == len(every)
    fixed = recover(folder, tmp_path / "fixed")  # the cut part indexed anew: rosbags' reader opens every part
    assert fixed.kept == len(every) and len(_any_reader(tmp_path / "fixed")) == len(every)
    assert bag_info(tmp_path / "fixed")["relative_file_paths"] == names
    res = read_results(folder, topics=(T.LEFT_LABELS,))
    assert [p.path.name for p in res.parts] == names and len(res.labels) == 6
    assert res.parts[len(cut) - 1].truncation is not None  # the killed recorder's last part, cut
    finished = SplitRecorder(folder, topics=DEFAULT_TOPICS)  # the folder of a finished run: moved aside
    for env in frames[0]:
        finished.write(env)
    finished.close()
    assert (tmp_path / "run.crashed-0" / "metadata.yaml").is_file()
    assert bag_info(folder)["relative_file_paths"] == ["run_0.mcap"]


@pytest.mark.parametrize("compression", ["lz4", "zstd", "none"])
def test_the_chunks_compression_is_lz4_unless_asked_and_every_reader_reads_it(tmp_path, compression):
    """lz4 by default (half zstd's CPU), zstd or none on request; mcap's reader and rosbags' both read the file."""
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader

    envs = [e for e in _frames(3) if e.topic in DEFAULT_TOPICS]
    kwargs = {} if compression == "lz4" else {"compression": compression}
    rec = SplitRecorder(tmp_path / "bag", **kwargs)
    for env in envs:
        rec.write(env)
    rec.close()
    part = tmp_path / "bag" / "bag_0.mcap"
    with open(part, "rb") as f:
        chunks = {c.compression for c in make_reader(f).get_summary().chunk_indexes}
    assert chunks == {"" if compression == "none" else compression}
    with AnyReader([tmp_path / "bag"]) as reader:
        assert sum(1 for _ in reader.messages()) == len(envs) + sum(e.topic == T.ODOM for e in envs)
    with pytest.raises(ValueError, match="compression"):
        SplitRecorder(tmp_path / "x.mcap", compression="gzip")
