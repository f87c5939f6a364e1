"""Tests of the block-feature methods on synthetic labelled scenes (same patches as the thesis's protocol)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.classes import MARS, UNKNOWN
from pipeline.evaluation.block_experiment import (
    BlockExperiment,
    BlockMethod,
    balanced_subsample,
    base_id,
    cross_validate,
    mean_field_smooth,
    method_feature_map,
    rescaled_frame,
)
from pipeline.evaluation.experiment import (
    Experiment,
    ExperimentConfig,
    LabelledFrame,
    mars_protocol,
    score_predictions,
)
from pipeline.features.blocks import BlockFeatureConfig, ContextConfig, block_features
from tests.synthetic_mars import scene

CFG = BlockFeatureConfig(families=("rgb", "lab", "local_std", "lbp"))
PROTO = mars_protocol(("rock", "sand", "mixed"), MARS)


def features_of(frame: LabelledFrame):
    return block_features(frame.image, CFG)


def frames(seed: int, n: int) -> list[LabelledFrame]:
    rng = np.random.default_rng(seed)
    return [LabelledFrame(f"s{seed}_{i}", *scene(rng)) for i in range(n)]


METHODS = [
    BlockMethod("lr", "logistic"),
    BlockMethod("lr_ctx_smooth", "logistic", context=ContextConfig((3,)), smooth_beta=1.0),
    BlockMethod("gbt_stack", "gbt", {"max_iter": 15}, stack_sizes=(3,)),
    BlockMethod("lr_aug", "logistic", train_scales=(0.75,)),
    BlockMethod("avg", "average", {"of": ("lr", "lr_aug")}),
]


@pytest.fixture(scope="module")
def fitted():
    exp = BlockExperiment(PROTO, METHODS, features_of, ExperimentConfig())
    prepared = exp.prepare(frames(0, 3), augment=True)
    return exp.fit(prepared), prepared


def test_prepare_adds_rescaled_training_copies(fitted):
    _, prepared = fitted
    assert [bf.frame.id for bf in prepared][:2] == ["s0_0", "s0_0@x0.75"]
    copy = prepared[1]
    assert copy.scale == 0.75 and copy.frame.labels.shape == (72, 144) and copy.block_shape == (5, 9)
    assert base_id(copy.frame.id) == "s0_0"
    assert rescaled_frame(prepared[0].frame, 2.0).image.shape == (192, 384, 3)


def test_block_methods_score_the_thesis_patches(fitted):
    exp, _ = fitted
    test = frames(1, 2)
    ours = exp.predict(test)
    thesis = Experiment(PROTO, ExperimentConfig(max_pixels_per_class=500)).fit(frames(0, 2)).predict(test)
    for name, mp in ours.items():
        assert mp.classes == MARS.names
        assert list(mp.truth) == list(thesis["majority"].truth), name
        for unit in mp.truth:
            np.testing.assert_array_equal(mp.truth[unit], thesis["majority"].truth[unit])
            np.testing.assert_allclose(mp.posteriors[unit].sum(1), 1.0, atol=1e-5)
        t = np.concatenate(list(mp.truth.values()))
        p = np.concatenate(list(mp.predicted.values()))
        known = t != UNKNOWN
        assert (t[known] == p[known]).mean() > 0.85, name
        # the same pixel counts as the thesis methods': pixel accuracy and IoU at the pixel level
        assert list(mp.pixel_counts) == list(thesis["majority"].pixel_counts), name
        for unit in mp.pixel_counts:
            np.testing.assert_array_equal(mp.pixel_counts[unit], thesis["majority"].pixel_counts[unit])
    _, summaries, _ = score_predictions(ours)
    assert all(s.pixel_level and s.pixel_accuracy > 0.8 for s in summaries.values())


def test_average_method_is_the_mean_of_its_members(fitted):
    exp, prepared = fitted
    bf = prepared[0]
    want = (exp.frame_posteriors(bf, "lr") + exp.frame_posteriors(bf, "lr_aug")) / 2
    np.testing.assert_allclose(exp.frame_posteriors(bf, "avg"), want, rtol=1e-12)
    with pytest.raises(ValueError, match="listed before it"):
        BlockExperiment(PROTO, [METHODS[-1], *METHODS[:-1]], features_of)


def test_mean_field_smoothing_removes_isolated_labels():
    post = np.tile(np.array([0.8, 0.2], np.float32), (7, 7, 1))
    post[3, 3] = (0.4, 0.6)  # one weakly dissenting patch inside a uniform region
    out = mean_field_smooth(post, beta=2.0, iterations=5)
    assert out[3, 3].argmax() == 0
    np.testing.assert_allclose(out.sum(2), 1.0, atol=1e-5)
    np.testing.assert_allclose(mean_field_smooth(post, beta=0.0), post, atol=1e-6)
    strong = post.copy()
    strong[3, 3] = (0.01, 0.99)  # a confident patch survives moderate smoothing
    assert mean_field_smooth(strong, beta=1.0)[3, 3].argmax() == 1


def test_cross_validation_holds_out_whole_groups(fitted):
    exp, prepared = fitted
    cv = cross_validate(PROTO, METHODS[:2], prepared, lambda i: i, ExperimentConfig())
    assert set(cv) == {"lr", "lr_ctx_smooth"}
    for score in cv.values():
        assert set(score.per_group) == {"s0_0", "s0_1", "s0_2"}  # rescaled copies are never scored
        assert 0.7 < score.pooled_balanced_accuracy <= 1.0


def test_balanced_subsample_equal_shares_and_rare_classes_kept():
    y = np.array([0] * 100 + [1] * 50 + [2] * 5)
    keep = balanced_subsample(y, 65, seed=0)
    assert len(keep) == 65 and np.all(np.diff(keep) > 0)
    np.testing.assert_array_equal(np.bincount(y[keep]), [30, 30, 5])  # 5 of class 2 kept, the rest shared
    np.testing.assert_array_equal(balanced_subsample(y, 65, seed=0), keep)  # seeded
    assert not np.array_equal(balanced_subsample(y, 65, seed=1), keep)
    np.testing.assert_array_equal(np.bincount(y[balanced_subsample(y, 30, seed=0)]), [13, 12, 5])


def test_row_and_image_standardised_features_are_appended(fitted):
    _, prepared = fitted
    bf = prepared[0]
    plain = method_feature_map(bf, BlockMethod("a"))
    rowz = method_feature_map(bf, BlockMethod("b", row_std=("lstd",)))
    imz = method_feature_map(bf, BlockMethod("c", image_std=True, context=ContextConfig((3,))))
    n_lstd = sum(n.startswith("lstd") for n in bf.names)
    assert plain.shape[2] == len(bf.names)
    assert rowz.shape[2] == len(bf.names) + n_lstd
    np.testing.assert_array_equal(rowz[..., : plain.shape[2]], plain)
    np.testing.assert_allclose(np.median(rowz[..., plain.shape[2] :], axis=1), 0.0, atol=1e-5)
    assert imz.shape[2] == 2 * len(bf.names) * 2  # features and their z-scores, each with its 3x3 mean


def test_subsampled_training_uses_at_most_max_patches(fitted):
    exp, prepared = fitted
    m = BlockMethod("sub", "logistic", max_train_patches=200)
    X, y = exp._training_set(m, prepared)
    assert X.shape == (200, len(prepared[0].names)) and len(np.unique(y)) == 3
    full = exp._training_set(BlockMethod("full", "logistic"), prepared)[1]
    assert len(full) > 200


def test_duplicate_method_names_are_refused():
    with pytest.raises(ValueError, match="unique"):
        BlockExperiment(PROTO, [BlockMethod("a"), BlockMethod("a")], features_of)


def test_real_crops_context_mlp_beats_majority(test_data):
    """On the committed 96x192 real crops (fixed split by panorama), the context MLP beats the majority class."""
    from services.io.datasets import MARSSCAPES_SPLIT, load_marsscapes

    root = test_data / "marsscapes_crops"
    load = lambda side: [LabelledFrame(i.id, i.image, i.labels) for i in load_marsscapes(root, MARSSCAPES_SPLIT[side])]  # noqa: E731
    method = BlockMethod("mlp_ctx", "mlp", {"hidden": (32,), "alpha": 1.0}, context=ContextConfig((3,)))
    exp = BlockExperiment(PROTO, [method], lambda f: block_features(f.image), ExperimentConfig(tile_px=None))
    train = exp.prepare(load("train"))
    pred = exp.fit(train).predict(load("test"))
    known = np.concatenate([bf.truth[bf.truth != UNKNOWN] for bf in train])
    majority = int(np.bincount(known).argmax())
    majority_pred = {
        "majority": type(pred["mlp_ctx"])(
            MARS.names, pred["mlp_ctx"].truth, {u: np.full_like(t, majority) for u, t in pred["mlp_ctx"].truth.items()}
        )
    }
    _, ours, _ = score_predictions(pred)
    _, base, _ = score_predictions(majority_pred)
    # measured 0.48 vs 0.33 (about 300 training patches in all: far from the full panoramas)
    assert ours["mlp_ctx"].pooled_balanced_accuracy > base["majority"].pooled_balanced_accuracy + 0.1
