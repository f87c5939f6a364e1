"""Evaluation reports: Table 4-2-style Markdown tables and PNG plots (ROC, confusion, accuracy bars), each titled.

Plots are drawn on the Agg backend, fixed in this module: every figure is a
:class:`matplotlib.figure.Figure` attached to a :class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`,
so nothing here touches ``pyplot``'s global state or needs a display, and the caller's backend is left alone.
"""

from __future__ import annotations

import logging
import math
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from pipeline.evaluation.metrics import ImageScore, MethodSummary, RocCurve

log = logging.getLogger(__name__)

DASH = "–"
"""Shown in tables where a value is missing or undefined."""

ROC_PNG = "roc.png"
CONFUSION_PNG = "confusion.png"
ACCURACY_PNG = "accuracy.png"
REPORT_MD = "report.md"


def _pct(value: float | None) -> str:
    """A fraction as a percentage with one decimal, or a dash for None / NaN."""
    if value is None or not math.isfinite(float(value)):
        return DASH
    return f"{100.0 * float(value):.1f}"


def _pct_pm(mean: float, std: float) -> str:
    if not math.isfinite(mean):
        return DASH
    return f"{_pct(mean)} ± {_pct(std)}" if math.isfinite(std) else _pct(mean)


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]], *, align: Sequence[str]) -> str:
    lines = [_row(header), "|" + "|".join(align) + "|"]
    lines += [_row(r) for r in rows]
    return "\n".join(lines)


PIXEL_LEVEL_MARK = "†"
"""Marks a pixel accuracy or mIoU computed from the patch confusion (the method's predictions had no pixel counts)."""


def markdown_table(
    summaries: Mapping[str, MethodSummary],
    *,
    thesis: Mapping[str, float] | None = None,
    title: str = "Classifier results",
    class_names: Mapping[str, Sequence[str]] | None = None,
) -> str:
    """A Table 4-2-style summary: one row per method (§4.2), with the field's pixel accuracy and mIoU.

    Parameters
    ----------
    summaries : mapping of method name to MethodSummary
        Rows, in the mapping's order.
    thesis : mapping of method name to float, keyword-only, optional
        The thesis's figure per method **in percent** (e.g. ``{"bayes": 64.7}``); adds a "Thesis" column,
        with a dash for methods it lacks.
    title : str, keyword-only
        Heading above the table (level 2).
    class_names : mapping of method name to sequence of str, keyword-only, optional
        Each method's class names; adds a per-class table below: pooled recall and pooled pixel IoU per class
        (``rock 74.0 · sand 72.1 · mixed 71.3``).

    Returns
    -------
    str
        Markdown: heading, a blank line, the table, a note. Columns (all %): method, images, patches, accuracy
        (mean ± std over images), mean balanced (± std), pooled accuracy, pooled balanced (patches of all
        images), pixel acc and mIoU (the pooled pixel confusion; marked † where patch-level), [thesis]. Lines
        stay within 120 columns for method names of up to 20 characters.
    """
    if not summaries:
        raise ValueError("summaries is empty")
    header = ["Method", "Images", "Patches", "Accuracy", "Mean balanced", "Pooled acc", "Pooled balanced",
              "Pixel acc", "mIoU"]  # fmt: skip
    align = [":---"] + ["---:"] * 8
    if thesis is not None:
        header.append("Thesis")
        align.append("---:")
    rows = []
    for method, s in summaries.items():
        mark = "" if s.pixel_level else PIXEL_LEVEL_MARK
        row = [
            str(method),
            str(s.images),
            str(s.patches),
            _pct_pm(s.mean_accuracy, s.std),
            _pct_pm(s.mean_balanced_accuracy, s.std_balanced_accuracy),
            _pct(s.pooled_accuracy),
            _pct(s.pooled_balanced_accuracy),
            _pct(s.pixel_accuracy) + mark,
            _pct(s.mean_iou) + mark,
        ]
        if thesis is not None:
            value = thesis.get(method)
            row.append(DASH if value is None else f"{float(value):.1f}")
        rows.append(row)
    std_kind = "population" if all(s.ddof == 0 for s in summaries.values()) else "sample"
    note = [f"All in %. Accuracy, mean balanced: mean ± {std_kind} std over images; pooled: over all patches of all "
            "images.",
            "Pixel acc, mIoU: over all labelled pixels of all images, a patch's label applying to each of its pixels;",
            "mIoU = mean IoU over the classes in the truth or the prediction, of the pooled pixel confusion."]
    if any(not s.pixel_level for s in summaries.values()):
        note.append(f"{PIXEL_LEVEL_MARK} patch-level: no pixel counts, the patch confusion stands in for the pixels.")
    text = f"## {title}\n\n{_table(header, rows, align=align)}\n\n" + "\n".join(note) + "\n"
    if class_names is not None:
        text += "\n" + per_class_table(summaries, class_names) + "\n"
    return text


