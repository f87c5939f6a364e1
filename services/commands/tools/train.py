"""``terrain train``: fit the color, texture and range classifiers and the meta/data fusion models, write a bundle."""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import fields, replace
from pathlib import Path

import cv2
from tqdm import tqdm

from pipeline.classify.classifiers import CLASSIFIER_TYPES
from pipeline.classify.terrain_models import SETUPS, TerrainModels
from pipeline.features.frame import FeatureConfig, extract_features
from services.commands.eval.eval_recording import training_frames
from services.io.bundles import save_models
from services.io.frames import FrameStats, read_stereo_frames
from services.io.recording import parse_remaps
from services.runtime.config import RANGE_SETS, TrainSection, load_config

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``terrain train``."""
    p = sub.add_parser(
        "train",
        help="train every classifier on a recording's labelled frames and write a model bundle",
        description="Train the pixel-wise color and texture classifiers, the patch-wise range classifier (20 cm "
        "ground patches) and the meta-classifier and data fusion models on the labelled frames of a recording: its "
        "training segment (marked by `terrain synth`), or all frames with --all. Labels come from the recording's "
        "labels topic, or from --labels DIR holding <stamp_ns>.png class-id images matched by stamp. Writes "
        "bundle.json + arrays.npz (no pickle) with the class names and feature configuration.",
    )
    p.add_argument("recording", type=Path, help="MCAP, ROS 1 .bag or rosbag2 folder")
    p.add_argument("--out", type=Path, help="bundle folder (default: <recording>.models beside it)")
    p.add_argument("--classes", choices=sorted(SETUPS), default="beach", help="class setup (default beach)")
    p.add_argument("--all", action="store_true", help="train on every labelled frame, not the training segment")
    p.add_argument("--labels", type=Path, help="folder of <stamp_ns>.png label images for a recording without them")
    p.add_argument("--remap", action="append", default=[], metavar="FROM=TO", help="topic remapping (repeatable)")
    p.add_argument(
        "--config",
        type=Path,
        default=None,
        metavar="FILE",
        help="pipeline TOML whose [train] section gives the defaults of the five flags below (default: none, the "
        "built-in defaults); a flag given here overrides it",
    )
    p.add_argument(
        "--components",
        type=_positive_int,
        default=None,
        help="Gaussian modes K per class (default: [train] components of --config, else 3)",
    )
    p.add_argument(
        "--range-features",
        choices=RANGE_SETS,
        default=None,
        help="range features: Eq. 13's three (thesis), or with roughness, curvature and height above the local "
        "ground (extended); part of the feature configuration the bundle records (default: [train] range_features "
        "of --config, else thesis)",
    )
    p.add_argument(
        "--classifier",
        choices=("mog", *CLASSIFIER_TYPES),
        default=None,
        help="low-level classifier of every modality: the thesis's MoG, logistic regression, an MLP or boosted "
        "trees (recorded in the bundle; the services use what the bundle holds; default: [train] classifier of "
        "--config, else mog)",
    )
    p.add_argument(
        "--max-pixels",
        type=_positive_int,
        default=None,
        help="training pixels per class (default: [train] max_pixels of --config, else 20000)",
    )
    p.add_argument(
        "--seed", type=_seed, default=None, help="sampling and fit seed (default: [train] seed of --config, else 0)"
    )
    p.set_defaults(func=run)


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _seed(text: str) -> int:
    value = int(text)
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"must be in 0..2**32-1, got {value}")
    return value


_TRAIN_FLAGS = tuple(f.name for f in fields(TrainSection))  # the flags' dests are the [train] keys


def train_settings(args: argparse.Namespace) -> TrainSection:
    """The ``[train]`` section of ``args.config`` (or the defaults) with every flag given on the command line in
    its place; raises ConfigError naming the file and key of a bad value in the config."""
    section = load_config(args.config).train
    given = {name: getattr(args, name) for name in _TRAIN_FLAGS if getattr(args, name, None) is not None}
    return replace(section, **given)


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
    ).fit(features)
    out = args.out or args.recording.with_suffix(".models")
    save_models(models, out, extra={"recording": args.recording.name, "frames": str(len(features))})
    print(
        f"trained {settings.classifier} ({settings.range_features} range features) "
        f"{', '.join(models.modalities_)} + meta + data on {len(features)} labelled frames "
        f"({sum(f.grid.n_patches for f in features)} patches) in {time.perf_counter() - t0:.1f} s; wrote {out}"
    )
    return 0
