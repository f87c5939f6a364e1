"""Overload over real zenoh: a 30 frames/s live source into live-mode services that cannot keep up (bounded CI
version of ``terrain overload``): queues and memory bounded, the drops counted, the newest frames processed, latency
not growing."""

from __future__ import annotations

import numpy as np
import pytest

from services.commands.bench.overload import run_overload


@pytest.mark.slow  # 20 s of the default run's 12 min: `terrain overload` measures the same, with figures
def test_a_live_source_faster_than_the_pipeline_stays_bounded(tmp_path):
    r = run_overload(fps=30.0, seconds=8.0, window_s=3.0, sample_s=1.0, drain_s=2.0, log_dir=tmp_path / "logs")
    sent, mapped = r["frames_sent"], r["frames_mapped"]
    assert sent >= 200  # the source kept its pace (8 s at 30 frames/s, with slack for a loaded machine)
    assert 0 < mapped < sent  # it cannot keep up: frames are dropped ...
    assert sum(r["dropped"].values()) > 0, r["dropped"]  # ... and counted on diagnostics
    assert all(v == 0 for v in r["restarts"].values()), r["restarts"]
    # the newest frames are processed: within 3 s of the source. (Not tighter yet: a live stage drops single
    # messages, so frames missing their right image or odometry wait in features' max_pending=128 list; see the
    # issue notes: features should drop whole frames / keep max_pending small in live mode.)
    assert r["last_sequence_mapped"] >= sent - 90
    # latency does not grow without limit: the last seconds are not much slower than the first ones (a queue that
    # grew with the backlog would make them 8 s / 30 fps x the deficit slower), and it stays within a few seconds
    lat = r["latency"]
    # (on a loaded machine the first window may map nothing yet: then the absolute bound alone)
    first = lat["first_p50_ms"] if np.isfinite(lat["first_p50_ms"]) else 0.0
    assert lat["last_p50_ms"] < max(3 * first, 1500), lat
    assert lat["last_p99_ms"] < 5000, lat
    # memory bounded: no service grows by more than 250 MB during the run (64 queued messages per stage)
    for name, samples in r["rss_mb"].items():
        mb = np.array([m for _, m in samples if np.isfinite(m)])
        assert mb.max() - mb[0] < 250, (name, mb)