def per_class_table(summaries: Mapping[str, MethodSummary], class_names: Mapping[str, Sequence[str]]) -> str:
    """Per method, pooled recall per class (over patches) beside pooled IoU per class (over pixels), in %.

    Parameters
    ----------
    summaries : mapping of method name to MethodSummary
    class_names : mapping of method name to sequence of str
        Each method's class names (a method missing, or whose names do not fit, shows dashes).

    Returns
    -------
    str
        The Markdown table (no heading).
    """
    rows = [[str(m), recall_cell(s, class_names.get(m, ())), iou_cell(s, class_names.get(m, ()))]
            for m, s in summaries.items()]  # fmt: skip
    return _table(["Method", "Recall per class (pooled, %)", "IoU per class (pooled pixels, %)"], rows,
                  align=[":---", ":---", ":---"])


def recall_cell(summary: MethodSummary, names: Sequence[str]) -> str:
    """Pooled recall per class as ``rock 74.0 · sand 72.1`` (a dash for a class absent from the truth)."""
    if len(names) != len(summary.per_class_recall):
        return DASH
    return " · ".join(f"{n} {_pct(r)}" for n, r in zip(names, summary.per_class_recall, strict=True))


def iou_cell(summary: MethodSummary, names: Sequence[str]) -> str:
    """Pooled IoU per class as ``rock 52.0 · sand 61.3`` (a dash for a class absent from truth and prediction)."""
    iou = summary.per_class_iou
    if iou is None or len(names) != len(iou):
        return DASH
    return " · ".join(f"{n} {_pct(v)}" for n, v in zip(names, iou, strict=True))


PER_IMAGE_METRICS = ("balanced_accuracy", "accuracy", "pixel_accuracy", "mean_iou")
"""The :class:`ImageScore` attributes :func:`per_image_table` shows."""


def per_image_table(
    per_image_by_method: Mapping[str, Mapping[str, ImageScore | None]],
    *,
    metric: str = "balanced_accuracy",
) -> str:
    """Per-image scores, images as rows and methods as columns (the body of Table 4-2).

    Parameters
    ----------
    per_image_by_method : mapping of method name to mapping of image id to ImageScore or None
        Image rows are the union of the ids, in first-seen order; a missing or ``None`` score is a dash.
    metric : {"balanced_accuracy", "accuracy", "pixel_accuracy", "mean_iou"}, keyword-only
        Which score to show, in percent.

    Returns
    -------
    str
        The Markdown table (no heading).
    """
    if metric not in PER_IMAGE_METRICS:
        raise ValueError(f"metric must be one of {', '.join(PER_IMAGE_METRICS)}, got {metric!r}")
    if not per_image_by_method:
        raise ValueError("per_image_by_method is empty")
    methods = list(per_image_by_method)
    images: dict[str, None] = {}
    for scores in per_image_by_method.values():
        images.update(dict.fromkeys(scores))
    rows = []
    for image in images:
        cells = [str(image)]
        for m in methods:
            score = per_image_by_method[m].get(image)
            cells.append(DASH if score is None else _pct(getattr(score, metric)))
        rows.append(cells)
    return _table(["Image", *methods], rows, align=[":---"] + ["---:"] * len(methods))


ACCURACY_METRICS: tuple[tuple[str, str | None, str], ...] = (
    ("mean_accuracy", "std", "Mean accuracy per image (± std)"),
    ("mean_balanced_accuracy", "std_balanced_accuracy", "Mean balanced accuracy per image (± std)"),
    ("pooled_accuracy", None, "Pooled accuracy (all patches)"),
    ("pooled_balanced_accuracy", None, "Pooled balanced accuracy (all patches)"),
)
"""The panels of ``accuracy.png``, one metric each: :class:`MethodSummary` attribute, its std attribute, title."""


