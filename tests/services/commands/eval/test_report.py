"""Tests of services.commands.eval.report: Markdown numbers (hand-computed) and the PNGs written for a small result."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from pipeline.classes import UNKNOWN as U
from pipeline.evaluation.metrics import roc_curves, score_constant, score_image, summarize
from services.commands.eval.report import (
    markdown_table,
    per_image_table,
    plot_confusion,
    write_report,
)

NAMES = ("rock", "sand", "mixed")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def result():
    """Two methods on two images: ``bayes`` (hand-computed below) and a constant ``majority``."""
    truth_a = np.array([0, 0, 0, 1, 1, 2, U, U])
    truth_b = np.array([1, 1, 1, 1])
    bayes = {
        "a": score_image(truth_a, np.array([0, 0, 1, 1, U, 2, 0, U]), n_classes=3),
        "b": score_image(truth_b, np.array([1, 1, 1, 0]), n_classes=3),
    }
    majority = {"a": score_constant(truth_a, 1, n_classes=3), "b": score_constant(truth_b, 1, n_classes=3)}
    per_image = {"bayes": bayes, "majority": majority}
    summaries = {m: summarize(s) for m, s in per_image.items()}
    rng = np.random.default_rng(0)
    truth = rng.integers(0, 3, 200)
    curves = {}
    for method, signal in (("bayes", 0.6), ("majority", 0.0)):
        post = rng.dirichlet(np.ones(3), 200) + signal * np.eye(3)[truth]
        post /= post.sum(axis=1, keepdims=True)
        curves[method] = {NAMES[c]: curve for c, curve in roc_curves(truth, post, n_classes=3).items()}
    return per_image, summaries, curves


def test_markdown_table_numbers(result):
    _, summaries, _ = result
    text = markdown_table(summaries, thesis={"bayes": 64.7}, title="MER")
    assert text.startswith("## MER\n")
    bayes = next(line for line in text.splitlines() if line.startswith("| bayes"))
    # mean acc 17/24 = 70.8 %, std 1/24 = 4.2; balanced 53/72 = 73.6, std 1/72 = 1.4; pooled 70.0, 7/9 = 77.8
    assert bayes == "| bayes | 2 | 10 | 70.8 ± 4.2 | 73.6 ± 1.4 | 70.0 | 77.8 | 64.7 |"
    majority = next(line for line in text.splitlines() if line.startswith("| majority"))
    # a: 2/6 right, balanced (0+1+0)/3; b: 4/4, balanced 1. Pooled 6/10, recall (0, 1, 0) -> 33.3
    assert majority == "| majority | 2 | 10 | 66.7 ± 33.3 | 66.7 ± 33.3 | 60.0 | 33.3 | – |"
    assert "Thesis (%)" in text
    assert "Thesis" not in markdown_table(summaries, title="x")


def test_per_image_table(result):
    per_image, _, _ = result
    lines = per_image_table(per_image, metric="accuracy").splitlines()
    assert lines[0] == "| Image | bayes | majority |"
    assert lines[2] == "| a | 66.7 | 33.3 |"
    assert lines[3] == "| b | 75.0 | 100.0 |"
    balanced = per_image_table({"bayes": per_image["bayes"], "other": {"b": None}}).splitlines()
    assert balanced[2] == "| a | 72.2 | – |"
    with pytest.raises(ValueError, match="metric"):
        per_image_table(per_image, metric="f1")


def _assert_png(path, shape):
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    assert len(data) > 5_000
    img = imread(path)
    assert img.ndim == 3 and img.shape[2] in (3, 4)
    for got, want in zip(img.shape[:2], shape, strict=True):
        assert 0.9 * want <= got <= 1.1 * want
    assert img[..., :3].std() > 0.02  # not blank


def test_write_report(tmp_path, result):
    per_image, summaries, curves = result
    thesis = {"bayes": 64.7, "majority": 61.0}
    path = write_report(
        tmp_path / "out",
        title="Synthetic",
        summaries=summaries,
        per_image=per_image,
        curves=curves,
        confusions=None,
        class_names=NAMES,
        thesis=thesis,
        extra_markdown="seed 0",
    )
    assert path == tmp_path / "out" / "report.md"
    text = path.read_text(encoding="utf-8")
    assert text.startswith("# Synthetic\n")
    assert "| bayes | 2 | 10 | 70.8 ± 4.2 | 73.6 ± 1.4 | 70.0 | 77.8 | 64.7 |" in text
    assert "| bayes | 66.7 | 66.7 | 100.0 |" in text  # pooled recall rock 2/3, sand 4/6, mixed 1/1
    for png in ("accuracy.png", "confusion.png", "roc.png"):
        assert f"]({png})" in text
    assert text.rstrip().endswith("seed 0")
    _assert_png(tmp_path / "out" / "roc.png", (360, 720))  # two 3.6-inch panels at 100 dpi
    _assert_png(tmp_path / "out" / "confusion.png", (340, 680))
    assert 0.75 < curves["bayes"]["rock"].auc <= 1.0 and 0.3 < curves["majority"]["rock"].auc < 0.7
    _assert_png(tmp_path / "out" / "accuracy.png", (380, 400))


def test_write_report_without_curves(tmp_path, result):
    per_image, summaries, _ = result
    write_report(
        tmp_path,
        title="t",
        summaries=summaries,
        per_image=per_image,
        curves=None,
        confusions=None,
        class_names=NAMES,
        thesis=None,
    )
    assert not (tmp_path / "roc.png").exists()
    assert "roc.png" not in (tmp_path / "report.md").read_text(encoding="utf-8")
    assert (tmp_path / "confusion.png").read_bytes()[:8] == PNG_MAGIC


def test_plot_confusion_checks_shape(tmp_path):
    with pytest.raises(ValueError, match="confusions"):
        plot_confusion({"bayes": np.zeros((2, 2))}, NAMES, tmp_path / "c.png")
    with pytest.raises(ValueError, match="abstained"):
        plot_confusion({"bayes": np.eye(3)}, NAMES, tmp_path / "c.png", abstained={"bayes": np.zeros(2)})
