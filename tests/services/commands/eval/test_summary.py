"""services.commands.eval.summary: a run's summary scores every part of it (a restarted recorder's included, each
message once), names the files it read, where a full disk stopped the recording, and skips what does not decode."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from schemas import topics as T
from services.commands.eval.summary import summarize_run
from services.io import split_recorder as record_mod
from services.io.bundles import load_models
from services.io.recording_parts import recording_parts
from services.io.recording_reader import open_recording
from services.io.recording_writer import RecordingWriter
from services.nodes.record import DEFAULT_TOPICS, SplitRecorder
from services.nodes.replay import recording_envelopes
from services.nodes.stages import run_in_process
from services.runtime.config import load_config
from services.runtime.node import Envelope
from services.runtime.paths import REPO_ROOT
from tests.services.small_disk import small_disk  # noqa: F401 - the fixture

BEACH = REPO_ROOT / "recordings" / "beach.mcap"
FRAMES = 6
RECORDED = {*(t for t in DEFAULT_TOPICS if t not in {*T.WHEEL_IMU.values(), *T.WHEEL_STATE.values()}), T.FEATURES}
"""What the demo records: the recorder's defaults without the wheels, plus the patch features."""


@pytest.fixture(scope="module")
def frames() -> list[list[Envelope]]:
    """The first FRAMES frames of the bundled traverse through every stage in this process (the learner off):
    each frame's inputs and results as the demo records them."""
    config = load_config(None)
    config = replace(config, learn=replace(config.learn, enabled=False))
    batches = list(recording_envelopes(BEACH))[:FRAMES]
    out: list[list[Envelope]] = [[] for _ in batches]
    for env in run_in_process(config, (e for b in batches for e in b)):
        if env.topic in RECORDED:
            out[env.sequence].append(env)  # a frame's inputs and results carry its sequence (tf_static: 0)
    return out


@pytest.fixture(scope="module")
def setup():
    return load_models(load_config(None).models).setup


def _record(path, frames, *, flush: bool = False) -> SplitRecorder:
    rec = SplitRecorder(path)
    for frame in frames:
        for env in frame:
            rec.write(env)
    if flush:
        rec.flush()
    else:
        rec.close()
    return rec


def test_a_restarted_recorders_parts_are_scored_as_one_run(tmp_path, frames, setup, monkeypatch):
    """Frames 0-2 flushed by a recorder then killed (its file cut after the flush), frames 3-5 by the restarted
    one: the summary reads both files, each message once, and scores exactly what one uninterrupted file scores."""
    monkeypatch.setattr(record_mod, "HOLD_S", 0.0)  # a flush writes every held message out
    whole = tmp_path / "whole.mcap"
    _record(whole, frames)
    first = _record(tmp_path / "first.mcap", frames[:3], flush=True)  # not closed: what a kill -9 leaves
    out = tmp_path / "run.mcap"
    out.write_bytes(first.stats.files[0].read_bytes())
    _record(out, frames[3:])  # the restarted recorder: moves the cut file aside and continues it

    aside = tmp_path / "run.crashed-0.mcap"
    assert recording_parts(out) == [aside, out]
    assert open_recording(aside).summary().truncation is not None  # cut: no footer
    one, two = (summarize_run(p, setup) for p in (whole, out))
    assert two.frames == one.frames == FRAMES and two.scored_frames == one.scored_frames == FRAMES
    assert _scores(two) == _scores(one) and len(_scores(two)) >= 5  # the same accuracy, every frame once
    assert [(r.method, r.mean, r.frames) for r in two.successive] == [
        (r.method, r.mean, r.frames) for r in one.successive
    ]
    assert [p.path for p in two.parts] == [aside, out]
    n_aside = sum(len(f) for f in frames[:3]) + 3  # + the tf derived from each odometry
    assert [p.messages for p in two.parts] == [n_aside, sum(len(f) for f in frames[3:]) + 3]
    text = two.markdown(stream="bayes")
    assert (
        f"Results read from 2 files (the recorder restarted 1 time; each message once): {aside} ({n_aside} "
        "messages, frames 0-2 done, cut at byte"
    ) in text
    assert f"{out} ({two.parts[1].messages} messages, frames 3-5 done)" in text
    assert f"Results read from {whole} ({one.parts[0].messages} messages, frames 0-5 done)" in one.markdown(
        stream="bayes"
    )


