"""The demo's services as calls in one process (``terrain bench --e2e``'s bound without transport): what it records
is what run A's recorder records, and the pass writes a real recording of it."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader

from services.commands.bench import in_process
from services.commands.demo import service_specs
from services.io.bundles import load_models
from services.runtime.paths import REPO_ROOT

BEACH = REPO_ROOT / "recordings" / "beach.mcap"


def _recorded_by_run_a(tmp_path: Path) -> set[str]:
    """The ``--topics`` of the record service as run A starts it (``bench_e2e.run_e2e``)."""
    specs = service_specs(
        "tcp/127.0.0.1:7447",
        None,
        ("color", "texture", "range"),
        record=tmp_path / "r.mcap",
        rrd=None,
        learning=True,
        record_wheels=False,
        record_class_ids=False,
    )
    argv = next(s.argv for s in specs if s.name == "record")
    return set(argv[argv.index("--topics") + 1 :])


def test_it_records_what_run_as_recorder_records(tmp_path):
    assert in_process.DEMO_RECORDED == _recorded_by_run_a(tmp_path)


def test_one_pass_records_every_frame_of_the_recorded_topics(tmp_path, monkeypatch):
    """The pass is real work: its recorder's file (read by mcap's reader) holds every frame's overlays, classes and
    map."""
    kept = []
    real = in_process.SplitRecorder

    def keeping(path, **kwargs):
        target = tmp_path / Path(path).name
        kept.append(target)
        return real(target, **kwargs)

    monkeypatch.setattr(in_process, "SplitRecorder", keeping)
    models = load_models(BEACH.with_suffix(".models"))
    ms = in_process.in_process_cpu_once(BEACH, models, n_frames=6, warm=2)
    assert ms > 0
    with kept[0].open("rb") as f:  # mcap's own reader
        topics = [channel.topic for _, channel, _ in make_reader(f).iter_messages()]
    for topic in ("terrain/map", "terrain/fused/bayes/overlay/compressed", "terrain/class/color"):
        assert sum(t.endswith(topic) for t in topics) == 6, topic
