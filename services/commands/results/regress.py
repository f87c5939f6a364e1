"""``regress``: run the pipeline on a recording and compare its results with a stored baseline.

Compared: the fused patch classes (``terrain/fused/*``: per frame and method, the agreement of the patch labels
and the largest posterior difference) and the near-to-far head's (``terrain/class/learned``, its model version
too), the learner's models (``terrain/learn/model``: every frame's version and weights, bit for bit), the frames
confirmed on ``terrain/done``, and the last ``terrain/map`` GridMap (per layer, the agreement of class ids over the
union of the two maps' extents). Images and point clouds
are not compared. The in-process run (``services.nodes.stages.run_in_process`` over ``recording_envelopes``) handles one
frame at a time in order, so it is lockstep and deterministic by construction; a results file recorded from a
zenoh run (``terrain record``) can be compared too (``--results``).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import logging
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.features.patches import cell_keys
from pipeline.mapping.terrain_map import METHODS
from schemas import codec
from schemas import topics as T
from services.errors import RecordingError
from services.io.messages import MODEL_ARRAYS, PatchClassesData
from services.io.recording_reader import open_recording
from services.io.recording_writer import RecordingWriter
from services.io.results import FUSED_TOPICS, Results, read_results
from services.nodes.replay import recording_envelopes
from services.runtime.config import PipelineConfig, load_config
from services.runtime.node import Envelope
from services.runtime.numerics import kernel_cpu

log = logging.getLogger(__name__)

COMPARED_CLASSES: tuple[str, ...] = (*FUSED_TOPICS, T.CLASS_LEARNED)
"""Patch classes compared frame by frame."""
MODEL_RTOL = 1e-9
"""How far the learner's weights may be from a baseline made with kernels for another CPU, relative to each array's
largest magnitude: the same run on an AVX-512 machine (znver5) against the committed baseline, made on an AVX2 one,
differs by 5.1e-11 at most; the compiled and NumPy gradient steps of the head by ~1e-15."""
RESULT_TOPICS: tuple[str, ...] = (*COMPARED_CLASSES, T.LEARN_MODEL, T.MAP, T.MAP_OCCUPANCY, T.MAP_CELLS, T.DONE)
"""What a regression run writes to its results file."""
BASELINE_TOPICS: tuple[str, ...] = (*COMPARED_CLASSES, T.LEARN_MODEL, T.MAP, T.DONE)
"""What a baseline keeps (the map only for the last frame)."""
DEFAULT_TOLERANCE = 1e-5
"""Largest posterior (and map cost) difference that still counts as equal."""
BASELINE_QUANTUM = 1e-3
"""Posteriors and confidences of a baseline are rounded to multiples of this (float32 posteriors do not compress:
the 64-frame beach baseline is 4.5 MB lossless, 3.1 MB of it posteriors); labels are kept exactly as computed."""
CONFIDENCE_QUANTUM_FACTOR = 10.0


# ------------------------------------------------------------------------------------------------ running


def run_outputs(
    recording: Path,
    config: PipelineConfig,
    *,
    max_frames: int | None = None,
    namespace: str = T.DEFAULT_NAMESPACE,
    frames_in: list[int] | None = None,
) -> Iterator[Envelope]:
    """The pipeline's result envelopes (:data:`RESULT_TOPICS`) for the first ``max_frames`` frames of a recording,
    processed in this process one frame at a time; each input frame's index is appended to ``frames_in``."""
    from services.nodes.stages import run_in_process

    def inputs() -> Iterator[Envelope]:
        for i, envs in enumerate(recording_envelopes(recording, namespace=namespace)):
            if max_frames is not None and i >= max_frames:
                return
            log.info("regress: frame %d", i)
            if frames_in is not None:
                frames_in.append(i)
            yield from envs

    for env in run_in_process(config, inputs()):
        if env.topic in RESULT_TOPICS:
            yield env


