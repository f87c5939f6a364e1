"""``terrain bench`` runs on the bundled traverse and writes its flat keys: the figures derived from the timings follow
from them, and the fast MoG's reported difference is the one against scikit-learn computed here (timings themselves are
printed, not asserted: shared machines are noisy)."""

from __future__ import annotations

import contextlib
import io
import json
import os
from itertools import islice

import numpy as np
import pytest
from scipy.special import softmax

from pipeline.classes import FUSION_METHODS
from pipeline.classify.mog_fast import MixtureEvaluator
from pipeline.features.frame import extract_features
from services.cli import main
from services.commands.bench.bench import BEACH, ratio_ceiling
from services.io.bundles import load_models
from services.io.frames import read_stereo_frames

STAGES = {"stereo", "reproject", "color", "texture", "range", "bayes", "meta", "data", "map"}


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """(the JSON ``terrain bench --frames 1 --repeats 1`` wrote, what it printed)."""
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    printed = io.StringIO()  # a module fixture cannot take capsys
    with contextlib.redirect_stdout(printed):
        assert main(["bench", "--frames", "1", "--repeats", "1", "--json", str(out)]) == 0
    return json.loads(out.read_text()), printed.getvalue()


def _sklearn_posteriors(clf, X: np.ndarray) -> np.ndarray:
    """Equal-prior class posteriors of a MoG classifier from scikit-learn's ``GaussianMixture.score_samples`` on the
    standardised features (the Jacobian of the standardisation is common to every class and cancels)."""
    Z = (X - clf.feature_mean_) / clf.feature_scale_
    return softmax(np.column_stack([gm.score_samples(Z) for gm in clf.mixtures_]), axis=1)


def test_one_sample_a_stage_gives_its_median_as_its_p99(bench):
    result, _ = bench
    assert set(result["stages"]) == STAGES
    for name, s in result["stages"].items():
        assert s["p99_ms"] == s["median_ms"], name  # one repeat of one frame: one sample
        assert s["limit_ms"] > 0, name


def test_the_kernel_limited_rate_follows_from_the_stages_kernels(bench):
    result, printed = bench
    stages = result["stages"]
    modalities = load_models(BEACH.with_suffix(".models")).modalities_
    chain = ("stereo", "reproject", *modalities, *FUSION_METHODS, "map")
    floor = sum(min(stages[s]["median_ms"], stages[s]["limit_ms"]) for s in chain)
    cores = len(os.sched_getaffinity(0))
    assert result["kernel_limited_fps"] == pytest.approx(cores * 1000 / floor, rel=1e-12)
    assert f"kernel-limited rate on {cores} cores: {cores * 1000 / floor:.1f} frames/s" in printed


def test_the_mog_table_is_the_fast_evaluator_against_scikit_learn(bench):
    result, printed = bench
    models = load_models(BEACH.with_suffix(".models"))
    frame = next(islice(read_stereo_frames(BEACH), 20, 21))  # bench's first frame: the first after training
    feats = extract_features(frame, models.feature_config)
    assert "| Fast MoG vs sklearn |" in printed
    for name in ("color", "texture"):
        clf, reported = models.classifiers_[name], result["mog"][name]
        X = getattr(feats, name).reshape(-1, getattr(feats, name).shape[-1])
        ref, fast = _sklearn_posteriors(clf, X), MixtureEvaluator(clf).predict_proba(X)
        diff = np.abs(fast - ref).max()
        assert diff < 1e-3, name
        assert reported["pixels"] == len(X) == frame.left.shape[0] * frame.left.shape[1]
        assert reported["max_posterior_diff"] == pytest.approx(diff, rel=1e-6, abs=1e-12), name
        assert reported["label_mismatch"] == pytest.approx((fast.argmax(1) != ref.argmax(1)).mean(), abs=1e-12)
        assert reported["speedup"] == pytest.approx(reported["sklearn_ms"] / reported["fast_ms"], rel=1e-12)
    assert result["mog_max_posterior_diff"] == max(m["max_posterior_diff"] for m in result["mog"].values())
    assert result["mog_label_mismatch"] == max(m["label_mismatch"] for m in result["mog"].values())


