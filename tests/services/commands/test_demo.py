"""The main job over real zenoh: router + every service as its own process, lockstep replay, record, Rerun, score."""

from __future__ import annotations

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
                  "rover/terrain/class/range", "rover/terrain/map", "rover/terrain/done", "rover/terrain/features"):
        assert counts[topic] == 3, topic
    assert counts["rover/diagnostics"] > 0
    # the Rerun recording has every stage
    entities = Counter()
    for chunk in rr.chunk.RrdReader(str(tmp_path / "t.rrd")).stream():
        entities[str(chunk.entity_path)] += chunk.num_rows
    for path in ("/rover/stereo/left/image_raw/compressed", "/rover/stereo/points2", "/rover/terrain/fused/bayes",
                 "/rover/terrain/class/color/image", "/rover/terrain/map/grid"):
        assert entities[path] >= 3, (path, entities[path])  # one row per frame (+ static context)