def quantized(env: Envelope, quantum: float) -> Envelope:
    """A copy of a fused ``PatchClasses`` envelope with posteriors rounded to multiples of ``quantum`` and the
    confidence P(y_t) (not compared) to multiples of 10 ``quantum``; NaN kept; labels, cells and the rest unchanged."""
    msg = codec.decode(env.encode(), env.typename, topic=env.topic)  # a copy: ``env`` itself stays as it is
    for name, q in (("posteriors", quantum), ("confidence", quantum * CONFIDENCE_QUANTUM_FACTOR)):
        a = np.asarray(getattr(msg, name), dtype=np.float64)
        setattr(msg, name, (np.round(a / q) * q).astype(np.float32))
    copy = Envelope(env.topic, env.typename, env.sequence, env.source_time, None, msg)
    copy.encode()
    return copy


def write_results(
    envelopes: Iterable[Envelope],
    path: Path,
    *,
    namespace: str = T.DEFAULT_NAMESPACE,
    topics: tuple[str, ...] = RESULT_TOPICS,
    last_map_only: bool = False,
    quantum: float | None = None,
    metadata: dict[str, str] | None = None,
) -> int:
    """Write result envelopes (those on ``topics``) to an MCAP file, log time = header stamp; returns the count.

    With ``last_map_only`` only the last ``terrain/map`` / ``terrain/map/occupancy`` of the run is kept, and with
    ``quantum`` the fused posteriors and confidences are rounded to its multiples (see :func:`quantized`); the
    quantum is stored in the ``terrain regress`` metadata record so that :func:`compare` allows for it (baselines).
    """
    from services.nodes.record import log_time_ns

    if quantum is not None and not quantum > 0:
        raise ValueError(f"quantum must be positive, got {quantum}")
    n = 0
    last: dict[str, Envelope] = {}
    with RecordingWriter(path) as writer:
        meta = dict(metadata or {})
        if quantum is not None:
            meta["posterior_quantum"] = repr(float(quantum))
            meta["confidence_quantum"] = repr(float(quantum) * CONFIDENCE_QUANTUM_FACTOR)
        if meta:
            writer.add_metadata("terrain regress", meta)

        def put(env: Envelope) -> None:
            if quantum is not None and env.topic in COMPARED_CLASSES:
                env = quantized(env, quantum)
            t = log_time_ns(env, 0)
            writer.write_raw(
                T.topic(env.topic, namespace), env.typename, env.encode(), log_time_ns=t, publish_time_ns=t
            )

        for env in envelopes:
            if env.topic not in topics:
                continue
            if last_map_only and env.topic in (T.MAP, T.MAP_OCCUPANCY):
                last[env.topic] = env
                continue
            put(env)
            n += 1
        for env in last.values():
            put(env)
            n += 1
    return n


# ------------------------------------------------------------------------------------------------ reading


def load_results(path: Path) -> Results:
    """Read the compared patch classes, the learner's models, FrameDone sequences and the last GridMap of a results
    MCAP.

    Raises
    ------
    RecordingError
        If the file is missing or unreadable, naming it.
    """
    return read_results(path, topics=(*COMPARED_CLASSES, T.LEARN_MODEL, T.DONE, T.MAP))


def _fused_frames(results: Results) -> dict[tuple[str, int], PatchClassesData]:
    """(relative compared topic, sequence) -> patch classes."""
    return {(rel, seq): data for rel in COMPARED_CLASSES for seq, data in results.classes.get(rel, {}).items()}


def _quantum(results: Results) -> float:
    """The posterior quantum of a quantized baseline (its ``terrain regress`` metadata), else 0."""
    meta = results.metadata.get("terrain regress", {})
    return float(meta["posterior_quantum"]) if meta.get("posterior_quantum") else 0.0


# ------------------------------------------------------------------------------------------------ comparing


@dataclass
class FrameComparison:
    """One frame and fusion method: label agreement over the union of both sides' patches, max posterior diff."""

    sequence: int
    topic: str
    patches: int
    agreement: float
    max_posterior_diff: float
    ok: bool
    note: str = ""