def _figure(n_panels: int, *, panel: float = 3.6, max_cols: int = 3,
            width: float | None = None) -> tuple[Figure, np.ndarray]:
    cols = max(1, min(max_cols, n_panels))
    rows = math.ceil(n_panels / cols)
    fig = Figure(figsize=((width or panel) * cols, panel * rows), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False).ravel())
    for ax in axes[n_panels:]:
        ax.set_visible(False)
    return fig, axes


def _save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=fig.dpi)
    log.info("wrote %s", path)
    return path


def _suptitle(fig: Figure, what: str, title: str | None) -> None:
    """``what`` (the kind of figure) above ``title`` (the data set and classes), as the figure's suptitle."""
    fig.suptitle(what if not title else f"{title}\n{what}", fontsize="medium")


def class_setting(
    class_names: Sequence[str] | Mapping[str, Sequence[str]], methods: Sequence[str] | None = None
) -> str:
    """The class setting of a report in words, e.g. ``"3-class rock/sand/mixed"``.

    Parameters
    ----------
    class_names : sequence of str, or mapping of method name to sequence of str
        Shared class names, or each method's.
    methods : sequence of str, optional
        With a mapping: the methods to describe, in order (default: every key).

    Returns
    -------
    str
        The first largest class space as ``"<k>-class a/b/c"``; methods of another space are added after a
        semicolon, e.g. ``"3-class rock/sand/mixed; color: 2-class rock/sand; texture: 2-class smooth/rough"``.
    """
    if not isinstance(class_names, Mapping):
        return f"{len(class_names)}-class {'/'.join(class_names)}"
    spaces = {m: tuple(class_names[m]) for m in (methods if methods is not None else list(class_names))}
    main = max(spaces.values(), key=len)  # the first of the most classes (fusion's, not a modality's own space)
    text = f"{len(main)}-class {'/'.join(main)}"
    others: dict[tuple[str, ...], list[str]] = {}
    for method, names in spaces.items():
        if names != main:
            others.setdefault(names, []).append(method)
    for names, ms in others.items():
        text += f"; {', '.join(ms)}: {len(names)}-class {'/'.join(names)}"
    return text


def roc_figure(curves_by_method: Mapping[str, Mapping[str, RocCurve]], *, title: str | None = None) -> Figure:
    """ROC curves per class over confidence thresholds, one panel per method (Fig. 4.11).

    Parameters
    ----------
    curves_by_method : mapping of method name to mapping of class name to RocCurve
        From :func:`pipeline.evaluation.metrics.roc_curves` with the ids mapped to names.
    title : str, keyword-only, optional
        The data set and classes, above the figure's own title.

    Returns
    -------
    matplotlib.figure.Figure
        On the Agg canvas; suptitle names the figure (and ``title``).
    """
    if not curves_by_method:
        raise ValueError("curves_by_method is empty")
    fig, axes = _figure(len(curves_by_method))
    for ax, (method, curves) in zip(axes, curves_by_method.items(), strict=False):
        ax.plot([0, 1], [0, 1], color="0.6", linestyle="--", linewidth=1, label="chance")
        for name, curve in curves.items():
            ax.plot(curve.fpr, curve.tpr, linewidth=1.5, label=f"{name} (AUC {curve.auc:.2f})")
        if not curves:
            ax.text(0.5, 0.5, "no curve", ha="center", va="center", transform=ax.transAxes)
        ax.set(
            xlim=(0, 1),
            ylim=(0, 1.02),
            xlabel="False positive rate",
            ylabel="True positive rate",
            title=str(method),
            aspect="equal",
        )
        ax.legend(loc="lower right", fontsize="small")
    _suptitle(fig, "ROC curves per class (one vs rest, over confidence thresholds)", title)
    return fig


def plot_roc(
    curves_by_method: Mapping[str, Mapping[str, RocCurve]], path: str | Path, *, title: str | None = None
) -> Path:
    """Write :func:`roc_figure` as a PNG at ``path``; returns ``path``."""
    return _save(roc_figure(curves_by_method, title=title), path)


