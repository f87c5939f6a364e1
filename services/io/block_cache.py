"""On-disk cache of base block features (``.terrain-work/block_features/``), keyed by image content and config."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np

from pipeline.evaluation.block_experiment import FeatureFn
from pipeline.evaluation.experiment import LabelledFrame
from pipeline.features.blocks import BlockFeatureConfig, block_features
from services.runtime.paths import work_dir

log = logging.getLogger(__name__)


def cache_dir() -> Path:
    """The cache folder, created if missing."""
    path = work_dir() / "block_features"
    path.mkdir(parents=True, exist_ok=True)
    return path


def image_key(image: np.ndarray, config: BlockFeatureConfig) -> str:
    """SHA-1 of the image's shape, dtype and bytes plus the feature configuration's key."""
    h = hashlib.sha1(f"{image.shape}{image.dtype}{config.key()}".encode())
    h.update(np.ascontiguousarray(image).data)
    return h.hexdigest()[:20]


def cached_features(config: BlockFeatureConfig | None = None, *, folder: Path | None = None) -> FeatureFn:
    """A :data:`pipeline.evaluation.block_experiment.FeatureFn` computing block features once per image and config.

    Parameters
    ----------
    config : BlockFeatureConfig, optional
    folder : Path, optional
        Cache folder (default :func:`cache_dir`); None-able for tests.
    """
    cfg = config or BlockFeatureConfig()
    where = folder or cache_dir()

    def features_of(frame: LabelledFrame) -> tuple[np.ndarray, list[str]]:
        path = where / f"{image_key(frame.image, cfg)}.npz"
        if path.is_file():
            with np.load(path, allow_pickle=False) as z:
                return z["features"], [str(n) for n in z["names"]]
        feats, names = block_features(frame.image, cfg)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, features=feats, names=np.asarray(names))
        tmp.replace(path)
        log.info("block features of %s: %s, cached in %s", frame.id, feats.shape, path.name)
        return feats, names

    return features_of
