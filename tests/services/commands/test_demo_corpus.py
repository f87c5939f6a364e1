"""``terrain demo`` on each recording of the corpus (tests/services/corpus.py): every frame mapped or dropped.

Each run is a subprocess with a hard timeout: a recording the pipeline cannot pace (a frame that never completes)
must fail the test, not hang the suite. Two representative variants run by default, the rest are ``slow``.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pytest

from services.runtime.paths import REPO_ROOT
from tests.services.corpus import CORPUS, N_FRAMES, remaps_for

TIMEOUT_S = 120.0
STOP_S = 30.0  # after the timeout, the demo gets this long to stop its services on Ctrl-C
DEFAULT_RUN = ("ros1_compressed_tf_only", "ros2_mcap_odom_stops_right_lost", "ros2_sqlite_mono8")
REFUSED = re.compile(r"^  frame (\d+) refused by (\w+): (\w+): (.+)$", re.M)

#: What each recording's frames come to: frames -> (stage, reason) of those refused (the rest are mapped).
EXPECTED_REFUSALS = {
    # frame 1 lost its right image; odometry stops at 3.5 s: frames 4 and 5 lie 0.5 and 1.5 s past its last pose
    "ros2_mcap_odom_stops_right_lost": {1: ("features", "unpaired"), 4: ("features", "no_pose"),
                                        5: ("features", "no_pose")},
    # gray images into the color model trained on the traverse's colours: refused, not scored at 8 %
    "ros2_sqlite_mono8": {k: ("classify_color", "bad_input") for k in range(6)},
    # images the pipeline cannot take, and no camera mount: every frame ended with the reason at once (the mount
    # after max_wait_s)
    "ros2_mcap_rgba8": {k: ("features", "bad_input") for k in range(6)},
    "ros2_mcap_16uc1": {k: ("features", "bad_input") for k in range(6)},
    "ros2_sqlite_no_tf_static": {k: ("features", "incomplete") for k in range(6)},
    # every header stamp 0: frame 0 lies decades before the odometry, the others repeat its stamp
    "ros2_sqlite_unstamped_camera": {0: ("features", "no_pose"),
                                     **{k: ("features", "duplicate_stamp") for k in range(1, 6)}},
}


@dataclass(frozen=True)
class DemoRun:
    """What one ``terrain demo`` subprocess did."""

    returncode: int | None
    out: str
    err: str
    timed_out: bool

    def tail(self, chars: int = 3000) -> str:
        return f"--- stdout\n{self.out[-chars:]}\n--- stderr\n{self.err[-chars:]}"


def run_demo(recording: Path, name: str, results: Path, *, remap: bool = False) -> DemoRun:
    """``terrain demo RECORDING`` (with the corpus remaps under ``rover`` when ``remap``: by default the pipeline
    takes the inputs at the root as they are), stopped (Ctrl-C, then kill) after :data:`TIMEOUT_S`."""
    remaps = [arg for r in remaps_for(recording) for arg in ("--remap", r)] if remap else []
    cmd = [sys.executable, "-m", "services.cli", "demo", str(recording), "--no-rrd", "--name", name,
           "--results", str(results), "--max-frames", str(N_FRAMES), *remaps]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
        return DemoRun(proc.returncode, out, err, False)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)  # the demo stops its supervised services on the way out
        try:
            out, err = proc.communicate(timeout=STOP_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        return DemoRun(None, out, err, True)


def frame_counts(out: str) -> tuple[int, int, int]:
    """(frames replayed, mapped, refused) from the demo's closing line."""
    counts = re.search(r"(\d+) frames replayed in lockstep .*?; (\d+) frames mapped; (\d+) refused;", out)
    assert counts, "the demo printed no frame counts"
    return int(counts.group(1)), int(counts.group(2)), int(counts.group(3))


def _params():
    for name in sorted(CORPUS):
        marks = [] if name in DEFAULT_RUN else [pytest.mark.slow]
        yield pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", list(_params()))
def test_demo_maps_or_refuses_with_a_reason_every_frame_of_a_recorded_bag(tmp_path, name):
    recording = CORPUS[name](tmp_path / "corpus")
    run = run_demo(recording, name, tmp_path / "results")
    assert not run.timed_out, f"{name}: terrain demo still running after {TIMEOUT_S:.0f} s\n{run.tail()}"
    assert run.returncode == 0, f"{name}: exit {run.returncode}\n{run.tail()}"
    replayed, mapped, refused = frame_counts(run.out)
    assert replayed == N_FRAMES, f"{name}: {replayed} frames replayed for {N_FRAMES} stereo frames\n{run.tail()}"
    reasons = {int(seq): (stage, reason) for seq, stage, reason, _ in REFUSED.findall(run.out)}
    assert reasons == EXPECTED_REFUSALS.get(name, {}), run.tail()
    assert (mapped, refused) == (N_FRAMES - len(reasons), len(reasons)), run.tail()
    assert "neither mapped nor refused" not in run.out and " 0 re-sent" in run.out
    dropped = Counter(reason for stage, reason in reasons.values() if stage == "features" and reason != "bad_input")
    if dropped:  # the stage's health counts them per reason
        per_reason = ", ".join(f"dropped.{r} {n}" for r, n in sorted(dropped.items()))
        assert f"features: dropped {sum(dropped.values())}, bad 0 ({per_reason})" in run.out, run.tail()
    for stage in {stage for stage, reason in reasons.values() if reason == "bad_input"}:  # counted as bad
        health = re.search(rf"^  {stage}: dropped \d+, bad (\d+) \(.*bad\.", run.out, re.M)
        assert health and int(health.group(1)) >= sum(s == stage for s, _ in reasons.values()), run.tail()


@pytest.mark.slow
def test_the_corpus_remapped_under_our_namespace_streams_the_same(tmp_path):
    name = "ros2_sqlite_rgb8_odom50"
    run = run_demo(CORPUS[name](tmp_path / "corpus"), name, tmp_path / "results", remap=True)
    assert run.returncode == 0 and frame_counts(run.out) == (N_FRAMES, N_FRAMES, 0), run.tail()
