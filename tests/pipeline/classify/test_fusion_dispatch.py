"""Tests of pipeline.classify.fusion_dispatch: each method against its fusion model called directly."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.classify.class_setup import BEACH_SETUP
from pipeline.classify.confidence import product_confidence
from pipeline.classify.fusion import bayes_fuse, missing_modalities
from pipeline.classify.fusion_dispatch import data_modalities, fuse, fuse_methods, patch_features
from pipeline.classify.terrain_models import TerrainModels
from tests.pipeline.classify.test_block_model import mono_frames


@pytest.fixture(scope="module")
def frame_inputs():
    rng = np.random.default_rng(5)
    models = TerrainModels(BEACH_SETUP, n_components=2, max_pixels_per_class=1000).fit(mono_frames(rng, 3))
    f = mono_frames(rng, 1)[0]
    posts, conf, _ = models.modality_posteriors(f)
    feats = {k: patch_features(f, k) for k in ("color", "texture", "range")}
    kwargs = {
        "table": BEACH_SETUP.table,
        "class_names": {m.name: m.classes for m in BEACH_SETUP.modalities},
        "modalities": models.modalities_,
        "meta": models.meta_,
        "data": models.data_,
    }
    return models, f, posts, conf, feats, kwargs


def test_each_method_is_its_fusion_model(frame_inputs):
    models, f, posts, conf, feats, kw = frame_inputs
    n = f.grid.n_patches
    post, c, missing = fuse("bayes", posts, conf, feats, n, **kw)
    expected = bayes_fuse(posts, kw["table"], kw["class_names"], n_patches=n)
    np.testing.assert_array_equal(post, expected.posteriors)
    np.testing.assert_array_equal(missing, expected.missing)
    np.testing.assert_array_equal(c, product_confidence(np.column_stack([conf["color"], conf["texture"]])))
    meta = fuse("meta", posts, conf, feats, n, **kw)
    for got, want in zip(meta[:2], models.meta_.predict_proba_and_confidence(posts), strict=True):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(meta[2], missing_modalities(posts, kw["table"].modalities, n))
    data = fuse("data", posts, conf, feats, n, **kw)
    want = models.data_.predict_proba_and_confidence({k: feats[k] for k in ("color", "texture")})
    np.testing.assert_array_equal(data[0], want[0])


def test_posteriors_of_modalities_not_trained_are_ignored_and_unknown_methods_refused(frame_inputs):
    _, f, posts, conf, feats, kw = frame_inputs
    n = f.grid.n_patches
    extra = {**posts, "range": np.full((n, 2), 0.5)}  # no range classifier: not fused
    without = fuse("bayes", posts, conf, feats, n, **kw)[0]
    np.testing.assert_array_equal(fuse("bayes", extra, conf, feats, n, **kw)[0], without)
    with pytest.raises(ValueError, match="unknown fusion method 'vote'"):
        fuse("vote", posts, conf, feats, n, **kw)
    assert data_modalities(("color", "range", "block")) == ("color", "range")


def test_every_method_at_once_is_each_method_on_its_own(frame_inputs):
    """fuse_methods (the stream's call: posteriors validated once, the missing mask made once) gives what fuse gives
    for each method, in any order, and leaves its inputs as they were."""
    _, f, posts, conf, feats, kw = frame_inputs
    n = f.grid.n_patches
    given = {k: v.copy() for k, v in posts.items()}
    together = fuse_methods(("data", "bayes", "meta"), posts, conf, feats, n, **kw)
    assert list(together) == ["data", "bayes", "meta"]
    for method, got in together.items():
        for a, b in zip(got, fuse(method, posts, conf, feats, n, **kw), strict=True):
            np.testing.assert_array_equal(a, b)
    for k, v in posts.items():
        np.testing.assert_array_equal(v, given[k])
    assert list(fuse_methods(("meta",), posts, conf, feats, n, **kw)) == ["meta"]
    with pytest.raises(ValueError, match="unknown fusion method 'vote'"):
        fuse_methods(("bayes", "vote"), posts, conf, feats, n, **kw)
    bad = {**posts, "color": np.full_like(posts["color"], 0.6)}
    with pytest.raises(ValueError, match=r"posteriors\['color'\]"):
        fuse_methods(("meta",), bad, conf, feats, n, **kw)
