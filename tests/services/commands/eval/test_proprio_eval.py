"""``terrain proprio-eval`` prints its table and writes the scores."""

import json

from services.cli import main


def test_proprio_eval_prints_the_table_and_writes_json(tmp_path, capsys):
    out = tmp_path / "proprio.json"
    assert main(["proprio-eval", "--train-seconds", "300", "--test-seconds", "150", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| vibration at 0.1 m/s + sinkage |" in text and "rock recall" in text
    scores = json.loads(out.read_text())
    assert set(scores) == {"vibration", "vibration at 0.1 m/s", "vibration at 0.1 m/s + sinkage"}
    assert 0.0 < scores["vibration at 0.1 m/s + sinkage"]["accuracy"] <= 1.0