def _check_confusions(
    confusions: Mapping[str, np.ndarray], names_of: Mapping[str, list[str]], abstained: Mapping[str, np.ndarray]
) -> None:
    """Refuse (ValueError) a matrix or abstention vector whose shape disagrees with its method's class names."""
    for method, cm in confusions.items():
        n = len(names_of[method])
        if np.shape(cm) != (n, n):
            raise ValueError(f"confusions[{method!r}] has shape {np.shape(cm)}, expected ({n}, {n})")
    for method, ab in abstained.items():
        n = len(names_of.get(method, ()))
        if method in names_of and np.shape(ab) != (n,):
            raise ValueError(f"abstained[{method!r}] has shape {np.shape(ab)}, expected ({n},)")


def _confusion_panel(ax: object, counts: np.ndarray, rows: list[str], columns: list[str], method: str) -> object:
    """One method's row-normalised heat map annotated with counts and percentages; returns the image."""
    totals = counts.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.where(totals > 0, counts / np.maximum(totals, 1), np.nan)
    image = ax.imshow(norm, vmin=0.0, vmax=1.0, cmap="Blues")
    for i in range(len(rows)):
        for j in range(len(columns)):
            frac = norm[i, j]
            color = "white" if np.isfinite(frac) and frac > 0.6 else "black"
            text = f"{int(counts[i, j])}\n{_pct(frac)}%" if np.isfinite(frac) else "0"
            ax.text(j, i, text, ha="center", va="center", fontsize="small", color=color)
    ax.set(
        xticks=range(len(columns)),
        yticks=range(len(rows)),
        xticklabels=columns,
        yticklabels=rows,
        xlabel="Predicted",
        ylabel="Truth",
        title=str(method),
    )
    return image


def confusion_figure(
    confusions: Mapping[str, np.ndarray],
    class_names: Sequence[str] | Mapping[str, Sequence[str]],
    *,
    abstained: Mapping[str, np.ndarray] | None = None,
    title: str | None = None,
) -> Figure:
    """Row-normalised confusion matrices (rows = truth) as heat maps annotated with the counts.

    Parameters
    ----------
    confusions : mapping of method name to ndarray, shape (n_classes, n_classes), integer
        Counts, rows = truth, columns = prediction.
    class_names : sequence of str, or mapping of method name to sequence of str
        ``n_classes`` names, shared or per method (low-level classifiers have their own class spaces).
    abstained : mapping of method name to ndarray, shape (n_classes,), keyword-only, optional
        Per truth class, patches the method left unlabelled (:attr:`MethodSummary.abstained`); when given
        for a method, its matrix gets a "none" column and rows are normalised over it too, so the diagonal
        equals the recall.
    title : str, keyword-only, optional
        The data set and classes, above the figure's own title.

    Returns
    -------
    matplotlib.figure.Figure
        On the Agg canvas; suptitle names the figure (and ``title``).
    """
    if not confusions:
        raise ValueError("confusions is empty")
    names_of = {m: list(_names_for(class_names, m)) for m in confusions}
    abstained = abstained or {}
    _check_confusions(confusions, names_of, abstained)
    fig, axes = _figure(len(confusions), panel=3.4)
    image = None
    for ax, (method, cm) in zip(axes, confusions.items(), strict=False):
        counts = np.asarray(cm, dtype=np.float64)
        columns = list(names_of[method])
        if method in abstained:
            counts = np.column_stack([counts, np.asarray(abstained[method], dtype=np.float64)])
            columns.append("none")
        image = _confusion_panel(ax, counts, names_of[method], columns, method)
    if image is not None:
        fig.colorbar(image, ax=list(axes[: len(confusions)]), shrink=0.8, label="fraction of truth row")
    _suptitle(fig, "Confusion matrices (rows = truth, row-normalised; counts and %)", title)
    return fig


def plot_confusion(
    confusions: Mapping[str, np.ndarray],
    class_names: Sequence[str] | Mapping[str, Sequence[str]],
    path: str | Path,
    *,
    abstained: Mapping[str, np.ndarray] | None = None,
    title: str | None = None,
) -> Path:
    """Write :func:`confusion_figure` as a PNG at ``path``; returns ``path``."""
    return _save(confusion_figure(confusions, class_names, abstained=abstained, title=title), path)


def _chance_lines(ax: object, ks: Sequence[int]) -> None:
    """Chance (1/k, in %) for the bars at x = 0, 1, ...: one line across the axis when every method has the same k,
    else a segment over each bar, labelled once per k."""
    if len(set(ks)) == 1:
        ax.axhline(100.0 / ks[0], color="0.25", linestyle="--", linewidth=1.2, label=f"chance (1/{ks[0]})")
        return
    labelled: set[int] = set()
    for i, k in enumerate(ks):
        label = f"_chance (1/{k})" if k in labelled else f"chance (1/{k})"  # "_": not in the legend again
        labelled.add(k)
        ax.hlines(100.0 / k, i - 0.45, i + 0.45, color="0.25", linestyle="--", linewidth=1.2, label=label)


