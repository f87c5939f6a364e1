"""``terrain eval``'s block-feature part (issue 8): CV model selection on the training images, test predictions,
per-group (panorama / site) spread, and the Markdown and JSON that go beside the thesis's methods.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from pipeline.evaluation.block_experiment import BlockExperiment, BlockMethod, CVScore, cross_validate
from pipeline.evaluation.experiment import ExperimentConfig, LabelledFrame, MethodPredictions, Protocol
from pipeline.evaluation.metrics import MethodSummary, json_float, score_image
from pipeline.features.blocks import BlockFeatureConfig
from services.commands.eval.block_methods import cv_groups, select_methods
from services.io.block_cache import cached_features
from services.io.datasets import ai4mars_site

log = logging.getLogger(__name__)

CV_CRITERION = "pooled balanced accuracy over the held-out training groups (leave-one-group-out)"


@dataclass
class BlockRun:
    """The block methods' test predictions, CV scores on the training groups and the selected method."""

    dataset: str
    methods: list[BlockMethod]
    predictions: dict[str, MethodPredictions]
    cv: dict[str, CVScore] = field(default_factory=dict)
    cv_groups: dict[str, str] = field(default_factory=dict)
    selected: str | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    method_seconds: dict[str, dict[str, float]] = field(default_factory=dict)
    """Per method: ``fit`` (on the whole training side) and ``predict_per_image`` (mean over the test images), s."""

    def group_of(self, unit_id: str) -> str:
        """The test group (panorama for MarsScapes, site for AI4Mars) of a scoring unit."""
        frame = unit_id.split("/")[0]
        return ai4mars_site(frame) if self.dataset == "ai4mars" else frame

    def group_scores(self, mp: MethodPredictions) -> dict[str, float]:
        """Balanced accuracy of each test group, its patches pooled."""
        n = len(mp.classes)
        truth: dict[str, list[np.ndarray]] = {}
        pred: dict[str, list[np.ndarray]] = {}
        for unit in mp.truth:
            g = self.group_of(unit)
            truth.setdefault(g, []).append(mp.truth[unit])
            pred.setdefault(g, []).append(mp.predicted[unit])
        out = {}
        for g in truth:
            score = score_image(np.concatenate(truth[g]), np.concatenate(pred[g]), n_classes=n)
            out[g] = score.balanced_accuracy if score is not None else math.nan
        return out

    def add_group_scores(self, methods_json: dict[str, dict], predictions: Mapping[str, MethodPredictions]) -> None:
        """Add ``per_group`` balanced accuracies and their mean/std over groups to every method's JSON."""
        for name, record in methods_json.items():
            scores = self.group_scores(predictions[name])
            finite = np.array([v for v in scores.values() if math.isfinite(v)])
            record["per_group"] = {g: json_float(v) for g, v in scores.items()}
            record["mean_balanced_over_groups"] = json_float(finite.mean() if finite.size else math.nan)
            record["std_balanced_over_groups"] = json_float(finite.std() if finite.size else math.nan)

    def json(self) -> dict:
        """The ``block`` section of ``terrain eval --json``: configurations, CV scores, selection, timings."""
        return {
            "methods": {m.name: _method_config(m) for m in self.methods},
            "cv_criterion": CV_CRITERION,
            "cv_groups": self.cv_groups,
            "cv": {
                n: {
                    "pooled_balanced_accuracy": json_float(s.pooled_balanced_accuracy),
                    "mean_balanced_accuracy": json_float(s.mean_balanced_accuracy),
                    "per_group": {g: json_float(v) for g, v in s.per_group.items()},
                }
                for n, s in self.cv.items()
            },
            "selected": self.selected,
            "seconds": self.seconds,
            "method_seconds": self.method_seconds,
        }

    def markdown(self, summaries: Mapping[str, MethodSummary], predictions: Mapping[str, MethodPredictions]) -> str:
        """CV table (training groups only), the selected method and per-test-group balanced accuracy."""
        parts = []
        if self.cv:
            parts.append("## Model selection: leave-one-group-out CV over the training images (%)\n")
            parts.append(f"Criterion: {CV_CRITERION}. Test images are never used.\n")
            groups = list(dict.fromkeys(g for s in self.cv.values() for g in s.per_group))
            rows = ["| Method | CV pooled balanced | CV mean balanced | " + " | ".join(groups) + " |"]
            rows.append("|:---|---:|---:|" + "---:|" * len(groups))
            for n, s in self.cv.items():
                mark = " (selected)" if n == self.selected else ""
                cells = [_pct(s.per_group.get(g, math.nan)) for g in groups]
                rows.append(
                    f"| {n}{mark} | {_pct(s.pooled_balanced_accuracy)} | {_pct(s.mean_balanced_accuracy)} | "
                    + " | ".join(cells)
                    + " |"
                )
            parts.append("\n".join(rows) + "\n")
        kind = "site" if self.dataset == "ai4mars" else "panorama"
        per = {m: self.group_scores(predictions[m]) for m in summaries}
        groups = list(dict.fromkeys(g for s in per.values() for g in s))
        if len(groups) <= 12:
            parts.append(f"## Balanced accuracy per test {kind} (%, patches pooled per {kind})\n")
            rows = [f"| Method | mean ± std over {kind}s | " + " | ".join(groups) + " |"]
            rows.append("|:---|---:|" + "---:|" * len(groups))
            for m, sc in per.items():
                vals = np.array([v for v in sc.values() if math.isfinite(v)])
                spread = f"{_pct(vals.mean())} ± {_pct(vals.std())}" if vals.size else "–"
                rows.append(f"| {m} | {spread} | " + " | ".join(_pct(sc.get(g, math.nan)) for g in groups) + " |")
            parts.append("\n".join(rows) + "\n")
        if self.method_seconds:
            parts.append("## Cost of the block methods (wall time, s)\n")
            rows = ["| Method | fit on the training side | predict per test image |", "|:---|---:|---:|"]
            rows += [f"| {n} | {t['fit']:.1f} | {t['predict_per_image']:.2f} |" for n, t in self.method_seconds.items()]
            parts.append("\n".join(rows) + "\n")
        if self.selected is not None:
            s = summaries[self.selected]
            parts.append(
                f"Selected by CV: **{self.selected}**: test mean balanced accuracy "
                f"{_pct(s.mean_balanced_accuracy)} ± {_pct(s.std_balanced_accuracy)}, "
                f"pooled balanced {_pct(s.pooled_balanced_accuracy)}, pixel accuracy {_pct(s.pixel_accuracy)}, "
                f"mIoU {_pct(s.mean_iou)}, mean accuracy {_pct(s.mean_accuracy)} "
                f"(majority {_pct(summaries['majority'].mean_accuracy) if 'majority' in summaries else '–'}).\n"
            )
        return "\n".join(parts)


