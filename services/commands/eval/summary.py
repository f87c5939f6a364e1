"""Score a results recording against its ground truth: per-modality and fusion accuracy, successive-frame methods
(Table 4-3's form), frame rate, latency and drops — what ``terrain demo`` prints after a streaming run."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.classes import FUSION_METHODS, UNKNOWN
from pipeline.classify.terrain_models import ClassSetup
from pipeline.evaluation.experiment import MethodPredictions, score_predictions
from pipeline.evaluation.metrics import frame_accuracy, successive_frame_statistics
from pipeline.features.patches import majority_patch_truth, patch_label_counts
from pipeline.mapping.terrain_map import METHODS as MAP_METHODS
from schemas import topics as T
from services.commands.eval.eval_recording import modality_truth
from services.commands.eval.report import markdown_table
from services.io.messages import abstention_reason
from services.io.results import CLASS_TOPICS, labels_in_patch_pixels, read_results

log = logging.getLogger(__name__)


@dataclass
class RunSummary:
    """Scores of one streaming run."""

    frames: int
    scored_frames: int
    summaries: dict
    successive: list
    diagnostics: dict[str, dict[str, str]]
    refused: dict[int, str] = field(default_factory=dict)
    """Frame sequence -> ``"stage: reason"`` of the frames a stage refused (never mapped)."""
    abstained: dict[str, dict[str, int]] = field(default_factory=dict)
    """Method -> {reason: frames} it abstained from (not scored)."""

    def markdown(self, *, stream: str) -> str:
        """The summary tables (the accuracy table only when frames were scored against labels)."""
        if self.summaries:
            parts = [markdown_table(self.summaries, thesis=None, title=f"Accuracy on {self.scored_frames} test frames")]
            if T.LEARNED in self.summaries:
                parts.append(f"{T.LEARNED}: the near-to-far head, taught by the wheels alone (no hand label), on the "
                             "frames after its first version, each classified by the version it made.\n")
        else:
            parts = ["No frame scored: the recording has no ground-truth labels (stereo/left/labels) for them."]
        for method, reasons in self.abstained.items():
            parts.append(f"{method} abstained from " + ", ".join(f"{n} frames ({r})" for r, n in reasons.items())
                         + ": not scored, fused without it")
        rows = ["| Successive-frame method | Mean accuracy (%) | Std (%) | Frames |", "|:---|---:|---:|---:|"]
        rows += [f"| {r.method} | {100 * r.mean:.1f} | {100 * r.std:.1f} | {r.frames} |" for r in self.successive]
        parts.append(f"\nSuccessive-frame fusion of the {stream} stream (Table 4-3's form)\n\n" + "\n".join(rows))
        return "\n".join(parts)


def _map_lookup(layers: dict[str, np.ndarray], lo: np.ndarray, cells: np.ndarray, method: str) -> np.ndarray:
    arr = layers[method]
    rel = cells - lo
    inside = ((rel >= 0) & (rel < np.asarray(arr.shape))).all(axis=1)
    out = np.full(len(cells), UNKNOWN, dtype=np.uint8)
    vals = arr[rel[inside, 0], rel[inside, 1]]
    out[inside] = np.where(np.isfinite(vals), vals, UNKNOWN).astype(np.uint8)
    return out


def summarize_run(
    path: Path,
    setup: ClassSetup,
    *,
    stream: str = "bayes",
    first_sequence: int = 0,
    namespace: str = T.DEFAULT_NAMESPACE,
) -> RunSummary:
    """Read a results MCAP (as ``record`` writes it) and score every method on frames from ``first_sequence``."""
    topics = (T.LEFT_LABELS, T.FEATURES, *CLASS_TOPICS, T.MAP, T.DONE, T.DIAGNOSTICS)
    results = read_results(path, topics=topics, namespace=namespace, every_map=True)
    labels, features, done = results.labels, results.features, results.done
    classes = {name: results.classes.get(topic, {})
               for name, topic in {**T.CLASS, **T.FUSED, T.LEARNED: T.CLASS_LEARNED}.items()}
    maps = results.maps  # by frame stamp: the map after the frame of that stamp
    preds = {m.name: MethodPredictions(m.classes) for m in setup.modalities if classes.get(m.name)}
    preds.update({f: MethodPredictions(setup.classes.names) for f in (*FUSION_METHODS, T.LEARNED) if classes.get(f)})
    frame_acc: dict[str, list[float]] = {"static": [], **{m: [] for m in MAP_METHODS}}
    abstained = _abstentions(classes)
    classes = {name: {seq: c for seq, c in by_seq.items() if not c.abstained} for name, by_seq in classes.items()}
    scored = 0
    if features and first_sequence > max(features):
        log.warning("no frame after the training segment (%d) was run: scoring every frame", first_sequence)
        first_sequence = 0
    for seq in sorted(features):
        f = features[seq]
        if seq < first_sequence or f.stamp_ns not in labels:
            continue
        truth = majority_patch_truth(patch_label_counts(labels_in_patch_pixels(labels[f.stamp_ns], f), f.grid,
                                                        n_classes=len(setup.classes)))
        known = truth != UNKNOWN
        scored += 1
        image_id = f"frame {seq:04d}"
        for m in setup.modalities:
            c = classes.get(m.name, {}).get(seq)
            if c is not None and (c.labels != UNKNOWN).any():  # a modality without data (mono: range) scores none
                preds[m.name].add(image_id, modality_truth(truth, m.class_to_truth, c.posteriors), c.labels,
                                  c.posteriors)
        for method in (*FUSION_METHODS, T.LEARNED):
            c = classes.get(method, {}).get(seq)
            # the learned head before its first version, and a method that judged no patch, score nothing
            if c is not None and (method != T.LEARNED or c.model_version) and (c.labels != UNKNOWN).any():
                preds[method].add(image_id, truth, c.labels, c.posteriors)
        static = classes.get(stream, {}).get(seq)
        if static is not None and known.any():
            frame_acc["static"].append(frame_accuracy(truth, static.labels))
        grid = maps.get(f.stamp_ns)
        if grid is not None and known.any():
            layers, lo, _ = grid
            for method in MAP_METHODS:
                lab = _map_lookup(layers, lo, f.grid.cells.astype(np.int64), method)
                frame_acc[method].append(frame_accuracy(truth, lab))
    preds = {k: v for k, v in preds.items() if v.truth}
    _, summaries, _ = score_predictions(preds) if preds else ({}, {}, {})
    return RunSummary(len(done), scored, summaries, successive_frame_statistics(frame_acc), results.diagnostics,
                      dict(sorted(results.refused.items())), abstained)


def _abstentions(classes: dict[str, dict[int, object]]) -> dict[str, dict[str, int]]:
    """Method -> {abstention reason: frames} over a run's classes."""
    out: dict[str, dict[str, int]] = {}
    for name, by_seq in classes.items():
        for c in by_seq.values():
            if c.abstained:
                reason = abstention_reason(c.abstained)
                out.setdefault(name, {})[reason] = out.get(name, {}).get(reason, 0) + 1
    return out