def accuracy_figure(
    summaries: Mapping[str, MethodSummary],
    *,
    thesis: Mapping[str, float] | None = None,
    title: str | None = None,
    class_names: Sequence[str] | Mapping[str, Sequence[str]] | None = None,
) -> Figure:
    """Accuracy per method, one metric per panel (:data:`ACCURACY_METRICS`), each with its chance line (1/k).

    Parameters
    ----------
    summaries : mapping of method name to MethodSummary
        Bars, in the mapping's order; a method's ``k`` is its number of classes (``len(per_class_recall)``).
    thesis : mapping of method name to float, keyword-only, optional
        The thesis's mean accuracy per method in percent (Table 4-2), drawn as red diamonds on the mean-accuracy
        panel (the metric it reports).
    title : str, keyword-only, optional
        The data set (e.g. ``"MarsScapes"`` or the recording's name), first line of the suptitle.
    class_names : sequence of str, or mapping of method name to sequence of str, keyword-only, optional
        The class setting, named in the suptitle by :func:`class_setting`.

    Returns
    -------
    matplotlib.figure.Figure
        Four axes (2 x 2) on the Agg canvas, in percent from 0 to 100.
    """
    if not summaries:
        raise ValueError("summaries is empty")
    methods = list(summaries)
    x = np.arange(len(methods))
    ks = [len(summaries[m].per_class_recall) for m in methods]
    tilt = len(methods) > 4
    fig, axes = _figure(len(ACCURACY_METRICS), panel=3.2, max_cols=2, width=max(3.6, 0.55 * len(methods) + 1.4))
    for ax, (metric, std, name) in zip(axes, ACCURACY_METRICS, strict=True):
        values = np.array([100 * getattr(summaries[m], metric) for m in methods])
        errors = None if std is None else np.nan_to_num([100 * getattr(summaries[m], std) for m in methods])
        ax.bar(x, np.nan_to_num(values), yerr=errors, capsize=3 if errors is not None else 0, color="tab:blue",
               alpha=0.8)
        _chance_lines(ax, ks)
        if thesis and metric == "mean_accuracy":
            tx = [i for i, m in enumerate(methods) if m in thesis]
            ax.plot(tx, [thesis[methods[i]] for i in tx], "D", color="tab:red", label="thesis (Table 4-2)")
        ax.set(xticks=x, ylim=(0, 100), ylabel="%", title=name)
        ax.set_xticklabels(methods, rotation=45 if tilt else 0, ha="right" if tilt else "center")
        ax.grid(axis="y", alpha=0.3)
    legend: dict[str, object] = {}
    for ax in axes:
        handles, labels = ax.get_legend_handles_labels()
        for handle, label in zip(handles, labels, strict=True):
            legend.setdefault(label, handle)
    fig.legend(legend.values(), legend.keys(), loc="outside lower center", ncols=len(legend), fontsize="small",
               frameon=False)
    setting = class_setting(class_names, methods) if class_names is not None else ""
    setting = textwrap.fill(setting, width=int(13 * fig.get_figwidth()), break_on_hyphens=False)
    head = "\n".join(part for part in (title, setting) if part)
    _suptitle(fig, "Accuracy per method, one metric per panel; dashed: chance = 1/k for k classes", head or None)
    return fig


def plot_accuracy_bars(
    summaries: Mapping[str, MethodSummary],
    path: str | Path,
    *,
    thesis: Mapping[str, float] | None = None,
    title: str | None = None,
    class_names: Sequence[str] | Mapping[str, Sequence[str]] | None = None,
) -> Path:
    """Write :func:`accuracy_figure` as a PNG at ``path``; returns ``path``."""
    return _save(accuracy_figure(summaries, thesis=thesis, title=title, class_names=class_names), path)


RECALL_PNG = "recall.png"
RECALL_TARGET = 0.6
"""The per-class recall every class must reach (issue 17), drawn on :func:`recall_figure`."""


