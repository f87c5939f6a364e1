"""terrain regress: identical runs pass, a perturbed posterior fails naming frame and topic; the committed baseline;
and what a run records is what the pipeline's functions, called here directly, compute for the same frames."""

from __future__ import annotations

import contextlib
import io
from itertools import islice
from pathlib import Path

import numpy as np
import pytest

from pipeline.classes import FUSION_METHODS, UNKNOWN
from pipeline.features.frame import extract_features
from pipeline.mapping.terrain_map import METHODS, TerrainMap
from schemas import codec
from schemas import topics as T
from schemas.gridmap import grid_map_layers
from services.cli import build_parser
from services.commands.results.regress import MODEL_RTOL, compare, report_markdown
from services.io.bundles import load_models
from services.io.frames import read_stereo_frames
from services.io.recording_reader import open_recording
from services.io.recording_writer import RecordingWriter
from services.io.results import read_results
from services.runtime.config import load_config
from services.runtime.numerics import kernel_cpu
from services.runtime.paths import REPO_ROOT

ROOT = REPO_ROOT
BEACH = ROOT / "recordings" / "beach.mcap"
BASELINE = ROOT / "recordings" / "beach_baseline.mcap"
FRAMES = 10
"""The wheels have labelled two classes by frame 8, so the last of 10 frames carry learned models."""
POSTERIOR_TOLERANCE = {"bayes": 1e-6, "meta": 1e-4, "data": 1e-4}
"""Recorded vs directly computed fused posteriors: float32 on the wire; meta and data fusion also read the patch
features and posteriors as the messages carry them (float32), up to ~1e-5 from the float64 ones here."""


def regress(*argv: str) -> int:
    args = build_parser().parse_args(["regress", *argv])
    return args.func(args)


@pytest.fixture(scope="module")
def ten_frames(tmp_path_factory) -> tuple[Path, Path, str]:
    """A baseline of the first FRAMES frames (``--update``), a second run's results against it (``--out``) and what
    that run printed: (baseline, results, printout)."""
    folder = tmp_path_factory.mktemp("regress")
    base, res = folder / "base.mcap", folder / "res.mcap"
    assert regress(str(BEACH), "--max-frames", str(FRAMES), "--baseline", str(base), "--update") == 0
    printed = io.StringIO()  # a module fixture cannot take capsys
    with contextlib.redirect_stdout(printed):
        assert (
            regress(
                str(BEACH),
                "--max-frames",
                str(FRAMES),
                "--baseline",
                str(base),
                "--out",
                str(res),
                "--report",
                str(folder / "ok.md"),
            )
            == 0
        )
    return base, res, printed.getvalue()


def _perturbed_copy(src: Path, dst: Path, *, sequence: int, topic: str, delta: float) -> None:
    with RecordingWriter(dst) as w:
        for m in open_recording(src).messages():
            data = m.data
            if m.topic == topic and m.decode().sequence == sequence:
                msg = m.decode()
                post = np.array(msg.posteriors, dtype=np.float32)
                post[5] += delta
                msg.posteriors = post
                data = codec.encode(msg, topic=topic)
            w.write_raw(m.topic, m.typename, data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns)


def _perturbed_model_copy(
    src: Path, dst: Path, *, sequence: int, relative: float = 0.0, metadata: dict[str, str] | None = None
) -> None:
    """``src`` with one weight of the learner's model of frame ``sequence`` off by one unit in the last place (by
    ``relative`` of the largest weight, when given), and with ``metadata`` as its ``terrain regress`` record."""
    topic = T.topic(T.LEARN_MODEL)
    with RecordingWriter(dst) as w:
        if metadata is not None:
            w.add_metadata("terrain regress", metadata)
        for m in open_recording(src).messages():
            data = m.data
            if m.topic == topic and m.decode().sequence == sequence:
                msg = m.decode()
                coef = np.array(msg.coef)
                coef[0] = coef[0] + relative * np.abs(coef).max() if relative else np.nextafter(coef[0], np.inf)
                msg.coef = coef
                data = codec.encode(msg, topic=topic)
            w.write_raw(m.topic, m.typename, data, log_time_ns=m.log_time_ns, publish_time_ns=m.publish_time_ns)


