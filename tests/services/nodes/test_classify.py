"""The classify stage's color and texture on real frames (the bundled beach recording and models): its patch
posteriors, confidence, HDV means and pixel labels against the reference evaluation (every pixel's posteriors by the
pixel kernel, then their patch means), with and without a listener of the class images: the labels identical."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from pipeline.classify.confidence import density_confidence
from pipeline.classify.mog_kernel import mixture_posteriors
from pipeline.features.color import color_features, intensity
from pipeline.features.patches import patch_mean, patch_mean_of_rows
from pipeline.features.texture import texture_features
from schemas import topics as T
from schemas.images import image_array
from services.io.bundles import load_models
from services.io.messages import classes_from_msg, features_from_msg
from services.nodes.features import decode_rectified
from services.nodes.replay import recording_envelopes
from services.nodes.stages import build_node
from services.runtime.config import PipelineConfig
from services.runtime.node import collect

REPO_ROOT = Path(__file__).resolve().parents[3]
FRAMES = 2


@pytest.fixture(scope="module")
def beach():
    """The beach models and the first frames' classify inputs (the features stage's rectified left image and
    ``PatchFeatures``), each with the camera's own left image (the reference decodes and rectifies that)."""
    config = PipelineConfig(models=REPO_ROOT / "recordings" / "beach.models")
    models = load_models(config.models)
    features = build_node("features", config, models)
    assert set(build_node("classify", config, models, modality="color").inputs) == {T.FEATURES, T.FEATURES_IMAGE}
    frames = []
    for envs in recording_envelopes(REPO_ROOT / "recordings" / "beach.mcap"):
        made = {e.topic: e for e in collect(features, [e for e in envs if e.topic in features.inputs])}
        camera = next(e for e in envs if e.topic == T.LEFT_IMAGE_COMPRESSED)
        frames.append({"camera": camera, "inputs": [made[T.FEATURES_IMAGE], made[T.FEATURES]]})
        if len(frames) == FRAMES:
            break
    return config, models, frames


def _reference(models, modality, frame):
    """Patch posteriors, confidence, pixel labels and (texture) HDV means the reference way, from the camera's JPEG
    decoded and rectified here."""
    data = frame["inputs"][-1].parsed(features_from_msg)
    left = decode_rectified(frame["camera"], data.camera_info)
    config = models.feature_config
    if modality == "color":
        image = color_features(left)
    else:
        image = texture_features(intensity(left), levels=config.texture_levels, windows=config.texture_windows)
    rows = mixture_posteriors(image.reshape(-1, 3), *models.evaluators_[modality].kernel_args)
    means = patch_mean_of_rows(rows, data.grid)
    labels = np.argmax(rows[:, :-1], axis=1).reshape(data.grid.shape)
    hdv = patch_mean(image, data.grid) if modality == "texture" else None
    return means[:, :-1], density_confidence(means[:, -1], models.reference_[modality]), labels, hdv


def test_the_features_stage_sends_the_left_image_the_camera_gave_decoded(beach):
    """What the pixel stages read in place of the camera's JPEG: that JPEG decoded (and rectified), pixel for pixel."""
    _, _, frames = beach
    for frame in frames:
        data = frame["inputs"][-1].parsed(features_from_msg)
        image = frame["inputs"][0].decode()
        assert (image.encoding, image.height, image.width) == ("rgb8", *data.grid.ids.shape)
        np.testing.assert_array_equal(image_array(image), decode_rectified(frame["camera"], data.camera_info))


@pytest.mark.parametrize("modality", ["color", "texture"])
@pytest.mark.parametrize("listening", [(), ("image",), ("posteriors",)])
def test_color_and_texture_equal_the_reference_on_real_frames(beach, modality, listening):
    config, models, frames = beach
    node = build_node("classify", config, models, modality=modality)
    topics = {"image": T.CLASS_IMAGE[modality], "posteriors": T.CLASS_POSTERIORS[modality]}
    node.listened = {topics[t] for t in listening}.__contains__
    n_ref = len(models.reference_[modality])
    for frame in frames:
        out = [e for env in frame["inputs"] for e in node.handle(env)]
        post, conf, labels, hdv = _reference(models, modality, frame)
        classes = classes_from_msg(next(e for e in out if e.topic == T.CLASS[modality]).decode())
        np.testing.assert_allclose(classes.posteriors, post, atol=1e-7)  # float32 in the message
        np.testing.assert_array_equal(classes.labels, np.argmax(post, axis=1))
        assert np.abs(classes.confidence - conf).max() <= 2.0 / n_ref  # a rank: ln f within rounding, a step at most
        if modality == "texture":
            np.testing.assert_allclose(classes.feature_means, hdv, rtol=1e-6, atol=1e-9)
        images = {e.topic: e.decode() for e in out if e.topic in topics.values()}
        assert set(images) == {topics[t] for t in listening}
        for topic, msg in images.items():
            got = image_array(msg.labels)
            assert got.dtype == np.uint8 and got.shape == labels.shape
            np.testing.assert_array_equal(got, labels)
            if topic == topics["posteriors"]:
                probabilities = image_array(msg.probabilities)
                np.testing.assert_array_equal(got, np.argmax(probabilities, axis=2))
            else:
                assert msg.probabilities.width == 0


@pytest.mark.parametrize("name", ["ros2_mcap_raw_plumb_bob", "ros2_mcap_raw_rational_polynomial"])
def test_a_raw_distorted_cameras_left_image_reaches_the_classifiers_rectified(corpus_recordings, name):
    """A stereo driver's raw ``image_raw`` with its camera_info (tests/services/corpus.py): the features stage's
    image is the raw one rectified as the classifiers rectified it themselves before (``decode_rectified`` with the
    calibration ``PatchFeatures`` carry), pixel for pixel, and unlike the raw image."""
    config = PipelineConfig(models=REPO_ROOT / "recordings" / "beach.models")
    features = build_node("features", config, load_models(config.models))
    checked = 0
    for envs in recording_envelopes(corpus_recordings(name)):
        made = {e.topic: e for e in collect(features, [e for e in envs if e.topic in features.inputs])}
        if T.FEATURES not in made:
            continue
        data = made[T.FEATURES].parsed(features_from_msg)
        raw = next(e for e in envs if e.topic == T.LEFT_IMAGE)
        got = image_array(made[T.FEATURES_IMAGE].decode())
        np.testing.assert_array_equal(got, decode_rectified(raw, data.camera_info))
        assert np.abs(got.astype(int) - image_array(raw.decode()).astype(int)).mean() > 3
        checked += 1
    assert checked >= 2
