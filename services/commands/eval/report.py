"""Evaluation reports: Table 4-2-style Markdown tables and PNG plots (ROC, confusion, accuracy bars).

Plots are drawn on the Agg backend, fixed in this module: every figure is a
:class:`matplotlib.figure.Figure` attached to a :class:`~matplotlib.backends.backend_agg.FigureCanvasAgg`,
so nothing here touches ``pyplot``'s global state or needs a display, and the caller's backend is left alone.
"""

from __future__ import annotations

import logging
import math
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


def markdown_table(
    summaries: Mapping[str, MethodSummary],
    *,
    thesis: Mapping[str, float] | None = None,
    title: str = "Classifier results",
) -> str:
    """A Table 4-2-style summary: one row per method (§4.2).

    Parameters
    ----------
    summaries : mapping of method name to MethodSummary
        Rows, in the mapping's order.
    thesis : mapping of method name to float, keyword-only, optional
        The thesis's figure per method **in percent** (e.g. ``{"bayes": 64.7}``); adds a "Thesis (%)"
        column, with a dash for methods it lacks.
    title : str, keyword-only
        Heading above the table (level 2).

    Returns
    -------
    str
        Markdown: heading, a blank line, the table. Columns: method, images, patches, mean accuracy % ± std,
        mean balanced accuracy % ± std, pooled accuracy %, pooled balanced accuracy %, [thesis %].
    """
    if not summaries:
        raise ValueError("summaries is empty")
    header = [
        "Method",
        "Images",
        "Patches",
        "Accuracy (%)",
        "Balanced acc. (%)",
        "Pooled acc. (%)",
        "Pooled balanced (%)",
    ]
    align = [":---"] + ["---:"] * 6
    if thesis is not None:
        header.append("Thesis (%)")
        align.append("---:")
    rows = []
    for method, s in summaries.items():
        row = [
            str(method),
            str(s.images),
            str(s.patches),
            _pct_pm(s.mean_accuracy, s.std),
            _pct_pm(s.mean_balanced_accuracy, s.std_balanced_accuracy),
            _pct(s.pooled_accuracy),
            _pct(s.pooled_balanced_accuracy),
        ]
        if thesis is not None:
            value = thesis.get(method)
            row.append(DASH if value is None else f"{float(value):.1f}")
        rows.append(row)
    std_kind = "population" if all(s.ddof == 0 for s in summaries.values()) else "sample"
    note = f"Mean ± {std_kind} standard deviation over images; pooled = over all patches of all images."
    return f"## {title}\n\n{_table(header, rows, align=align)}\n\n{note}\n"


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
    metric : {"balanced_accuracy", "accuracy"}, keyword-only
        Which score to show, in percent.

    Returns
    -------
    str
        The Markdown table (no heading).
    """
    if metric not in ("balanced_accuracy", "accuracy"):
        raise ValueError(f"metric must be 'balanced_accuracy' or 'accuracy', got {metric!r}")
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


def _figure(n_panels: int, *, panel: float = 3.6, max_cols: int = 3) -> tuple[Figure, np.ndarray]:
    cols = max(1, min(max_cols, n_panels))
    rows = math.ceil(n_panels / cols)
    fig = Figure(figsize=(panel * cols, panel * rows), dpi=100, layout="constrained")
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


def plot_roc(curves_by_method: Mapping[str, Mapping[str, RocCurve]], path: str | Path) -> Path:
    """ROC curves per class over confidence thresholds, one panel per method (Fig. 4.11).

    Parameters
    ----------
    curves_by_method : mapping of method name to mapping of class name to RocCurve
        From :func:`pipeline.evaluation.metrics.roc_curves` with the ids mapped to names.
    path : str or Path
        PNG file to write.

    Returns
    -------
    Path
        ``path``.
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
    return _save(fig, path)