def run_block_methods(
    args: argparse.Namespace,
    protocol: Protocol,
    config: ExperimentConfig,
    train: Sequence[LabelledFrame],
    test: Sequence,
    reference: Mapping[str, MethodPredictions],
) -> BlockRun:
    """CV-select, fit and predict the block methods of ``args.block_methods`` on the same split and patches."""
    methods = select_methods(args.block_methods)
    features_of = cached_features(BlockFeatureConfig(block=config.patch_px))
    groups = cv_groups(args.dataset, [f.id for f in train])
    exp = BlockExperiment(protocol, methods, features_of, config, groups)
    t0 = time.perf_counter()
    prepared = exp.prepare(train, augment=True)
    run = BlockRun(args.dataset, methods, {}, cv_groups={f.id: groups(f.id) for f in train})
    run.seconds["features_train"] = round(time.perf_counter() - t0, 2)
    if not args.no_cv:
        t1 = time.perf_counter()
        run.cv = cross_validate(protocol, methods, prepared, groups, config)
        run.selected = max(run.cv, key=lambda n: _finite(run.cv[n].pooled_balanced_accuracy))
        run.seconds["cv"] = round(time.perf_counter() - t1, 2)
        log.info("cv selected %s", run.selected)
    t2 = time.perf_counter()
    exp.fit(prepared)
    run.seconds["fit"] = round(time.perf_counter() - t2, 2)
    t3 = time.perf_counter()
    frames = [LabelledFrame(im.id, im.image, im.labels) for im in test]
    run.predictions = exp.predict(frames)
    run.seconds["predict"] = round(time.perf_counter() - t3, 2)
    n_test = len(frames)
    run.method_seconds = {
        n: {"fit": round(t["fit"], 2), "predict_per_image": round(t["predict"] / max(n_test, 1), 3)}
        for n, t in exp.seconds_.items()
    }
    _check_same_patches(run.predictions, reference)
    return run


def _check_same_patches(block: Mapping[str, MethodPredictions], reference: Mapping[str, MethodPredictions]) -> None:
    """The block methods must score exactly the thesis methods' units and patch truths (same split, patches)."""
    if "majority" not in reference:
        return
    ref = reference["majority"].truth
    for name, mp in block.items():
        if list(mp.truth) != list(ref) or any(not np.array_equal(mp.truth[u], ref[u]) for u in ref):
            raise RuntimeError(f"{name}: scoring units or patch truths differ from the thesis methods'")


def _method_config(m: BlockMethod) -> dict:
    d = asdict(m)
    d.pop("name")
    return d


def _finite(v: float) -> float:
    return v if math.isfinite(v) else -1.0


def _pct(v: float) -> str:
    return f"{100 * v:.1f}" if math.isfinite(v) else "–"