def test_map_scaling_reports_cost_and_bounded_memory():
    from services.commands.bench.bench import map_scaling

    models = load_models(BEACH.with_suffix(".models"))
    frame = next(islice(read_stereo_frames(BEACH), 30, 31))
    grow = map_scaling(frame, models, frames=400, probes=(100, 400))
    assert set(grow) == {100, 400}
    assert all(g["ms"] > 0 for g in grow.values())
    assert grow[100]["mb"] == grow[400]["mb"] > 0  # the rover-centred window: memory does not grow with frames


def test_the_ratio_ceiling_splits_run_a_cpu_and_bounds_the_ratio():
    # run A's figures of `terrain bench --e2e` (2026-12-25): the chain's services, those outside it, the source
    cpu = {
        "features": 17.2,
        "classify_color": 6.3,
        "classify_texture": 8.2,
        "classify_range": 1.2,
        "fuse": 3.7,
        "map": 1.7,
        "learn": 6.7,
        "classify_learned": 1.8,
        "ros_images": 7.2,
        "record": 5.7,
        "router": 2.4,
    }
    c = ratio_ceiling(20.3, cpu, 2.9, ("color", "texture", "range"))
    assert c["chain_ms"] == pytest.approx(38.3)
    assert c["outside_ms"] == pytest.approx(23.8)
    assert c["cpu_ms"] == pytest.approx(sum(cpu.values()) + 2.9)
    assert c["around_kernels_ms"] == pytest.approx(38.3 - 20.3)
    assert c["ceiling"] == pytest.approx(20.3 / 65.0)
    # the bound itself: at full use of both cores the stream reaches 2000 / 65 frames/s, the kernels 2000 / 20.3
    assert (2000 / c["cpu_ms"]) / (2000 / 20.3) == pytest.approx(c["ceiling"])
    # the learned head is no modality of the chain; a block classifier of the chain is
    assert ratio_ceiling(20.3, {"classify_learned": 1.0}, 0.0, ("color",))["outside_ms"] == 1.0
    assert ratio_ceiling(20.3, {"classify_block": 1.0}, 0.0, ("block",))["chain_ms"] == 1.0


def test_the_ratio_is_also_taken_at_the_kernels_timed_around_run_a(capsys):
    """The host's speed moves between the stage table and run A: the ratio at the kernels timed right before and
    after run A (their mean) beside the one at the table's, and the ceiling at the former; the ceiling without
    transport at the kernels timed around the in-process pass."""
    from services.commands.bench.bench import e2e_ratios

    cores = len(os.sched_getaffinity(0))
    cpu = {"features": 30.0, "fuse": 5.0, "ros_images": 10.0}
    result = {
        "e2e_fps": 25.0,
        "kernel_floor_around_a_ms": [22.0, 26.0],
        "e2e_run_a": {"cpu_ms_per_frame": cpu, "source_cpu_ms_per_frame": 3.0},
        "in_process_cpu_ms_per_frame": 40.0,
        "kernel_floor_around_in_process_ms": [26.0, 30.0],  # after run A, and after the in-process pass
        "e2e_run_a_composed": {},
        "e2e_fps_composed": 30.0,
        "kernel_floor_around_composed_ms": [30.0, 32.0],  # after the in-process pass, and after the composed run
    }
    out = e2e_ratios(result, cores * 1000 / 20.0, ("color",))  # the table's kernels: 20 ms a frame
    assert out["e2e_over_kernel_limit"] == pytest.approx(25.0 * 20.0 / (cores * 1000))
    assert out["e2e_over_kernel_limit_around_a"] == pytest.approx(25.0 * 24.0 / (cores * 1000))
    assert out["e2e_ratio_ceiling"]["ceiling"] == pytest.approx(24.0 / 48.0)  # kernels / (45 + 3) ms a frame
    # without transport: the in-process CPU against the kernels timed beside it, not those around run A
    assert out["e2e_ratio_ceiling_without_transport"] == pytest.approx(28.0 / 40.0)
    assert out["e2e_over_kernel_limit_composed"] == pytest.approx(30.0 * 31.0 / (cores * 1000))
    printed = capsys.readouterr().out
    assert "right before and after run A: 22.0 and 26.0 ms a frame (at the start 20.0)" in printed
    assert f"= {25.0 * 24.0 / (cores * 1000):.2f}" in printed
