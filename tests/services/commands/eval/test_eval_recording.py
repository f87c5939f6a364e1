"""services.commands.eval.eval_recording: a traverse's test segment scored with the field's metrics too: pixel
accuracy and IoU at the pixel level (the labelled pixels of each 20 cm ground patch), in the JSON and the table."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.classes import UNKNOWN
from services.cli import main
from services.commands.eval.eval_recording import evaluate_recording
from services.io.bundles import load_models
from services.io.frames import read_stereo_frames


@pytest.fixture(scope="module")
def traverse(small_trained_traverse):
    """A small synthesised traverse (half of it the training segment) and a bundle trained on it: the session's
    (tests/services/conftest.py)."""
    return small_trained_traverse


def test_eval_recording_json_and_table_carry_pixel_accuracy_and_miou(traverse, tmp_path, capsys):
    path, models = traverse
    out = tmp_path / "eval.json"
    assert main(["eval", "recording", str(path), "--models", str(models), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| Pixel acc | mIoU |" in printed and "†" not in printed
    result = json.loads(out.read_text())
    for name, m in result["methods"].items():
        assert m["pixel_level"] is True, name
        assert 0.0 <= m["pixel_accuracy"] <= 1.0 and 0.0 <= m["mean_iou"] <= 1.0, name
        assert set(m["per_class_iou"]) == set(m["per_class_recall"]), name
        assert m["pixels"] > m["patches"] > 0, name  # many labelled pixels per ground patch


def test_recording_pixel_counts_are_the_labelled_pixels_of_the_patches(traverse):
    path, models_path = traverse
    models = load_models(models_path)
    out = evaluate_recording(path, models)
    bayes = out["predictions"]["bayes"]
    frames = {f"frame {f.sequence:04d}": f for f in read_stereo_frames(path)}
    n = len(models.setup.classes)
    for unit, counts in bayes.pixel_counts.items():
        assert counts.shape == (len(bayes.truth[unit]), n + 1)
        labels = frames[unit].labels
        # every scored pixel is a labelled one (patches cover part of the image: the ground in range)
        assert 0 < counts[:, :n].sum() <= int((labels != UNKNOWN).sum())
    # a modality's counts are in its own space and only where it had data
    for m in models.setup.modalities:
        mp = out["predictions"].get(m.name)
        if mp is None:
            continue
        for unit, counts in mp.pixel_counts.items():
            assert counts.shape[1] == len(m.classes) + 1
            no_data = ~np.isfinite(mp.posteriors[unit]).all(axis=1)
            assert not counts[no_data, :-1].any()
