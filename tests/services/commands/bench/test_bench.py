"""``terrain bench`` runs on the bundled traverse and writes its flat keys (timings are printed, not asserted)."""

from __future__ import annotations

import json

from services.cli import main


def test_bench_writes_every_stage_and_the_mog_comparison(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--frames", "1", "--repeats", "1", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert set(result["stages"]) == {"stereo", "reproject", "color", "texture", "range", "bayes", "meta", "data", "map"}
    for s in result["stages"].values():
        assert s["median_ms"] > 0 and s["limit_ms"] >= 0
    # the fast evaluator must agree with scikit-learn (speed is reported, not asserted: shared machines are noisy)
    assert result["mog_max_posterior_diff"] < 1e-3 and result["mog_label_mismatch"] < 1e-3
    assert "| Fast MoG vs sklearn |" in capsys.readouterr().out


def test_map_scaling_reports_cost_and_bounded_memory():
    from itertools import islice

    from services.commands.bench.bench import BEACH, map_scaling
    from services.io.bundles import load_models
    from services.io.frames import read_stereo_frames

    models = load_models(BEACH.with_suffix(".models"))
    frame = next(islice(read_stereo_frames(BEACH), 30, 31))
    grow = map_scaling(frame, models, frames=400, probes=(100, 400))
    assert set(grow) == {100, 400}
    assert all(g["ms"] > 0 for g in grow.values())
    assert grow[100]["mb"] == grow[400]["mb"] > 0  # the rover-centred window: memory does not grow with frames