@dataclass
class LayerComparison:
    """One layer of the last map over the union extent (cells observed on either side)."""

    layer: str
    cells: int
    agreement: float
    max_diff: float
    ok: bool


@dataclass
class RegressionReport:
    """The comparison of a results file with a baseline.

    Attributes
    ----------
    frames : list of FrameComparison
        Every (frame, fused topic) of either file, ordered by sequence then topic.
    map_layers : list of LayerComparison
        The last GridMap, per layer (empty if neither file has a map).
    map_note : str
        Why the maps could not be compared layer by layer (missing on one side, other resolution), else "".
    models_compared : int
        Frames whose learner model (``terrain/learn/model``) either side holds.
    models_rule, models_max_difference : str, float
        How they were compared (:func:`model_tolerance`) and the largest relative weight difference found.
    done_missing, done_extra : list of int
        Sequences confirmed on ``terrain/done`` in the baseline only / in the results only.
    first_difference : (sequence, topic, what) or None
    """

    results: Path
    baseline: Path
    tolerance: float
    min_agreement: float
    frames: list[FrameComparison] = field(default_factory=list)
    map_layers: list[LayerComparison] = field(default_factory=list)
    map_note: str = ""
    models_compared: int = 0
    models_rule: str = ""
    models_max_difference: float = 0.0
    done_missing: list[int] = field(default_factory=list)
    done_extra: list[int] = field(default_factory=list)
    first_difference: tuple[int, str, str] | None = None

    @property
    def passed(self) -> bool:
        """True when nothing differs beyond the tolerance."""
        return self.first_difference is None

    def method_summary(self) -> dict[str, dict[str, float]]:
        """Per fused topic: frames, mean and minimum agreement, max posterior difference, frames that differ."""
        out: dict[str, dict[str, float]] = {}
        for topic in sorted({f.topic for f in self.frames}):
            rows = [f for f in self.frames if f.topic == topic]
            out[topic] = {
                "frames": len(rows),
                "mean_agreement": float(np.mean([r.agreement for r in rows])),
                "min_agreement": float(min(r.agreement for r in rows)),
                "max_posterior_diff": float(max(r.max_posterior_diff for r in rows)),
                "differing": sum(not r.ok for r in rows),
            }
        return out


def _posterior_diff(a: np.ndarray, b: np.ndarray) -> float:
    if a.size == 0:
        return 0.0
    if a.shape != b.shape:
        return math.inf
    na, nb = np.isnan(a), np.isnan(b)
    if (na != nb).any():
        return math.inf
    d = np.abs(np.where(na, 0.0, a) - np.where(nb, 0.0, b))
    return float(d.max())


def compare_frame(res: PatchClassesData, base: PatchClassesData) -> tuple[int, float, float, str]:
    """(union patch count, label agreement, max posterior difference, note) of one frame's patches.

    Patches are matched by their cell for ground patches (or by index when both have the same cells); patches
    present on one side only count as disagreements.
    """
    note = ""
    if res.class_names != base.class_names:
        return (
            max(len(res.labels), len(base.labels)),
            0.0,
            math.inf,
            (f"class names {list(res.class_names)} vs baseline {list(base.class_names)}"),
        )
    if res.cells.shape == base.cells.shape and np.array_equal(res.cells, base.cells):
        ia = ib = np.arange(len(res.cells))
        union = len(res.cells)
    else:
        ka, kb = cell_keys(res.cells), cell_keys(base.cells)
        _, ia, ib = np.intersect1d(ka, kb, assume_unique=False, return_indices=True)
        union = len(np.union1d(ka, kb))
        note = f"{len(res.cells)} patches vs {len(base.cells)} in the baseline ({len(ia)} common)"
    if union == 0:
        return 0, 1.0, 0.0, note
    same = int(np.count_nonzero(res.labels[ia] == base.labels[ib]))
    diff = _posterior_diff(res.posteriors[ia], base.posteriors[ib])
    if len(ia) < union:
        diff = math.inf if len(ia) == 0 else diff
    return union, same / union, diff, note


