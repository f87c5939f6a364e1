"""``terrain train``: fit the color, texture, range (and block) classifiers and the fusion models, write a bundle."""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import fields, replace
from pathlib import Path

import cv2
from tqdm import tqdm

from pipeline.classify.block_model import BlockModelConfig
from pipeline.classify.terrain_models import SETUPS, TerrainModels
from pipeline.features.frame import FeatureConfig, extract_features
from services.commands.eval.block_methods import CATALOGUE
from services.commands.eval.eval_recording import training_frames
from services.io.bundles import save_models
from services.io.frames import FrameStats, read_stereo_frames
from services.io.recording import parse_remaps
from services.runtime.config import TrainSection, load_config

log = logging.getLogger(__name__)


_TRAIN_FLAGS = tuple(f.name for f in fields(TrainSection))  # the flags' dests are the [train] keys


def train_settings(args: argparse.Namespace) -> TrainSection:
    """The ``[train]`` section of ``args.config`` (or the defaults) with every flag given on the command line in
    its place; raises ConfigError naming the file and key of a bad value in the config."""
    section = load_config(args.config).train
    given = {name: getattr(args, name) for name in _TRAIN_FLAGS if getattr(args, name, None) is not None}
    return replace(section, **given)


def live_block_config(name: str) -> BlockModelConfig:
    """The block method ``name`` of ``terrain eval``'s catalogue as a model the stream can run; refuses a method
    that needs more than one frame's block features and one classifier (the CNN, averages, auto-context,
    smoothing, scale augmentation, shifted copies)."""
    if name not in CATALOGUE:
        raise ValueError(f"--block {name!r}: not a block method; choose from {', '.join(CATALOGUE)}")
    m = CATALOGUE[name]
    if m.classifier in ("cnn", "average") or m.stack_sizes or m.smooth_beta or m.train_scales or m.train_shift:
        raise ValueError(f"--block {name!r}: the stream runs only block-feature methods with one classifier "
                         "(no cnn, average, autoctx, smooth or scale augmentation), e.g. lr_ctx or mlp_ctx")
    return m.live()


def _labels_from_folder(folder: Path, stamp_ns: int):
    path = folder / f"{stamp_ns}.png"
    if not path.is_file():
        return None
    labels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if labels is None or labels.ndim != 2:
        raise ValueError(f"{path}: not a single-channel label image")
    return labels


def run(args: argparse.Namespace) -> int:
    """Collect the training frames' features, fit, save."""
    t0 = time.perf_counter()
    settings = train_settings(args)
    block = live_block_config(settings.block) if settings.block else None  # a bad name is refused before the work
    log.info("training with %s", settings)
    config = FeatureConfig(range_set=settings.range_features)
    stats = FrameStats()
    features = []
    limit = None
    for frame in tqdm(
        read_stereo_frames(args.recording, remap=parse_remaps(args.remap) or None, stats=stats),
        desc="features",
        unit="frame",
        leave=False,
    ):
        if limit is None:
            limit = 0 if args.all else training_frames(stats.metadata)
            if limit == 0 and not args.all:
                raise ValueError(f"{args.recording} marks no training segment; pass --all to train on every frame")
        if limit and frame.sequence >= limit:
            break
        if args.labels is not None:
            frame = replace(frame, labels=_labels_from_folder(args.labels, frame.stamp_ns))
        if frame.labels is not None:
            features.append(extract_features(frame, config))
    if not features:
        raise ValueError(f"{args.recording}: no labelled frames to train on")
    models = TerrainModels(
        SETUPS[args.classes],
        config,
        n_components=settings.components,
        max_pixels_per_class=settings.max_pixels,
        seed=settings.seed,
        classifier=settings.classifier,
        block=block,
    ).fit(features)
    out = args.out or args.recording.with_suffix(".models")
    save_models(models, out, extra={"recording": args.recording.name, "frames": str(len(features))})
    trained = ", ".join(f"block ({block.name})" if m == "block" else m for m in models.modalities_)
    print(
        f"trained {settings.classifier} ({settings.range_features} range features) "
        f"{trained} + meta + data on {len(features)} labelled frames "
        f"({sum(f.grid.n_patches for f in features)} patches) in {time.perf_counter() - t0:.1f} s; wrote {out}"
    )
    return 0