def test_an_undecodable_message_is_counted_and_skipped_and_the_summary_printed(tmp_path, frames, setup):
    """Garbage CDR with the right type name on fused/bayes (anyone on the bus can send it; another writer may
    have recorded it): skipped, named, the other frames scored as without it."""
    path = tmp_path / "run.mcap"
    garbage = b"\x00\x01\x00\x00" + np.random.default_rng(7).integers(0, 256, 200, dtype=np.uint8).tobytes()
    with RecordingWriter(path) as w:
        for frame in frames:
            for env in frame:
                w.write_raw(T.topic(env.topic), env.typename, env.encode(), log_time_ns=_stamp(env))
        w.write_raw(T.topic(T.FUSED["bayes"]), T.TOPIC_TYPES[T.FUSED["bayes"]], garbage, log_time_ns=2 * 10**9)
    clean = tmp_path / "clean.mcap"
    _record(clean, frames)
    got, want = summarize_run(path, setup), summarize_run(clean, setup)
    assert got.skipped == {"rover/terrain/fused/bayes": {"undecodable": 1}}
    assert _scores(got) == _scores(want) and got.frames == FRAMES
    assert "1 undecodable message on rover/terrain/fused/bayes skipped" in got.markdown(stream="bayes")


def test_a_full_disk_is_said_with_the_frame_the_recording_stopped_at(small_disk, frames, setup, monkeypatch):  # noqa: F811
    """The recorder writes onto a 1 MB tmpfs until it is full: the file stays readable, the summary scores what
    it holds and says where and why the recording stopped."""
    monkeypatch.setattr(record_mod, "HOLD_S", 0.0)
    monkeypatch.setattr(record_mod, "CHUNK_BYTES", 64 * 1024)  # ~one image a chunk: the disk fills between frames
    path = small_disk / "run.mcap"
    rec = SplitRecorder(path)
    for frame in frames:
        for env in frame:
            rec.write(env)
        rec.flush()
    rec.close()
    assert "No space left on device" in rec.stats.stopped and rec.stats.dropped["disk_full"] > 0
    summary = summarize_run(path, setup)
    assert 1 <= summary.frames < FRAMES  # what fitted before the disk was full
    at = int(summary.stopped.removeprefix("recording stopped at frame ").split(":")[0])
    assert at in (summary.frames - 1, summary.frames)  # the last frame mapped, or the next one's first results
    assert summary.stopped.startswith(f"recording stopped at frame {at}: No space left on device")
    assert summary.stopped in summary.markdown(stream="bayes")
    assert "stopped: No space left on device" in summary.notes()[0]


def _scores(summary) -> dict[str, tuple[float, int, int]]:
    """Method -> (mean accuracy, patches, frames) of a run summary."""
    return {k: (v.mean_accuracy, v.patches, v.images) for k, v in summary.summaries.items()}


def _stamp(env: Envelope) -> int:
    from services.nodes.record import log_time_ns

    return log_time_ns(env, 0)


# the recorder's own full-disk test (tests/services/nodes/test_record.py) runs by default
@pytest.mark.slow  # 18-40 s: the whole demo
def test_the_demo_goes_on_when_its_results_disk_is_full(small_disk, tmp_path, capsys):  # noqa: F811
    """``terrain demo`` with its results folder on a full 1 MB tmpfs (its logs and map checkpoint elsewhere, bound
    in): the recorder stops recording, not the run; every service exits 0 and the summary says what was saved
    (about 13 s here)."""
    import subprocess

    from services.cli import main

    logs = tmp_path / "logs"
    logs.mkdir()
    (small_disk / "full_logs").mkdir()
    bound = subprocess.run(
        ["mount", "--bind", str(logs), str(small_disk / "full_logs")], capture_output=True, text=True, check=False
    )
    if bound.returncode != 0:
        pytest.skip(f"cannot bind the logs folder: {bound.stderr.strip()}")
    try:
        code = main(["demo", "--no-rrd", "--max-frames", "8", "--name", "full", "--results", str(small_disk)])
    finally:
        subprocess.run(["umount", "-l", str(small_disk / "full_logs")], capture_output=True, check=False)
    printed = capsys.readouterr().out
    assert code == 0, printed
    assert f"Results read from {small_disk / 'full' / 'full_0.mcap'} (" in printed
    assert "stopped: No space left on device" in printed
    stopped = next(line for line in printed.splitlines() if line.startswith("recording stopped at frame "))
    assert stopped.split(": ")[1].startswith("No space left on device (what came after was not recorded")
    assert "'record': 0" in printed.split("exit codes")[-1] and "restarts {'router': 0" in printed
    errors = [line for line in (logs / "record.log").read_text().splitlines() if "ERROR" in line.split()[:3]]
    assert len(errors) == 1 and "full_0.mcap: No space left on device" in errors[0]
