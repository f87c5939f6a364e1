"""The bundled traverse and its models (recordings/): what the demo and the tests replay."""

from __future__ import annotations

import hashlib
import json
from itertools import islice
from pathlib import Path

import pytest

from pipeline.classes import BEACH, UNKNOWN
from pipeline.features.frame import FeatureConfig, extract_features, patch_truth
from services.commands.tools.synth import load_config, synthesize, writes_wheels
from services.io.bundles import load_models
from services.io.frames import FrameStats, read_stereo_frames

RECORDINGS = Path(__file__).resolve().parent.parent / "recordings"
BEACH_MCAP = RECORDINGS / "beach.mcap"


def test_bundled_traverse_size_frames_and_training_segment():
    assert BEACH_MCAP.stat().st_size <= 20_000_000
    stats = FrameStats()
    first = list(islice(read_stereo_frames(BEACH_MCAP, stats=stats), 2))
    meta = stats.metadata["terrain_traverse"]
    assert int(meta["frame_count"]) >= 60 and int(meta["training_frames"]) == 20
    assert first[0].left.shape == (480, 640, 3) and first[0].right is not None
    assert json.loads(meta["config"])["seed"] == 7


def test_bundled_models_match_and_classify_a_test_frame():
    models = load_models(RECORDINGS / "beach.models", feature_config=FeatureConfig(), classes=BEACH)
    frame = next(f for f in read_stereo_frames(BEACH_MCAP) if f.sequence == 30)
    feats = extract_features(frame, models.feature_config)
    truth = patch_truth(feats, n_classes=3)
    out = models.classify(feats)
    known = truth != UNKNOWN
    for method in ("meta", "data"):
        assert (out.labels(method)[known] == truth[known]).mean() > 0.8, method


@pytest.mark.slow
def test_bundled_traverse_regenerates_byte_for_byte(tmp_path):
    out = tmp_path / "beach.mcap"
    toml = RECORDINGS / "beach.toml"
    synthesize(load_config(toml), out, progress=False, wheels=writes_wheels(toml))
    assert hashlib.sha256(out.read_bytes()).hexdigest() == hashlib.sha256(BEACH_MCAP.read_bytes()).hexdigest()
