"""Model bundles: train on real (mono) crops, save, load, same answers; mismatched or corrupt bundles are refused."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.classes import BEACH, MARS
from pipeline.classify.terrain_models import MARS_SETUP, TerrainModels
from pipeline.features.frame import FeatureConfig, extract_features
from services.io import datasets
from services.io.bundles import BundleError, load_models, save_models
from services.io.frames import read_stereo_frames
from services.io.importers import import_labelled


@pytest.fixture(scope="module")
def crops_recording(tmp_path_factory):
    from tests.conftest import TEST_DATA

    images = datasets.load_marsscapes(TEST_DATA / "marsscapes_crops")
    path = tmp_path_factory.mktemp("rec") / "crops.mcap"
    assert import_labelled(images, path, dataset="marsscapes", namespace="rover") == 8
    return path


@pytest.fixture(scope="module")
def trained(crops_recording):
    frames = list(read_stereo_frames(crops_recording))
    feats = [extract_features(f) for f in frames]
    models = TerrainModels(MARS_SETUP, n_components=2, max_pixels_per_class=2000).fit(feats[:6])
    return models, feats


def test_mono_frames_from_an_import(crops_recording):
    frames = list(read_stereo_frames(crops_recording))
    assert [f.sequence for f in frames] == list(range(8))
    assert all(f.right is None and f.labels is not None for f in frames)
    assert frames[0].left.shape == (96, 192, 3)
    feats = extract_features(frames[0])
    assert not feats.has_range and np.isnan(feats.patch_range).all()
    assert feats.grid.kind == "block" and feats.grid.n_patches == 6 * 12


def test_mono_models_have_no_range_and_classify(trained):
    models, feats = trained
    assert models.modalities_ == ("color", "texture")
    out = models.classify(feats[7])
    n = feats[7].grid.n_patches
    assert out.fused["bayes"].shape == (n, 3)
    ok = np.isfinite(out.fused["bayes"]).all(1)
    np.testing.assert_allclose(out.fused["bayes"][ok].sum(1), 1.0, atol=1e-9)
    assert (out.missing & 4).all()  # range (bit 2) missing on every patch of a mono frame
    assert ((out.confidence["meta"] >= 0) & (out.confidence["meta"] <= 1)).all()


def test_bundle_round_trip_gives_identical_results(trained, tmp_path):
    models, feats = trained
    save_models(models, tmp_path / "b")
    state = json.loads((tmp_path / "b" / "bundle.json").read_text())
    assert state["format"] == "terrain-fusion-models" and state["classifier_type"] == "mog"
    assert state["setup"]["classes"] == ["rock", "sand", "mixed"]
    loaded = load_models(tmp_path / "b", feature_config=FeatureConfig(), classes=MARS)
    a, b = models.classify(feats[6]), loaded.classify(feats[6])
    for method in ("bayes", "meta", "data"):
        np.testing.assert_allclose(a.fused[method], b.fused[method], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(a.confidence[method], b.confidence[method], atol=1e-12)


def test_bundle_refusals(trained, tmp_path):
    models, _ = trained
    folder = save_models(models, tmp_path / "b")
    with pytest.raises(BundleError, match="feature configuration.*cell_size"):
        load_models(folder, feature_config=FeatureConfig(cell_size=0.25))
    with pytest.raises(BundleError, match="classes"):
        load_models(folder, classes=BEACH)
    state = json.loads((folder / "bundle.json").read_text())
    (folder / "bundle.json").write_text(json.dumps({**state, "classifier_type": "svm"}))
    with pytest.raises(BundleError, match="classifier type 'svm'"):
        load_models(folder)
    (folder / "bundle.json").write_text(json.dumps({**state, "version": 99}))
    with pytest.raises(BundleError, match="version 99"):
        load_models(folder)
    (folder / "bundle.json").write_text(json.dumps(state))
    (folder / "arrays.npz").write_bytes(b"not a zip file")
    with pytest.raises(BundleError, match="corrupt"):
        load_models(folder)
    with pytest.raises(BundleError, match="missing bundle.json"):
        load_models(tmp_path / "nowhere")


@pytest.mark.parametrize("kind", ["logistic", "mlp"])
def test_other_low_level_classifiers_train_save_and_load_without_pickle(crops_recording, tmp_path, kind):
    frames = list(read_stereo_frames(crops_recording))
    feats = [extract_features(f) for f in frames]
    models = TerrainModels(MARS_SETUP, max_pixels_per_class=1500, classifier=kind).fit(feats[:6])
    save_models(models, tmp_path / kind)
    bundle = json.loads((tmp_path / kind / "bundle.json").read_text())
    assert bundle["classifier_type"] == kind
    assert {m["type"] for m in bundle["modalities"].values()} == {kind}
    loaded = load_models(tmp_path / kind, feature_config=FeatureConfig(), classes=MARS)
    assert loaded.classifier == kind
    a, b = models.classify(feats[7]), loaded.classify(feats[7])
    for method in ("bayes", "meta", "data"):
        np.testing.assert_array_equal(a.fused[method], b.fused[method])
    for name in ("color", "texture"):
        np.testing.assert_array_equal(a.modality[name], b.modality[name])
        conf = a.modality_confidence[name]
        assert ((conf >= 0) & (conf <= 1)).all()  # the rank of ln max posterior among the training scores


def test_an_unknown_classifier_type_is_refused(trained, tmp_path):
    models, _ = trained
    save_models(models, tmp_path / "b")
    bundle = json.loads((tmp_path / "b" / "bundle.json").read_text())
    bundle["classifier_type"] = "svm"
    (tmp_path / "b" / "bundle.json").write_text(json.dumps(bundle))
    with pytest.raises(BundleError, match="classifier type 'svm'"):
        load_models(tmp_path / "b")
    with pytest.raises(ValueError, match="classifier must be"):
        TerrainModels(MARS_SETUP, classifier="svm")


def test_bundle_info_is_read_without_the_classifiers(tmp_path):
    """``features`` and ``map`` start from bundle.json alone; the info agrees with the loaded models."""
    from services.io.bundles import BundleInfo, read_bundle_info
    from services.runtime.paths import REPO_ROOT

    folder = REPO_ROOT / "recordings" / "beach.models"
    info = read_bundle_info(folder)
    models = load_models(folder)
    of_models = BundleInfo.of(models)
    assert (info.class_names, info.modalities) == (of_models.class_names, of_models.modalities)
    assert info.feature_config() == of_models.feature_config() == models.feature_config and info.cell_size == 0.2
    assert info.class_names == ("rock", "sand", "grass") and info.modalities == ("color", "texture", "range")
    (tmp_path / "bundle.json").write_text('{"feature_config": {}}')
    with pytest.raises(BundleError, match="corrupt or incomplete: KeyError"):
        read_bundle_info(tmp_path)


def test_the_color_model_says_whether_it_learned_from_gray_images():
    import numpy as np

    from services.io.bundles import load_models
    from services.runtime.config import load_config

    models = load_models(load_config(None).models)
    assert models.color_trained_on_gray() is False  # the traverse's sand, rock and grass colours
    models.classifiers_["color"].feature_mean_ = np.array([0.4, 0.4, 0.4])
    assert models.color_trained_on_gray() is True
    del models.classifiers_["color"].feature_mean_
    assert models.color_trained_on_gray() is None  # a classifier that keeps no mean does not say
