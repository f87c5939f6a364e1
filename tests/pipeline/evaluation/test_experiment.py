"""Tests of the Table 4-2 evaluation protocol on synthetic labelled scenes."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.classes import MARS, UNKNOWN
from pipeline.evaluation.experiment import (
    Experiment,
    ExperimentConfig,
    LabelledFrame,
    mars_protocol,
    same_space_protocol,
    score_predictions,
)
from tests.synthetic_mars import scene


def frames(seed: int, n: int) -> list[LabelledFrame]:
    rng = np.random.default_rng(seed)
    return [LabelledFrame(f"s{seed}_{i}", *scene(rng)) for i in range(n)]


@pytest.fixture(scope="module")
def three_class():
    exp = Experiment(mars_protocol(("rock", "sand", "mixed"), MARS), ExperimentConfig(max_pixels_per_class=3000))
    return exp.fit(frames(0, 3)), exp.predict(frames(1, 2))


def test_three_class_methods_and_spaces(three_class):
    _, pred = three_class
    assert set(pred) == {"majority", "color", "texture", "bayes", "meta", "data"}
    assert pred["color"].classes == ("rock", "sand")
    assert pred["texture"].classes == ("smooth", "rough")
    assert pred["bayes"].classes == MARS.names
    for name, mp in pred.items():
        assert set(mp.truth) == {"s1_0", "s1_1"}, name  # 192 px wide scenes are one image each
        for i in mp.truth:
            assert mp.truth[i].shape == mp.predicted[i].shape
        for post in mp.posteriors.values():
            ok = np.isfinite(post).all(1)
            np.testing.assert_allclose(post[ok].sum(1), 1.0, atol=1e-5)


def test_low_level_truth_is_mapped_into_their_spaces(three_class):
    _, pred = three_class
    full = pred["bayes"].truth["s1_0"]
    col, tex = pred["color"].truth["s1_0"], pred["texture"].truth["s1_0"]
    # color sees rock (0) and sand (1) only; texture: sand -> smooth (0), mixed -> rough (1)
    np.testing.assert_array_equal(col[full == 0], 0)
    np.testing.assert_array_equal(col[full == 2], UNKNOWN)
    np.testing.assert_array_equal(tex[full == 1], 0)
    np.testing.assert_array_equal(tex[full == 2], 1)
    np.testing.assert_array_equal(tex[full == 0], UNKNOWN)


def test_easy_scenes_are_classified_well(three_class):
    _, pred = three_class
    for name in ("color", "texture", "meta", "data"):
        mp = pred[name]
        t = np.concatenate(list(mp.truth.values()))
        p = np.concatenate(list(mp.predicted.values()))
        k = t != UNKNOWN
        assert (t[k] == p[k]).mean() > 0.85, name


def test_two_class_setting_excludes_mixed_patches():
    exp = Experiment(mars_protocol(("rock", "sand"), MARS), ExperimentConfig(max_pixels_per_class=2000))
    pred = exp.fit(frames(2, 2)).predict(frames(3, 1))
    for mp in pred.values():
        t = np.concatenate(list(mp.truth.values()))
        assert set(np.unique(t)) <= {0, 1, UNKNOWN}
    assert pred["texture"].classes == ("rock", "sand")


def test_wide_images_are_scored_per_tile():
    rng = np.random.default_rng(4)
    img, lab = scene(rng, (64, 1100))
    exp = Experiment(same_space_protocol(MARS), ExperimentConfig(max_pixels_per_class=1000, tile_px=512))
    exp.fit(frames(5, 2))
    pred = exp.predict([LabelledFrame("wide", img, lab)])
    assert set(pred["bayes"].truth) == {"wide/0", "wide/1"}
    n_patches = sum(len(v) for v in pred["bayes"].truth.values())
    assert n_patches == 4 * int(np.ceil(1100 / 16))


def test_unknown_class_setting_is_refused():
    with pytest.raises(ValueError, match="rock,sand"):
        mars_protocol(("rock", "gravel"), MARS)


def test_pixel_counts_are_threaded_into_every_method_and_scored_pixel_level(three_class):
    _, pred = three_class
    labels = {f.id: f.labels for f in frames(1, 2)}
    for name, mp in pred.items():
        assert set(mp.pixel_counts) == set(mp.truth), name
        for unit, counts in mp.pixel_counts.items():
            assert counts.shape == (len(mp.truth[unit]), len(mp.classes) + 1)
            assert counts.sum() == labels[unit].size  # every pixel of the image is in one patch's row
    # fusion's space is the label space: its scored pixels are every labelled pixel
    lab = labels["s1_0"]
    assert pred["bayes"].pixel_counts["s1_0"][:, :3].sum() == int((lab != UNKNOWN).sum())
    # texture's space: smooth = sand, rough = mixed; rock pixels are not scored
    assert pred["texture"].pixel_counts["s1_0"][:, :2].sum() == int(((lab == 1) | (lab == 2)).sum())
    _, summaries, _ = score_predictions(pred)
    for name, s in summaries.items():
        assert s.pixel_level, name
        assert 0.0 <= s.pixel_accuracy <= 1.0 and 0.0 <= s.mean_iou <= 1.0
    assert summaries["data"].pixel_accuracy > 0.8 and summaries["data"].mean_iou > 0.6


def test_two_class_pixel_counts_leave_mixed_pixels_out():
    exp = Experiment(mars_protocol(("rock", "sand"), MARS), ExperimentConfig(max_pixels_per_class=2000))
    test = frames(3, 1)
    pred = exp.fit(frames(2, 2)).predict(test)
    lab = test[0].labels
    counts = pred["bayes"].pixel_counts[test[0].id]
    assert counts.shape[1] == 3
    assert counts[:, :2].sum() == int(((lab == 0) | (lab == 1)).sum())
