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