def recall_figure(
    summaries: Mapping[str, MethodSummary],
    class_names: Sequence[str] | Mapping[str, Sequence[str]],
    *,
    title: str | None = None,
    target: float | None = RECALL_TARGET,
) -> Figure:
    """Pooled recall per class, grouped bars per method, with the per-class target as a dashed line.

    Parameters
    ----------
    summaries : mapping of method name to MethodSummary
        Groups of bars, in the mapping's order.
    class_names : sequence of str, or mapping of method name to sequence of str
        Each method's classes (bars within a group); a class name keeps its colour across methods.
    title : str, keyword-only, optional
        The data set and classes, above the figure's own title.
    target : float or None, keyword-only
        Fraction drawn as the target line (None: none).

    Returns
    -------
    matplotlib.figure.Figure
        One axis on the Agg canvas, y in percent (0 to 100).
    """
    if not summaries:
        raise ValueError("summaries is empty")
    methods = list(summaries)
    names_of = {m: list(_names_for(class_names, m)) for m in methods}
    all_names = list(dict.fromkeys(n for m in methods for n in names_of[m]))
    width = 0.8 / max(len(v) for v in names_of.values())
    fig, axes = _figure(1, panel=3.8, max_cols=1, width=max(5.0, 0.6 * len(methods) + 2.0))
    ax = axes[0]
    colors = {n: f"C{k}" for k, n in enumerate(all_names)}
    labelled: set[str] = set()
    for i, m in enumerate(methods):
        recall = summaries[m].per_class_recall
        offset = -0.4 + width / 2
        for j, name in enumerate(names_of[m]):
            label = name if name not in labelled else f"_{name}"
            labelled.add(name)
            ax.bar(i + offset + j * width, 100 * np.nan_to_num(recall[j]), width, color=colors[name], label=label)
    if target is not None:
        ax.axhline(100 * target, color="0.25", linestyle="--", linewidth=1.2, label=f"target {_pct(target)} %")
    tilt = len(methods) > 4
    ax.set(xticks=np.arange(len(methods)), ylim=(0, 100), xlabel="Method", ylabel="Recall (%)",
           title="Recall per class, all test patches pooled")
    ax.set_xticklabels(methods, rotation=45 if tilt else 0, ha="right" if tilt else "center")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(loc="lower right", fontsize="small", ncols=2)
    _suptitle(fig, "Per-class recall per method", title)
    return fig


def plot_recall(
    summaries: Mapping[str, MethodSummary],
    class_names: Sequence[str] | Mapping[str, Sequence[str]],
    path: str | Path,
    *,
    title: str | None = None,
) -> Path:
    """Write :func:`recall_figure` as a PNG at ``path``; returns ``path``."""
    return _save(recall_figure(summaries, class_names, title=title), path)