def compare_models(res: Results, base: Results, *, rtol: float = 0.0) -> tuple[int, list[tuple[int, str]], float]:
    """The learner's models of every frame of either side: (frames compared, [(sequence, what differs)], the largest
    weight difference relative to its array's largest magnitude). ``rtol`` 0: bit for bit; else the weights may
    differ by that much (a baseline of another CPU, :func:`model_tolerance`); versions and the wheel labels taken in
    are always compared exactly. The update's CPU time is no part of the model and not compared."""
    diffs = []
    worst = 0.0
    for seq in sorted(set(res.models) | set(base.models)):
        a, b = res.models.get(seq), base.models.get(seq)
        if a is None or b is None:
            diffs.append((seq, f"model missing in the {'results' if a is None else 'baseline'}"))
        elif a.version != b.version:
            diffs.append((seq, f"model version {a.version} vs {b.version} in the baseline"))
        elif (a.state is None) != (b.state is None):
            diffs.append((seq, f"model version {a.version}: weights differ from the baseline's"))
        else:
            difference = 0.0 if a.state is None else _relative_difference(a.state, b.state)
            worst = max(worst, difference)
            if difference > rtol:
                diffs.append((seq, f"model version {a.version}: weights differ from the baseline's"))
            elif not (
                np.array_equal(a.labelled_cells, b.labelled_cells)
                and np.array_equal(a.labelled_classes, b.labelled_classes)
            ):
                diffs.append((seq, "the wheel labels taken in differ from the baseline's"))
    return len(set(res.models) | set(base.models)), diffs, worst


