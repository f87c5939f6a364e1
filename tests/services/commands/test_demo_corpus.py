"""``terrain demo`` on each recording of the corpus (tests/services/corpus.py): every frame mapped or dropped.

Each run is a subprocess with a hard timeout: a recording the pipeline cannot pace (a frame that never completes)
must fail the test, not hang the suite. Two representative variants run by default, the rest are ``slow``.
"""

from __future__ import annotations

import ast
import os
import re
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from services.runtime.paths import REPO_ROOT
from tests.services.corpus import CORPUS, N_FRAMES, remaps_for

TIMEOUT_S = 120.0
STOP_S = 30.0  # after the timeout, the demo gets this long to stop its services on Ctrl-C
DEFAULT_RUN = ("ros2_sqlite_rgb8_odom50", "ros1_compressed_tf_only")
REASON = re.compile(r"features: frame \d+: \S")

#: How the demo fails on the corpus today (issue 14), measured: delete an entry once the fix makes it pass (strict:
#: an unexpected pass fails the run, so a stale entry is noticed).
_GROUPING = ("replay groups frames by exact log time: frame 0 is the recording's first message alone (no image), its "
             "FrameDone never comes and lockstep re-sends it every 10 s until the timeout")
_NO_TF_POSE = "; and features takes no pose from /tf (frames wait for an /odom that never comes)"
KNOWN_FAILURES = {name: _GROUPING + (_NO_TF_POSE if "tf_only" in name else "") for name in CORPUS}


@dataclass(frozen=True)
class DemoRun:
    """What one ``terrain demo`` subprocess did."""

    returncode: int | None
    out: str
    err: str
    timed_out: bool

    def tail(self, chars: int = 3000) -> str:
        return f"--- stdout\n{self.out[-chars:]}\n--- stderr\n{self.err[-chars:]}"


def run_demo(recording: Path, name: str, results: Path) -> DemoRun:
    """``terrain demo RECORDING`` with the corpus remaps, stopped (Ctrl-C, then kill) after :data:`TIMEOUT_S`."""
    remaps = [arg for r in remaps_for(recording) for arg in ("--remap", r)]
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


def frame_counts(out: str) -> tuple[int, int, dict[str, int]]:
    """(frames replayed, frames mapped, drops per service) from the demo's closing line."""
    replayed = re.search(r"(\d+) frames replayed in lockstep", out)
    mapped = re.search(r"(\d+) frames mapped; drops per service (\{[^}]*\})", out)
    assert replayed and mapped, "the demo printed no frame counts"
    drops = {k: int(v) for k, v in ast.literal_eval(mapped.group(2)).items()}
    return int(replayed.group(1)), int(mapped.group(1)), drops


def _params():
    for name in sorted(CORPUS):
        marks = [] if name in DEFAULT_RUN else [pytest.mark.slow]
        if name in KNOWN_FAILURES:
            marks.append(pytest.mark.xfail(strict=True, reason=f"issue 14: {KNOWN_FAILURES[name]}"))
        yield pytest.param(name, marks=marks, id=name)


@pytest.mark.parametrize("name", list(_params()))
def test_demo_maps_or_drops_every_frame_of_a_recorded_bag(tmp_path, name):
    recording = CORPUS[name](tmp_path / "corpus")
    run = run_demo(recording, name, tmp_path / "results")
    assert not run.timed_out, f"{name}: terrain demo still running after {TIMEOUT_S:.0f} s\n{run.tail()}"
    assert run.returncode == 0, f"{name}: exit {run.returncode}\n{run.tail()}"
    replayed, mapped, drops = frame_counts(run.out)
    assert replayed == N_FRAMES, f"{name}: {replayed} frames replayed for {N_FRAMES} stereo frames\n{run.tail()}"
    dropped = drops.get("features", 0)
    assert mapped + dropped == N_FRAMES, f"{name}: {mapped} mapped + {dropped} dropped != {N_FRAMES}\n{run.tail()}"
    if dropped:  # each drop with its reason in the features log
        log = (tmp_path / "results" / f"{name}_logs" / "features.log").read_text()
        assert len(REASON.findall(log)) >= dropped, f"{name}: {dropped} frames dropped without a reason\n{log[-2000:]}"
