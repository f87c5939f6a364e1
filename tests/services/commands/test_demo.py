"""The main job over real zenoh: router + every service as its own process, lockstep replay, record, Rerun, score."""

from __future__ import annotations

import argparse
from collections import Counter

import rerun as rr

from services.cli import main
from services.io.recording import open_recording


def test_demo_streams_three_frames_through_every_service(tmp_path, capsys):
    assert main(["demo", "--max-frames", "3", "--name", "t", "--results", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    assert "3 frames replayed in lockstep" in printed and "Successive-frame method" in printed
    assert "restarts {'router': 0" in printed
    counts = Counter(m.topic for m in open_recording(tmp_path / "t.mcap").messages())
    for topic in ("rover/terrain/fused/bayes", "rover/terrain/fused/meta", "rover/terrain/fused/data",
                  "rover/terrain/class/range", "rover/terrain/map", "rover/terrain/done", "rover/terrain/features",
                  "rover/terrain/class/learned", "rover/terrain/learn/model"):
        assert counts[topic] == 3, topic
    assert counts["rover/wheels/front_left/imu"] == 0  # the wheels' samples stay in the replayed recording
    assert counts["rover/diagnostics"] > 0
    # written in log-time order on the recording's clock, whatever order the services' outputs arrived in
    times = [m.log_time_ns for m in open_recording(tmp_path / "t.mcap").messages()]
    # frames 0-2 of the 1 Hz traverse, and the wheels' samples that came with them (up to 0.5 s after the last)
    assert times == sorted(times) and 2_000_000_000 <= times[-1] - times[0] < 2_500_000_000
    # the Rerun recording has every stage
    entities = Counter()
    for chunk in rr.chunk.RrdReader(str(tmp_path / "t.rrd")).stream():
        entities[str(chunk.entity_path)] += chunk.num_rows
    stages = ("/rover/stereo/left/image_raw/compressed", "/rover/stereo/disparity", "/rover/stereo/points2",
              "/rover/stereo/left/patches", *(f"/rover/stereo/left/classes/{m}" for m in (
                  "color", "texture", "range", "bayes", "meta", "data")),
              "/rover/terrain/fused/bayes", "/rover/terrain/map/grid", "/rover/terrain/map/layers/cost",
              "/rover/terrain/accuracy/bayes", "/rover/terrain/features/coverage",
              "/rover/stereo/left/classes/learned", "/rover/terrain/learning/model_version")
    for path in stages:
        assert entities[path] >= 3, (path, entities[path])  # one row per frame (+ static context)


def test_demo_takes_another_robots_topic_names_with_remap(tmp_path, capsys):
    """The left camera under another robot's name streams through with --remap (given ROS-style, with a leading
    slash)."""
    from services.io.recording import RecordingWriter
    from services.runtime.paths import BUNDLED_TRAVERSE

    renamed = tmp_path / "robot.mcap"
    rec = open_recording(BUNDLED_TRAVERSE)
    first_frames = sorted({m.log_time_ns for m in rec.messages() if m.topic.endswith("left/image_raw/compressed")})[:2]
    with RecordingWriter(renamed) as out:
        for m in open_recording(BUNDLED_TRAVERSE).messages():
            if m.log_time_ns > first_frames[-1]:
                break
            topic = "robot/cam/left/compressed" if m.topic == "rover/stereo/left/image_raw/compressed" else m.topic
            out.write_raw(topic, m.typename, m.data, log_time_ns=m.log_time_ns)
    argv = ["demo", str(renamed), "--name", "r", "--results", str(tmp_path), "--no-rrd"]
    assert main([*argv, "--remap", "/robot/cam/left/compressed=rover/stereo/left/image_raw/compressed"]) == 0
    assert "2 frames replayed in lockstep" in capsys.readouterr().out
    counts = Counter(m.topic for m in open_recording(tmp_path / "r.mcap").messages())
    assert counts["rover/terrain/done"] == 2 and counts["rover/terrain/fused/bayes"] == 2
    assert main([*argv, "--remap", "no-equals-sign"]) == 2  # refused in one line before anything starts
    assert "no-equals-sign" in capsys.readouterr().err


def test_a_live_view_runs_the_viewer_without_an_rrd_and_names_its_urls():
    """``terrain up --web`` (no --save-rrd): the viewer still runs, serving gRPC and the web page on loopback."""
    from pathlib import Path

    from services.commands.demo import LiveView, live_view_of, service_specs

    view = LiveView(web=True, grpc_port=9999, web_port=9998)
    specs = {s.name: s for s in service_specs("tcp/127.0.0.1:7447", None, ("color",), record=None, rrd=None,
                                              live_view=view)}
    assert specs["view"].argv[:2] == ["service", "view"] and "--save" not in specs["view"].argv
    argv = specs["view"].argv
    assert argv[argv.index("--serve-port") + 1] == "9999" and argv[argv.index("--web-port") + 1] == "9998"
    assert "view" not in {s.name for s in service_specs("tcp/127.0.0.1:7447", None, ("color",), record=None,
                                                         rrd=None)}
    saved = service_specs("tcp/127.0.0.1:7447", None, ("color",), record=None, rrd=Path("r.rrd"))[-1].argv
    assert "--save" in saved and "--serve" not in saved
    assert view.how_to_watch() == [
        "watch natively: rerun rerun+http://127.0.0.1:9999/proxy",
        "watch in a browser: http://127.0.0.1:9998/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9999%2Fproxy",
    ]
    args = argparse.Namespace(view=False, web=True, view_port=1, web_port=2)
    assert live_view_of(args) == LiveView(web=True, grpc_port=1, web_port=2)
    assert live_view_of(argparse.Namespace(view=False, web=False)) is None
