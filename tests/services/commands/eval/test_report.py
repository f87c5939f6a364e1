"""Tests of services.commands.eval.report: Markdown numbers (hand-computed) and the PNGs written for a small result."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.image import imread

from pipeline.classes import UNKNOWN as U
from pipeline.evaluation.metrics import roc_curves, score_constant, score_image, summarize
from services.commands.eval.report import (
    ACCURACY_METRICS,
    accuracy_figure,
    class_setting,
    confusion_figure,
    iou_cell,
    markdown_table,
    per_image_table,
    plot_confusion,
    recall_cell,
    recall_figure,
    roc_figure,
    write_curve_report,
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
    # mean acc 17/24 = 70.8 %, std 1/24 = 4.2; balanced 53/72 = 73.6, std 1/72 = 1.4; pooled 70.0, 7/9 = 77.8;
    # no pixel counts, so pixel acc and mIoU are the pooled patch confusion's (marked †): [[2,1,0],[1,4,0],[0,0,1]]
    # and 1 sand abstention: 7/10; IoU 2/4, 4/7, 1/1 -> 69.0
    assert bayes == "| bayes | 2 | 10 | 70.8 ± 4.2 | 73.6 ± 1.4 | 70.0 | 77.8 | 70.0† | 69.0† | 64.7 |"
    majority = next(line for line in text.splitlines() if line.startswith("| majority"))
    # a: 2/6 right, balanced (0+1+0)/3; b: 4/4, balanced 1. Pooled 6/10, recall (0, 1, 0) -> 33.3; IoU (0, 6/10, 0)
    assert majority == "| majority | 2 | 10 | 66.7 ± 33.3 | 66.7 ± 33.3 | 60.0 | 33.3 | 60.0† | 20.0† | – |"
    header = text.splitlines()[2]
    assert header == ("| Method | Images | Patches | Accuracy | Mean balanced | Pooled acc | Pooled balanced | "
                      "Pixel acc | mIoU | Thesis |")
    assert "† patch-level" in text
    assert "Thesis" not in markdown_table(summaries, title="x")


def test_markdown_table_per_class_recall_and_iou(result):
    _, summaries, _ = result
    names = {"bayes": NAMES, "majority": NAMES}
    text = markdown_table(summaries, title="MER", class_names=names)
    rows = [line for line in text.splitlines() if line.startswith("| bayes")]
    assert rows[0].endswith("| 70.0 | 77.8 | 70.0† | 69.0† |")
    # pooled recall rock 2/3, sand 4/6, mixed 1/1; IoU 2/4, 4/7, 1/1
    assert rows[1] == "| bayes | rock 66.7 · sand 66.7 · mixed 100.0 | rock 50.0 · sand 57.1 · mixed 100.0 |"
    assert "| Method | Recall per class (pooled, %) | IoU per class (pooled pixels, %) |" in text
    assert recall_cell(summaries["bayes"], ("rock", "sand")) == "–"  # names that do not fit
    assert iou_cell(summaries["bayes"], ("rock", "sand")) == "–"


def test_markdown_table_pixel_level_and_within_120_columns():
    counts = np.array([[10, 4, 0, 2], [0, 12, 3, 1], [5, 0, 8, 3], [0, 6, 0, 10]])
    score = score_image(np.array([0, 1, 2, 1]), np.array([0, 1, 1, U]), n_classes=3, pixel_counts=counts)
    summary = summarize({f"tile/{k}": score for k in range(53)})
    names = ("soil", "bedrock", "sand")
    many = {name: summary for name in ("majority", "mlp_ctx_ens_smooth", "lr_mlp_gbt_sub_ave")}
    text = markdown_table(many, thesis={"bayes": 64.7}, title="AI4Mars", class_names=dict.fromkeys(many, names))
    assert "†" not in text
    row = next(line for line in text.splitlines() if line.startswith("| mlp_ctx_ens_smooth | 53"))
    assert row.endswith(f"| {100 * 22 / 48:.1f} | {100 * (10 / 19 + 12 / 38) / 3:.1f} | – |")
    assert max(len(line) for line in text.splitlines()) <= 120


def test_recall_figure_and_curve_report(tmp_path, result):
    _, summaries, _ = result
    fig = recall_figure(summaries, NAMES, title="MarsScapes")
    ax = fig.axes[0]
    assert "MarsScapes" in fig.get_suptitle() and ax.get_xlabel() == "Method" and ax.get_ylabel() == "Recall (%)"
    heights = sorted(round(p.get_height(), 1) for p in ax.patches)
    assert heights == [0.0, 0.0, 66.7, 66.7, 100.0, 100.0]  # bayes 2/3, 4/6, 1/1; majority (0, 1, 0)
    assert any(line.get_ydata()[0] == 60.0 for line in ax.get_lines())  # the 60 % target
    path = write_curve_report(tmp_path, "## Learning curve: x\n\n| a |", title="Curve")
    assert path.read_text(encoding="utf-8") == (
        "# Curve\n\n## Learning curve: x\n\n| a |\n\n"
        "![Learning curve: test accuracy against training panoramas](learning_curve.png)\n"
    )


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
    assert "| bayes | 2 | 10 | 70.8 ± 4.2 | 73.6 ± 1.4 | 70.0 | 77.8 | 70.0† | 69.0† | 64.7 |" in text
    assert "| bayes | 66.7 | 66.7 | 100.0 |" in text  # pooled recall rock 2/3, sand 4/6, mixed 1/1
    iou = text.split("## Per-class IoU (pooled pixel confusion, %)")[1]
    assert "| bayes | 50.0 | 57.1 | 100.0 |" in iou.split("##")[0]  # IoU 2/4, 4/7, 1/1
    assert "## Pixel accuracy per image (%)" in text and "## mIoU per image" in text
    for png in ("accuracy.png", "recall.png", "confusion.png", "roc.png"):
        assert f"]({png})" in text
    assert text.rstrip().endswith("seed 0")
    _assert_png(tmp_path / "out" / "roc.png", (360, 720))  # two 3.6-inch panels at 100 dpi
    _assert_png(tmp_path / "out" / "confusion.png", (340, 680))
    assert 0.75 < curves["bayes"]["rock"].auc <= 1.0 and 0.3 < curves["majority"]["rock"].auc < 0.7
    _assert_png(tmp_path / "out" / "accuracy.png", (640, 720))  # 2 x 2 panels of 3.6 x 3.2 inches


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


def _chance_levels(ax):
    """The chance lines of an axis: legend label -> {(y in %, x from, x to)} of its lines and segments."""
    levels = {}
    for line in ax.get_lines():
        if line.get_label().startswith("chance"):
            x0, x1 = line.get_xdata()
            y0, y1 = line.get_ydata()
            assert y0 == y1 and line.get_transform() != ax.transData  # axhline: across the whole axis
            levels[line.get_label()] = {(round(y0, 6), "axis")}
    for coll in ax.collections:
        label = coll.get_label().lstrip("_")
        if label.startswith("chance"):
            for (x0, y0), (x1, y1) in coll.get_segments():
                assert y0 == y1
                levels.setdefault(label, set()).add((round(float(y0), 6), round(float(x0 + x1) / 2)))
    return levels


def test_accuracy_figure_one_metric_per_axis_with_chance(result):
    _, summaries, _ = result
    fig = accuracy_figure(summaries, thesis={"bayes": 64.7}, title="MarsScapes", class_names=NAMES)
    axes = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title() for ax in axes] == [name for _, _, name in ACCURACY_METRICS]
    assert len({ax.get_title() for ax in axes}) == 4  # one metric per axis, none repeated
    suptitle = fig.get_suptitle()
    assert "MarsScapes" in suptitle and "3-class rock/sand/mixed" in suptitle
    for ax, (metric, _, _) in zip(axes, ACCURACY_METRICS, strict=True):
        assert _chance_levels(ax) == {"chance (1/3)": {(round(100 / 3, 6), "axis")}}
        heights = [p.get_height() for p in ax.patches]
        assert heights == pytest.approx([100 * getattr(summaries[m], metric) for m in ("bayes", "majority")])
        assert ax.get_ylim() == (0, 100)
    # the thesis's accuracy is drawn only beside the metric it reports (mean accuracy per image)
    thesis = [[line for line in ax.get_lines() if line.get_label().startswith("thesis")] for ax in axes]
    assert [len(t) for t in thesis] == [1, 0, 0, 0]
    assert list(thesis[0][0].get_ydata()) == [64.7]


def test_accuracy_chance_per_method_when_class_spaces_differ(result):
    _, summaries, _ = result
    two = summarize({"a": score_image(np.array([0, 1, 1]), np.array([0, 1, 0]), n_classes=2)})
    spaces = {"bayes": NAMES, "majority": NAMES, "color": ("rock", "sand")}
    fig = accuracy_figure({**summaries, "color": two}, title="MarsScapes", class_names=spaces)
    assert "3-class rock/sand/mixed; color: 2-class rock/sand" in fig.get_suptitle()
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["chance (1/3)", "chance (1/2)"]
    for ax in fig.axes:  # a segment over each bar (x = 0, 1, 2) at its method's 1/k
        assert _chance_levels(ax) == {"chance (1/3)": {(round(100 / 3, 6), 0), (round(100 / 3, 6), 1)},
                                      "chance (1/2)": {(50.0, 2)}}


def test_class_setting():
    assert class_setting(NAMES) == "3-class rock/sand/mixed"
    assert class_setting({"b": ("soil", "sand"), "a": ("soil", "bedrock", "sand")}) == (
        "3-class soil/bedrock/sand; b: 2-class soil/sand")
    spaces = {"majority": NAMES, "color": ("rock", "sand"), "texture": ("smooth", "rough"), "bayes": NAMES}
    assert class_setting(spaces) == "3-class rock/sand/mixed; color: 2-class rock/sand; texture: 2-class smooth/rough"
    assert class_setting(spaces, ["color", "texture"]) == "2-class rock/sand; texture: 2-class smooth/rough"


def test_every_report_figure_has_a_title(tmp_path, result):
    _, summaries, curves = result
    confusions = {m: s.confusion for m, s in summaries.items()}
    figures = {
        "accuracy": accuracy_figure(summaries),
        "confusion": confusion_figure(confusions, NAMES, title="beach.mcap"),
        "roc": roc_figure(curves, title="beach.mcap"),
    }
    for name, fig in figures.items():
        assert fig.get_suptitle().strip(), name
    assert "beach.mcap" in figures["roc"].get_suptitle() and "ROC" in figures["roc"].get_suptitle()
    assert "beach.mcap" in figures["confusion"].get_suptitle()