def _relative_difference(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> float:
    """The largest |a - b| of the model arrays, each relative to the largest magnitude of ``b``'s (inf when their
    shapes differ); 0.0 when every array is equal bit for bit."""
    worst = 0.0
    for k in MODEL_ARRAYS:
        x, y = np.asarray(a[k], np.float64), np.asarray(b[k], np.float64)
        if x.shape != y.shape:
            return math.inf
        if not np.array_equal(x, y):
            scale = float(np.max(np.abs(y), initial=0.0)) or 1.0
            worst = max(worst, float(np.max(np.abs(x - y))) / scale)
    return worst


def model_tolerance(base: Results) -> tuple[float, str]:
    """How closely this machine's learner models must match ``base``'s: (relative tolerance, why).

    Bit for bit (0.0) when the baseline was made with its kernels compiled for this machine's CPU (its ``terrain
    regress`` metadata names it: :func:`services.runtime.numerics.kernel_cpu`); else within :data:`MODEL_RTOL`, as
    the fastmath kernels of another CPU round otherwise in the last bits."""
    made_on = base.metadata.get("terrain regress", {}).get("cpu", "")
    here = kernel_cpu()
    if made_on == here:
        return 0.0, f"bit for bit (the baseline's CPU, {here})"
    other = f"made on {made_on}" if made_on else "names no CPU"
    return MODEL_RTOL, f"within {MODEL_RTOL:g} relative (the baseline {other}; this is {here})"


def _map_on(
    layers: dict[str, np.ndarray], lo: np.ndarray, ulo: np.ndarray, shape: tuple[int, int], name: str
) -> np.ndarray:
    out = np.full(shape, np.nan, np.float32)
    a = layers.get(name)
    if a is None:
        return out
    off = (np.asarray(lo) - ulo).astype(int)
    out[off[0] : off[0] + a.shape[0], off[1] : off[1] + a.shape[1]] = a
    return out


def compare_maps(
    res: Results, base: Results, *, tolerance: float, min_agreement: float
) -> tuple[list[LayerComparison], str]:
    """Per layer agreement of the two last GridMaps over the union extent (cells observed on either side)."""
    if res.map is None and base.map is None:
        return [], ""
    if res.map is None or base.map is None:
        return [], "no terrain/map in the " + ("results" if res.map is None else "baseline")
    a_map, b_map = res.map, base.map
    if not math.isclose(a_map.resolution, b_map.resolution, rel_tol=1e-9):
        return [], f"map resolution {a_map.resolution} vs baseline {b_map.resolution}"
    sa = np.array(next(iter(a_map.layers.values())).shape)
    sb = np.array(next(iter(b_map.layers.values())).shape)
    ulo = np.minimum(a_map.lo, b_map.lo)
    uhi = np.maximum(a_map.lo + sa, b_map.lo + sb)
    shape = tuple(int(v) for v in uhi - ulo)
    rows = []
    for name in sorted(set(a_map.layers) | set(b_map.layers), key=lambda n: (n not in METHODS, n)):
        a = _map_on(a_map.layers, a_map.lo, ulo, shape, name)
        b = _map_on(b_map.layers, b_map.lo, ulo, shape, name)
        na, nb = np.isnan(a), np.isnan(b)
        seen = ~(na & nb)
        n = int(seen.sum())
        both = ~na & ~nb
        d = np.abs(a[both] - b[both])
        tol = 0.0 if name in METHODS or name == "observations" else tolerance
        equal = (na & nb) | (both & (np.abs(np.where(both, a - b, 0.0)) <= tol))
        agreement = float(equal[seen].mean()) if n else 1.0
        max_diff = float(d.max()) if d.size else 0.0
        if (na != nb).any():
            max_diff = math.inf
        rows.append(
            LayerComparison(
                name,
                n,
                agreement,
                max_diff,
                ok=agreement >= min_agreement and (name in METHODS or max_diff <= tolerance),
            )
        )
    return rows, ""


def compare(
    results: Path, baseline: Path, *, tolerance: float = DEFAULT_TOLERANCE, min_agreement: float = 1.0
) -> RegressionReport:
    """Compare a results MCAP with a baseline MCAP.

    Parameters
    ----------
    results, baseline : Path
        MCAP files holding ``terrain/fused/*``, ``terrain/done`` and ``terrain/map`` (any namespace).
    tolerance : float
        Largest posterior difference (and map cost difference) that counts as equal; at least half the posterior
        quantum of a quantized baseline (plus float32 rounding).
    min_agreement : float
        Smallest fraction of agreeing patch labels (map cells per class layer) that counts as equal (default 1).

    Returns
    -------
    RegressionReport
        ``passed`` is False when a frame, a FrameDone or a map layer differs beyond these limits; the first
        difference names the frame sequence and topic.
    """
    if tolerance < 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance}")
    res, base = load_results(results), load_results(baseline)
    res_fused, base_fused = _fused_frames(res), _fused_frames(base)
    quantum = max(_quantum(res), _quantum(base))
    if quantum:
        tolerance = max(tolerance, quantum / 2 * (1 + 1e-6) + 1e-6)
    report = RegressionReport(Path(results), Path(baseline), tolerance, min_agreement)
    diffs: list[tuple[int, str, str]] = []
    for key in sorted(set(res_fused) | set(base_fused), key=lambda k: (k[1], k[0])):
        rel, seq = key
        topic = base.topics.get(rel) or res.topics.get(rel) or T.topic(rel)
        if key not in res_fused or key not in base_fused:
            side = "results" if key not in res_fused else "baseline"
            n = len((base_fused.get(key) or res_fused[key]).labels)
            row = FrameComparison(seq, topic, n, 0.0, math.inf, False, f"missing in the {side}")
        else:
            n, agreement, diff, note = compare_frame(res_fused[key], base_fused[key])
            ok = agreement >= min_agreement and diff <= tolerance
            versions = res_fused[key].model_version, base_fused[key].model_version
            if versions[0] != versions[1]:
                ok, note = False, f"model version {versions[0]} vs {versions[1]} in the baseline"
            row = FrameComparison(seq, topic, n, agreement, diff, ok, note)
        report.frames.append(row)
        if not row.ok:
            what = row.note or (
                f"label agreement {row.agreement:.4f}, max posterior difference {row.max_posterior_diff:.3g}"
            )
            diffs.append((seq, topic, what))
    rtol, report.models_rule = model_tolerance(base)
    report.models_compared, model_diffs, report.models_max_difference = compare_models(res, base, rtol=rtol)
    diffs += [(seq, T.topic(T.LEARN_MODEL), what) for seq, what in model_diffs]
    report.done_missing = sorted(base.done - res.done)
    report.done_extra = sorted(res.done - base.done)
    for seq in report.done_missing:
        diffs.append((seq, T.topic(T.DONE), "FrameDone missing in the results"))
    for seq in report.done_extra:
        diffs.append((seq, T.topic(T.DONE), "FrameDone not in the baseline"))
    report.map_layers, report.map_note = compare_maps(res, base, tolerance=tolerance, min_agreement=min_agreement)
    map_seq = max(base.done | res.done, default=-1)
    if report.map_note:
        diffs.append((map_seq, T.topic(T.MAP), report.map_note))
    for layer in report.map_layers:
        if not layer.ok:
            diffs.append(
                (
                    map_seq,
                    T.topic(T.MAP),
                    f"last map, layer {layer.layer!r}: agreement "
                    f"{layer.agreement:.4f}, max difference {layer.max_diff:.3g}",
                )
            )
    if diffs:
        report.first_difference = min(diffs, key=lambda d: (d[0], d[1] == T.topic(T.MAP)))
    return report