def test_identical_run_passes_and_a_perturbed_posterior_fails(tmp_path, capsys, ten_frames):
    base, res, printed = ten_frames
    assert base.stat().st_size < 500_000
    assert "PASS" in printed
    assert "**PASS**" in (res.parent / "ok.md").read_text()
    report = compare(res, base)
    assert report.passed and len(report.frames) == FRAMES * 4  # three fusions and the learned head
    assert all(f.agreement == 1.0 for f in report.frames)
    assert report.models_compared == FRAMES
    assert {layer.layer for layer in report.map_layers} >= {"majority", "confidence", "cost"}

    topic = T.topic(T.FUSED["meta"])
    bad = tmp_path / "perturbed.mcap"
    _perturbed_copy(res, bad, sequence=3, topic=topic, delta=0.05)
    md = tmp_path / "bad.md"
    assert regress("--results", str(bad), "--baseline", str(base), "--report", str(md)) == 1
    printed = capsys.readouterr().out
    assert "FAIL" in printed and "frame 3" in printed and topic in printed
    text = md.read_text()
    assert "**FAIL**" in text and f"frame 3, `{topic}`" in text
    report = compare(bad, base)
    assert report.first_difference[:2] == (3, topic)
    assert [(f.sequence, f.topic) for f in report.frames if not f.ok] == [(3, topic)]
    # within a loose enough tolerance the same files pass
    assert compare(bad, base, tolerance=0.06).passed
    assert "Differing frames" in report_markdown(report)


def test_a_learned_model_one_ulp_off_fails(tmp_path, ten_frames):
    base, bad = ten_frames[0], tmp_path / "bad.mcap"
    _perturbed_model_copy(base, bad, sequence=FRAMES - 1)
    report = compare(bad, base)
    assert not report.passed
    assert report.first_difference == (
        FRAMES - 1,
        T.topic(T.LEARN_MODEL),
        "model version 2: weights differ from the baseline's",
    )


def test_a_baseline_of_another_cpu_holds_the_models_within_the_tolerance_and_says_so(tmp_path, ten_frames):
    base, res = ten_frames[0], ten_frames[1]
    meta = {**read_results(base).metadata["terrain regress"], "cpu": "another-cpu"}
    assert read_results(base).metadata["terrain regress"]["cpu"] == kernel_cpu()  # --update names this machine's
    ulp, far = tmp_path / "ulp.mcap", tmp_path / "far.mcap"
    _perturbed_model_copy(base, ulp, sequence=FRAMES - 1, metadata=meta)
    _perturbed_model_copy(base, far, sequence=FRAMES - 1, relative=10 * MODEL_RTOL, metadata=meta)
    near = compare(res, ulp)
    assert near.passed and near.models_compared == FRAMES
    assert (
        near.models_rule == f"within {MODEL_RTOL:g} relative (the baseline made on another-cpu; this is {kernel_cpu()})"
    )
    assert 0 < near.models_max_difference < 1e-15
    assert "largest weight difference" in report_markdown(near)
    off = compare(res, far)
    assert off.first_difference == (
        FRAMES - 1,
        T.topic(T.LEARN_MODEL),
        "model version 2: weights differ from the baseline's",
    )
    assert 9 * MODEL_RTOL < off.models_max_difference < 11 * MODEL_RTOL
    assert compare(res, base).models_rule == f"bit for bit (the baseline's CPU, {kernel_cpu()})"


def test_missing_frames_are_differences(tmp_path):
    base = tmp_path / "base.mcap"
    short = tmp_path / "short.mcap"
    with RecordingWriter(base) as wb, RecordingWriter(short) as ws:
        for m in (m for m in open_recording(BASELINE).messages() if m.log_time_ns < 3_000_000_000):
            wb.write_raw(m.topic, m.typename, m.data, log_time_ns=m.log_time_ns)
            if m.log_time_ns < 2_000_000_000:
                ws.write_raw(m.topic, m.typename, m.data, log_time_ns=m.log_time_ns)
    report = compare(short, base)
    assert not report.passed
    assert report.done_missing == [2]
    assert report.first_difference[0] == 2 and "missing in the results" in report.first_difference[2]


def test_full_traverse_matches_committed_baseline(tmp_path, capsys):
    # 64 frames in process, about 30 s here; the baseline was made with `terrain regress ... --update`
    assert BASELINE.stat().st_size < 2_000_000
    assert regress(str(BEACH), "--baseline", str(BASELINE), "--out", str(tmp_path / "full.mcap")) == 0
    out = capsys.readouterr().out
    assert "PASS" in out and "64 frames" in out