def write_report(
    folder: str | Path,
    *,
    title: str,
    summaries: Mapping[str, MethodSummary],
    per_image: Mapping[str, Mapping[str, ImageScore | None]],
    curves: Mapping[str, Mapping[str, RocCurve]] | None,
    confusions: Mapping[str, np.ndarray] | None,
    class_names: Sequence[str] | Mapping[str, Sequence[str]],
    thesis: Mapping[str, float] | None,
    extra_markdown: str = "",
) -> Path:
    """Write ``report.md`` and its PNGs (``accuracy.png``, ``recall.png``, ``confusion.png``, ``roc.png``) into
    ``folder``.

    Parameters
    ----------
    folder : str or Path
        Output folder, created if missing.
    title : str
        Report title (level-1 heading).
    summaries : mapping of method name to MethodSummary
        One per method.
    per_image : mapping of method name to mapping of image id to ImageScore or None
        Per-image scores, for the per-image tables.
    curves : mapping of method name to mapping of class name to RocCurve, or None
        ROC curves; ``None`` or empty leaves the ROC plot out.
    confusions : mapping of method name to ndarray, or None
        Confusion matrices; ``None`` uses each summary's pooled confusion and abstentions ("none" column).
    class_names : sequence of str, or mapping of method name to sequence of str
        Class names for the confusion axes and the recall table, shared or per method.
    thesis : mapping of method name to float, or None
        Thesis figures in percent, for the summary table and the bar plot.
    extra_markdown : str
        Appended at the end (e.g. the run's configuration).

    Returns
    -------
    Path
        The path of ``report.md``.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    abstained = None
    if confusions is None:
        confusions = {m: s.confusion for m, s in summaries.items()}
        abstained = {m: s.abstained for m, s in summaries.items() if np.any(s.abstained)}
    parts = [f"# {title}\n", markdown_table(summaries, thesis=thesis, title="Summary")]
    parts.append("## Per-class recall (pooled, %)\n\n" + _recall_table(summaries, class_names) + "\n")
    parts.append("## Per-class IoU (pooled pixel confusion, %)\n\n"
                 + _recall_table(summaries, class_names, attribute="per_class_iou") + "\n")
    if per_image:
        parts.append("## Balanced accuracy per image (%)\n\n" + per_image_table(per_image) + "\n")
        parts.append("## Accuracy per image (%)\n\n" + per_image_table(per_image, metric="accuracy") + "\n")
        parts.append("## Pixel accuracy per image (%)\n\n" + per_image_table(per_image, metric="pixel_accuracy")
                     + "\n")
        parts.append("## mIoU per image (%, over the classes in its truth or prediction)\n\n"
                     + per_image_table(per_image, metric="mean_iou") + "\n")
    plot_accuracy_bars(summaries, folder / ACCURACY_PNG, thesis=thesis, title=title, class_names=class_names)
    parts.append(f"## Plots\n\n![Accuracy per method, one metric per panel, chance = 1/k]({ACCURACY_PNG})\n")
    plot_recall(summaries, class_names, folder / RECALL_PNG, title=title)
    parts.append(f"![Per-class recall per method, target 60 %]({RECALL_PNG})\n")
    if confusions:
        plot_confusion(confusions, class_names, folder / CONFUSION_PNG, abstained=abstained, title=title)
        parts.append(f"![Confusion matrices, row-normalised]({CONFUSION_PNG})\n")
    if curves:
        plot_roc(curves, folder / ROC_PNG, title=title)
        parts.append(f"![ROC curves per class]({ROC_PNG})\n")
    if extra_markdown:
        parts.append(extra_markdown.rstrip() + "\n")
    path = folder / REPORT_MD
    path.write_text("\n".join(parts), encoding="utf-8")
    log.info("wrote %s", path)
    return path


def _names_for(class_names: Sequence[str] | Mapping[str, Sequence[str]], method: str) -> Sequence[str]:
    """The class names of ``method``: from a per-method mapping, or the shared sequence."""
    if isinstance(class_names, Mapping):
        if method not in class_names:
            raise ValueError(f"class_names has no entry for method {method!r}")
        return class_names[method]
    return class_names


def _recall_table(
    summaries: Mapping[str, MethodSummary],
    class_names: Sequence[str] | Mapping[str, Sequence[str]],
    *,
    attribute: str = "per_class_recall",
) -> str:
    """Pooled recall (or ``attribute``: ``per_class_iou``) per class, one column per class name of any method
    (blank where not in its space)."""
    columns: list[str] = []
    per_method = {}
    for method, s in summaries.items():
        names = list(_names_for(class_names, method))
        if len(s.per_class_recall) != len(names):
            raise ValueError(f"summaries[{method!r}] has {len(s.per_class_recall)} classes, class_names {len(names)}")
        values = getattr(s, attribute)
        values = np.full(len(names), np.nan) if values is None else values
        per_method[method] = dict(zip(names, values, strict=True))
        columns += [n for n in names if n not in columns]
    rows = [[str(m), *(_pct(r[c]) if c in r else "" for c in columns)] for m, r in per_method.items()]
    return _table(["Method", *columns], rows, align=[":---"] + ["---:"] * len(columns))


CURVE_JSON = "learning_curve.json"
CURVE_PNG = "learning_curve.png"
CURVE_MD = "learning_curve.md"
CURVE_METRICS: tuple[tuple[str, str, str], ...] = (
    ("mean_balanced_accuracy", "std_over_draws", "Mean balanced accuracy over test tiles"),
    ("pooled_balanced_accuracy", "pooled_std_over_draws", "Pooled balanced accuracy (all test patches)"),
)
"""The panels of ``learning_curve.png``: summary key, its spread over draws, panel title."""


def curve_markdown(summary: Mapping[str, Sequence[Mapping]], *, chance: float, title: str) -> str:
    """The learning curve as a table: one row per method and metric, one column per training-set size.

    Parameters
    ----------
    summary : mapping of method name to sequence of mapping
        :func:`pipeline.evaluation.learning_curve.curve_summary`.
    chance : float
        1/k, noted under the table.
    title : str
        Heading (level 2).

    Returns
    -------
    str
        Markdown; cells are mean ± std over the draws, in percent.
    """
    sizes = sorted({int(r["n_train"]) for rows in summary.values() for r in rows})
    header = ["Method", "Metric", *(f"n = {n}" for n in sizes)]
    rows = []
    for method, points in summary.items():
        by_n = {int(r["n_train"]): r for r in points}
        for key, std, name in CURVE_METRICS:
            cells = [_pct_pm(by_n[n][key], by_n[n][std]) if n in by_n else DASH for n in sizes]
            rows.append([str(method), name.split(" (")[0], *cells])
    table = _table(header, rows, align=[":---", ":---"] + ["---:"] * len(sizes))
    draws = {int(r["n_train"]): int(r["draws"]) for rows_ in summary.values() for r in rows_}
    per_size = ", ".join(f"{d} of n = {n}" for n, d in sorted(draws.items()))
    note = (f"n = training images; mean ± population std over random draws of them (draws: {per_size}); "
            f"chance {_pct(chance)} %.")  # fmt: skip
    return f"## Learning curve: {title}\n\n{table}\n\n{note}\n"


def write_curve_report(folder: str | Path, markdown: str, *, title: str) -> Path:
    """Write ``learning_curve.md`` into ``folder``: a level-1 title, the curve table (:func:`curve_markdown`) and the
    PNG beside it (:data:`CURVE_PNG`, written by :func:`plot_learning_curve`); returns its path."""
    path = Path(folder) / CURVE_MD
    path.parent.mkdir(parents=True, exist_ok=True)
    image = f"![Learning curve: test accuracy against training panoramas]({CURVE_PNG})"
    text = f"# {title}\n\n{markdown.rstrip()}\n\n{image}\n"
    path.write_text(text, encoding="utf-8")
    log.info("wrote %s", path)
    return path


def learning_curve_figure(
    summary: Mapping[str, Sequence[Mapping]], *, chance: float, title: str | None = None, n_all: int | None = None
) -> Figure:
    """Test accuracy against the number of training images, one panel per :data:`CURVE_METRICS`.

    Parameters
    ----------
    summary : mapping of method name to sequence of mapping
        :func:`pipeline.evaluation.learning_curve.curve_summary`; error bars are the std over draws.
    chance : float
        1/k, drawn as a dashed line.
    title : str, keyword-only, optional
        The data set, classes and split, above the figure's own title.
    n_all : int, keyword-only, optional
        The size of the whole training side, named on its tick.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes on the Agg canvas, x logarithmic (base 2), y in percent (0 to 102, so 100 % markers show).
    """
    if not summary:
        raise ValueError("summary is empty")
    fig, axes = _figure(len(CURVE_METRICS), panel=4.2, max_cols=2, width=5.2)
    sizes = sorted({int(r["n_train"]) for rows in summary.values() for r in rows})
    for ax, (key, std, name) in zip(axes, CURVE_METRICS, strict=True):
        for method, rows in summary.items():
            x = [int(r["n_train"]) for r in rows]
            y = [100 * float(r[key]) for r in rows]
            ax.errorbar(x, y, yerr=[100 * float(r[std]) for r in rows], marker="o", capsize=3, label=str(method))
        ax.axhline(100 * chance, color="0.25", linestyle="--", linewidth=1.2, label=f"chance ({_pct(chance)} %)")
        ax.set_xscale("log", base=2)
        ax.set_xticks(sizes, [f"{n}\n(all)" if n == n_all else str(n) for n in sizes])
        ax.minorticks_off()
        ax.set(ylim=(0, 102), xlabel="Training panoramas", ylabel="Balanced accuracy (%)", title=name)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="lower right", fontsize="small")
    _suptitle(fig, "Learning curve: test accuracy against training panoramas (mean ± std over draws)", title)
    return fig


def plot_learning_curve(
    summary: Mapping[str, Sequence[Mapping]],
    path: str | Path,
    *,
    chance: float,
    title: str | None = None,
    n_all: int | None = None,
) -> Path:
    """Write :func:`learning_curve_figure` as a PNG at ``path``; returns ``path``."""
    return _save(learning_curve_figure(summary, chance=chance, title=title, n_all=n_all), path)