def _models_line(report: RegressionReport) -> str:
    """What the learner's models were compared by, and the largest difference when not bit for bit."""
    line = f"{report.models_compared} frames' models compared {report.models_rule}"
    if report.models_max_difference:
        line += f"; largest weight difference {report.models_max_difference:.2g} relative"
    return line


def _pct(x: float) -> str:
    return f"{100 * x:.2f}"


def report_markdown(report: RegressionReport) -> str:
    """A Markdown report: verdict, first difference, per-method table, differing frames, map layers."""
    lines = [
        "# Regression report",
        "",
        f"- results: `{report.results}`",
        f"- baseline: `{report.baseline}`",
        f"- tolerance: posterior difference <= {report.tolerance:g}, label agreement >= {_pct(report.min_agreement)} %",
        f"- verdict: **{'PASS' if report.passed else 'FAIL'}**",
    ]
    if report.first_difference is not None:
        seq, topic, what = report.first_difference
        lines.append(f"- first difference: frame {seq}, `{topic}`: {what}")
    lines += [
        "",
        "## Fused (and learned) patch classes",
        "",
        "| Topic | Frames | Mean agreement (%) | Min agreement (%) | Max posterior diff | Differing frames |",
        "|:---|---:|---:|---:|---:|---:|",
    ]
    for topic, s in report.method_summary().items():
        lines.append(
            f"| `{topic}` | {s['frames']} | {_pct(s['mean_agreement'])} | {_pct(s['min_agreement'])} | "
            f"{s['max_posterior_diff']:.3g} | {s['differing']} |"
        )
    bad = [f for f in report.frames if not f.ok]
    if bad:
        lines += [
            "",
            "### Differing frames",
            "",
            "| Frame | Topic | Patches | Agreement (%) | Max posterior diff | Note |",
            "|---:|:---|---:|---:|---:|:---|",
        ]
        for f in bad[:200]:
            lines.append(
                f"| {f.sequence} | `{f.topic}` | {f.patches} | {_pct(f.agreement)} | "
                f"{f.max_posterior_diff:.3g} | {f.note} |"
            )
        if len(bad) > 200:
            lines.append(f"| ... | {len(bad) - 200} more | | | | |")
    if report.models_compared:
        lines += ["", "## Near-to-far models", "", f"- {_models_line(report)}"]
    lines += [
        "",
        "## Frames done",
        "",
        f"- missing in the results: {report.done_missing or 'none'}",
        f"- not in the baseline: {report.done_extra or 'none'}",
        "",
        "## Last map",
        "",
    ]
    if report.map_note:
        lines.append(f"- {report.map_note}")
    elif not report.map_layers:
        lines.append("- no map on either side")
    else:
        lines += ["| Layer | Cells | Agreement (%) | Max difference | OK |", "|:---|---:|---:|---:|:---|"]
        for layer in report.map_layers:
            lines.append(
                f"| {layer.layer} | {layer.cells} | {_pct(layer.agreement)} | {layer.max_diff:.3g} | "
                f"{'yes' if layer.ok else 'no'} |"
            )
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------------ command line