def plot_confusion(
    confusions: Mapping[str, np.ndarray],
    class_names: Sequence[str] | Mapping[str, Sequence[str]],
    path: str | Path,
    *,
    abstained: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Row-normalised confusion matrices (rows = truth) as heat maps annotated with the counts.

    Parameters
    ----------
    confusions : mapping of method name to ndarray, shape (n_classes, n_classes), integer
        Counts, rows = truth, columns = prediction.
    class_names : sequence of str, or mapping of method name to sequence of str
        ``n_classes`` names, shared or per method (low-level classifiers have their own class spaces).
    path : str or Path
        PNG file to write.
    abstained : mapping of method name to ndarray, shape (n_classes,), keyword-only, optional
        Per truth class, patches the method left unlabelled (:attr:`MethodSummary.abstained`); when given
        for a method, its matrix gets a "none" column and rows are normalised over it too, so the diagonal
        equals the recall.

    Returns
    -------
    Path
        ``path``.
    """
    if not confusions:
        raise ValueError("confusions is empty")
    names_of = {m: list(_names_for(class_names, m)) for m in confusions}
    for method, cm in confusions.items():
        n = len(names_of[method])
        if np.shape(cm) != (n, n):
            raise ValueError(f"confusions[{method!r}] has shape {np.shape(cm)}, expected ({n}, {n})")
    abstained = abstained or {}
    for method, ab in abstained.items():
        n = len(names_of.get(method, ()))
        if method in names_of and np.shape(ab) != (n,):
            raise ValueError(f"abstained[{method!r}] has shape {np.shape(ab)}, expected ({n},)")
    fig, axes = _figure(len(confusions), panel=3.4)
    image = None
    for ax, (method, cm) in zip(axes, confusions.items(), strict=False):
        counts = np.asarray(cm, dtype=np.float64)
        rows = names_of[method]
        n = len(rows)
        columns = list(rows)
        if method in abstained:
            counts = np.column_stack([counts, np.asarray(abstained[method], dtype=np.float64)])
            columns.append("none")
        totals = counts.sum(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            norm = np.where(totals > 0, counts / np.maximum(totals, 1), np.nan)
        image = ax.imshow(norm, vmin=0.0, vmax=1.0, cmap="Blues")
        for i in range(n):
            for j in range(len(columns)):
                frac = norm[i, j]
                color = "white" if np.isfinite(frac) and frac > 0.6 else "black"
                ax.text(
                    j,
                    i,
                    f"{int(counts[i, j])}\n{_pct(frac)}%" if np.isfinite(frac) else "0",
                    ha="center",
                    va="center",
                    fontsize="small",
                    color=color,
                )
        ax.set(
            xticks=range(len(columns)),
            yticks=range(n),
            xticklabels=columns,
            yticklabels=rows,
            xlabel="Predicted",
            ylabel="Truth",
            title=str(method),
        )
    if image is not None:
        fig.colorbar(image, ax=list(axes[: len(confusions)]), shrink=0.8, label="fraction of truth row")
    return _save(fig, path)


def plot_accuracy_bars(
    summaries: Mapping[str, MethodSummary],
    path: str | Path,
    *,
    thesis: Mapping[str, float] | None = None,
) -> Path:
    """Mean balanced accuracy per method with ± std error bars; thesis figures (percent) as markers.

    Parameters
    ----------
    summaries : mapping of method name to MethodSummary
        Bars, in the mapping's order.
    path : str or Path
        PNG file to write.
    thesis : mapping of method name to float, keyword-only, optional
        The thesis's accuracy per method in percent (Table 4-2), drawn as red diamonds.

    Returns
    -------
    Path
        ``path``.
    """
    if not summaries:
        raise ValueError("summaries is empty")
    methods = list(summaries)
    x = np.arange(len(methods))
    means = np.array([100 * summaries[m].mean_balanced_accuracy for m in methods])
    stds = np.array([100 * summaries[m].std_balanced_accuracy for m in methods])
    fig = Figure(figsize=(max(4.0, 1.1 * len(methods) + 1.5), 3.8), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ax.bar(
        x,
        np.nan_to_num(means),
        yerr=np.nan_to_num(stds),
        capsize=4,
        color="tab:blue",
        alpha=0.8,
        label="mean balanced accuracy ± std",
    )
    if thesis:
        tx = [i for i, m in enumerate(methods) if m in thesis]
        ax.plot(tx, [thesis[methods[i]] for i in tx], "D", color="tab:red", label="thesis (accuracy)")
    ax.set(xticks=x, xticklabels=methods, ylim=(0, 100), ylabel="Accuracy (%)", xlabel="Method")
    ax.legend(loc="upper left", fontsize="small")
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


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
    """Write ``report.md`` and its PNGs (``accuracy.png``, ``confusion.png``, ``roc.png``) into ``folder``.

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
    if per_image:
        parts.append("## Balanced accuracy per image (%)\n\n" + per_image_table(per_image) + "\n")
        parts.append("## Accuracy per image (%)\n\n" + per_image_table(per_image, metric="accuracy") + "\n")
    plot_accuracy_bars(summaries, folder / ACCURACY_PNG, thesis=thesis)
    parts.append(f"## Plots\n\n![Mean balanced accuracy per method]({ACCURACY_PNG})\n")
    if confusions:
        plot_confusion(confusions, class_names, folder / CONFUSION_PNG, abstained=abstained)
        parts.append(f"![Confusion matrices, row-normalised]({CONFUSION_PNG})\n")
    if curves:
        plot_roc(curves, folder / ROC_PNG)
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
    summaries: Mapping[str, MethodSummary], class_names: Sequence[str] | Mapping[str, Sequence[str]]
) -> str:
    """Pooled recall per class, one column per class name of any method (blank where not in its space)."""
    columns: list[str] = []
    per_method = {}
    for method, s in summaries.items():
        names = list(_names_for(class_names, method))
        if len(s.per_class_recall) != len(names):
            raise ValueError(f"summaries[{method!r}] has {len(s.per_class_recall)} classes, class_names {len(names)}")
        per_method[method] = dict(zip(names, s.per_class_recall, strict=True))
        columns += [n for n in names if n not in columns]
    rows = [[str(m), *(_pct(r[c]) if c in r else "" for c in columns)] for m, r in per_method.items()]
    return _table(["Method", *columns], rows, align=[":---"] + ["---:"] * len(columns))