def test_regress_needs_a_recording_or_results(tmp_path):
    with pytest.raises(ValueError, match="RECORDING"):
        regress("--baseline", str(tmp_path / "b.mcap"))


def _sum_of_products(table, names: dict, posts: dict[str, np.ndarray]) -> np.ndarray:
    """Bayesian fusion written out (Eq. 18-19, grouped as Eq. 26-28): each fused class the sum over its table terms
    of the product of the terms' modality posteriors (a modality without data: factor 1), rows normalised."""
    factor = {m: np.nan_to_num(posts[m], nan=1.0) for m in table.modalities}
    fused = np.column_stack(
        [
            sum(np.prod([factor[m][:, names[m].index(c)] for m, c in term], axis=0) for term in group)
            for group in table.terms
        ]
    )
    return fused / fused.sum(axis=1, keepdims=True)


def _directly_computed(n: int):
    """The first ``n`` frames through the pipeline's functions, called here one after the other (no services, messages,
    bus or results file): ({(method, frame): (cells, fused posteriors)}, the map they build, Bayes written out)."""
    config = load_config(None)
    models = load_models(config.models)
    names = models.setup.table.check({m.name: m.classes for m in models.setup.modalities})
    terrain = TerrainMap(
        models.setup.classes.names,
        resolution=models.feature_config.cell_size,
        window_cells=tuple(config.map.window_cells),
    )
    fused, written_out = {}, {}
    for seq, frame in enumerate(islice(read_stereo_frames(BEACH), n)):
        f = extract_features(frame, models.feature_config)
        posts, confs, _ = models.modality_posteriors(f)
        blocks = {"color": f.patch_color, "texture": f.patch_texture, "range": f.patch_range}
        cells = f.grid.cells.astype(np.int64)
        for method in FUSION_METHODS:
            post, conf, _ = models.fuse(method, posts, confs, blocks, f.grid.n_patches)
            fused[method, seq] = cells, post
            if method == "bayes":
                terrain.integrate(cells, post, confidence=conf, rover_xy=f.rover_xy, sequence=seq)
        written_out[seq] = _sum_of_products(models.setup.table, names, posts)
    return fused, terrain, written_out


def test_a_run_records_what_the_pipeline_computes_for_the_same_frames(ten_frames):
    """An oracle the code under test did not write: the fused classes and the last map a regress run recorded (the
    stream's nodes over envelopes) equal the pipeline's functions called directly on the recording's frames, and
    its Bayesian fusion equals the sums of products of Eq. 18-19 written out here."""
    fused, terrain, written_out = _directly_computed(FRAMES)
    recorded = [m for m in open_recording(ten_frames[1]).messages()]
    seen = set()
    for m in recorded:
        method = next((k for k, topic in T.FUSED.items() if T.topic(topic) == m.topic), None)
        if method is None:
            continue
        msg = m.decode()
        cells, post = fused[method, msg.sequence]
        got = np.asarray(msg.posteriors, np.float64).reshape(post.shape)
        assert np.array_equal(np.asarray(msg.cells).reshape(-1, 2), cells), (method, msg.sequence)
        assert np.array_equal(np.isnan(got), np.isnan(post)), (method, msg.sequence)
        assert np.nanmax(np.abs(got - post)) < POSTERIOR_TOLERANCE[method], (method, msg.sequence)
        if method == "bayes":
            assert np.allclose(post, written_out[msg.sequence], atol=1e-12, equal_nan=True), msg.sequence
        seen.add((method, msg.sequence))
    assert seen == set(fused)
    last_map = [m for m in recorded if m.topic == T.topic(T.MAP)][-1].decode()
    grid = grid_map_layers(last_map)
    nx, ny = grid.layers[METHODS[0]].shape
    ii, jj = np.meshgrid(np.arange(nx) + grid.lo[0], np.arange(ny) + grid.lo[1], indexing="ij")
    cells = np.column_stack([ii.ravel(), jj.ravel()])
    for method in METHODS:
        expected = terrain.lookup(cells, method).reshape(nx, ny).astype(np.float32)
        expected[expected == UNKNOWN] = np.nan
        assert np.array_equal(grid.layers[method], expected, equal_nan=True), method