def comparable_messages(path: Path) -> list[tuple[str, bytes]]:
    """Every message of a results file as (topic, bytes), in order, a learner model's ``update_ms`` (the refit's own
    CPU time, which no two runs share) set to 0: equal lists are results equal bit for bit."""
    out = []
    for m in open_recording(path).messages():
        data = bytes(m.data)
        if m.topic.endswith(T.LEARN_MODEL):
            msg = m.decode()
            msg.update_ms = 0.0
            data = codec.encode(msg, topic=T.LEARN_MODEL)
        out.append((m.topic, data))
    return out


def _default_results(recording: Path) -> Path:
    from services.runtime.paths import work_dir

    return work_dir() / "regress" / f"{recording.stem}_results.mcap"


def main(args: argparse.Namespace) -> int:
    if args.results is None:
        if args.recording is None:
            raise ValueError("give a RECORDING to run the pipeline on, or --results FILE to compare")
        recording = Path(args.recording)
        if not recording.exists():
            raise FileNotFoundError(f"{recording}: no such recording")
        config = load_config(args.config)
        meta = {
            "recording": str(recording),
            "config": str(args.config or "defaults"),
            "models": str(config.models),
            "max_frames": str(args.max_frames or ""),
            "created": _dt.datetime.now(_dt.UTC).isoformat(),
            "cpu": kernel_cpu(),
        }
        outputs = run_outputs(recording, config, max_frames=args.max_frames, namespace=args.namespace)
        if args.update:
            n = write_results(
                outputs,
                args.baseline,
                namespace=args.namespace,
                topics=BASELINE_TOPICS,
                last_map_only=True,
                quantum=args.quantum or None,
                metadata=meta,
            )
            size = args.baseline.stat().st_size
            print(f"terrain regress: baseline {args.baseline} written: {n} messages, {size / 1e6:.2f} MB")
            return 0
        results = args.out or _default_results(recording)
        n = write_results(outputs, results, namespace=args.namespace, metadata=meta)
        print(f"terrain regress: results {results}: {n} messages")
    else:
        results = Path(args.results)
        if args.update:
            raise ValueError("--update writes a baseline from a run of RECORDING; it cannot be used with --results")
    if not Path(args.baseline).exists():
        raise RecordingError("no baseline (create it with --update)", path=args.baseline)
    report = compare(results, args.baseline, tolerance=args.tolerance, min_agreement=args.min_agreement)
    for topic, s in report.method_summary().items():
        print(
            f"  {topic}: {s['frames']} frames, agreement mean {_pct(s['mean_agreement'])} % "
            f"min {_pct(s['min_agreement'])} %, max posterior diff {s['max_posterior_diff']:.3g}, "
            f"{s['differing']} differing"
        )
    if report.models_compared:
        print(f"  {T.LEARN_MODEL}: {_models_line(report)}")
    for layer in report.map_layers:
        print(f"  terrain/map [{layer.layer}]: {layer.cells} cells, agreement {_pct(layer.agreement)} %")
    if args.report:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(report_markdown(report))
    if report.passed:
        print(f"terrain regress: PASS ({len(report.frames)} frame results equal within {report.tolerance:.3g})")
        return 0
    seq, topic, what = report.first_difference
    print(f"terrain regress: FAIL: first difference at frame {seq} on {topic}: {what}")
    return 1
