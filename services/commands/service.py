"""``terrain service NAME``: run one streaming service as its own process, connected through zenoh.

Processing stages (``features``, ``classify --modality M``, ``fuse --method M ...``, ``map``, ``learn``) share the flags
``--config pipeline.toml``, ``--models DIR`` (the bundle, in place of the config's ``models``), ``--namespace``,
``--zenoh-config FILE``, ``--connect``, ``--mode``, ``--max-messages``, ``--idle-timeout`` and ``--live`` (drop the
oldest queued frame whole when a stage falls behind, its odometry, tf and calibration kept, so the newest frame wins
(``services.runtime.live_inbox``); default: never drop, as lockstep replay
needs). ``replay``, ``record``, ``view``, ``router`` and ``capture`` run
through their own modules (flags: :mod:`services.cli.streaming`).
"""

from __future__ import annotations

import argparse
import logging
import os
from dataclasses import replace

from schemas.topics import LEARNED
from services.io.bundles import read_bundle_info
from services.nodes.stages import NEEDS_CLASSIFIERS, build_node, stream_models
from services.runtime.bus import serve
from services.runtime.bus_flags import bus_options
from services.runtime.composed import ComposedNode
from services.runtime.config import PipelineConfig, load_config
from services.runtime.live_inbox import LIVE_FRAMES
from services.runtime.node import FrameGather, Node

log = logging.getLogger(__name__)


LEARN_FRAMES = 150
"""Frames a live ``learn`` holds (~10 s at 15 frames/s) before the oldest goes: it is off the lockstep path, latency
matters less than the frames it learns from. Its wheel samples wait in zenoh's channels (lossless) whatever this is."""
LIVE_MAX_PENDING = 4
"""Live features: frames waiting for a missing message (right image, pose) before the oldest is given up."""
COMPOSABLE = ("features", "classify", "fuse", "map")
"""Stages ``terrain service compose`` hosts (the learner takes its wheels through zenoh's channels: alone)."""
LIVE_GATHER = 8
"""Live classify/fuse: incomplete frames (an input dropped upstream) kept before the oldest is given up; 256 in
lockstep, where nothing is dropped (in a 60 s overload run fuse grew to 830 MB holding them)."""


def run_stage(args: argparse.Namespace) -> int:
    """Build one processing stage from its flags and the models, then serve it behind zenoh until stopped."""
    config = _stage_config(args, features_stage=args.stage == "features")
    # a stage loads only what it runs: the classifiers (scikit-learn) for classify and fuse, the bundle's info else
    # (the learned head's classifier needs only the class names)
    trained = _trained(args.stage, getattr(args, "modality", None))
    models = stream_models(config) if trained else read_bundle_info(config.models)
    node = build_node(
        args.stage,
        config,
        models,
        modality=getattr(args, "modality", None),
        methods=tuple(args.method) if getattr(args, "method", None) else None,
    )
    if args.live:
        _live_gather(node)
    _warm_kernels(trained=trained, features=args.stage == "features")
    return serve(
        node,
        bus_options(args),
        max_messages=args.max_messages,
        idle_timeout=args.idle_timeout,
        drop_oldest=args.live,
        queue_size=(LEARN_FRAMES if args.stage == "learn" else LIVE_FRAMES) if args.live else 64,
    )


def parse_composed_stage(item: str) -> tuple[str, str | None]:
    """``features``, ``fuse``, ``map`` or ``classify:MODALITY`` as (stage, modality).

    Raises
    ------
    ValueError
        For any other stage (``learn`` takes the wheels through zenoh's channels: it runs alone).
    """
    stage, _, modality = item.partition(":")
    if stage not in COMPOSABLE or (stage == "classify") != bool(modality):
        raise ValueError(f"{item!r}: a composed stage is one of features, classify:MODALITY, fuse, map")
    return stage, modality or None


def run_composed(args: argparse.Namespace) -> int:
    """``terrain service compose STAGE ...``: the stages in one process (:class:`ComposedNode`), served behind
    zenoh until stopped."""
    stages = [parse_composed_stage(item) for item in args.stages]
    config = _stage_config(args, features_stage=any(s == "features" for s, _ in stages))
    trained = any(_trained(s, m) for s, m in stages)
    models = stream_models(config) if trained else read_bundle_info(config.models)
    nodes = [build_node(s, config, models, modality=m) for s, m in stages]
    for node in nodes if args.live else ():
        _live_gather(node)
    _warm_kernels(trained=trained, features=any(s == "features" for s, _ in stages))
    return serve(
        ComposedNode(nodes),
        bus_options(args),
        max_messages=args.max_messages,
        idle_timeout=args.idle_timeout,
        drop_oldest=args.live,
        queue_size=LIVE_FRAMES if args.live else 64,
    )


def _trained(stage: str, modality: str | None) -> bool:
    return stage in NEEDS_CLASSIFIERS and modality != LEARNED


def _stage_config(args: argparse.Namespace, *, features_stage: bool) -> PipelineConfig:
    """The pipeline configuration a stage runs with: ``--config``, ``--models``, and for the features stage
    ``--mono``, ``--no-pose`` and a live source's shorter wait for a frame's missing message."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    config = load_config(args.config)
    if getattr(args, "models", None) is not None:  # --models: this bundle, not the config's
        config = replace(config, models=args.models)
    if getattr(args, "mono", False) or getattr(args, "no_pose", False):
        features = replace(
            config.features,
            mono=config.features.mono or args.mono,
            require_pose=config.features.require_pose and not args.no_pose,
        )
        config = replace(config, features=features)
    if args.live and features_stage:
        # live: a frame missing a message (dropped by a full inbox) is given up after a few newer frames, not
        # after max_pending, so frames do not queue behind it (latency stays bounded)
        config = replace(
            config, features=replace(config.features, max_pending=min(config.features.max_pending, LIVE_MAX_PENDING))
        )
    return config


def _live_gather(node: Node) -> None:
    """A live stage keeps fewer incomplete frames (:data:`LIVE_GATHER`)."""
    gather = getattr(node, "frames", None)
    if isinstance(gather, FrameGather):
        gather.capacity = LIVE_GATHER


def _warm_kernels(*, trained: bool, features: bool) -> None:
    """The numba kernels compiled (or loaded from their cache) before the first frame, where the stage runs them (the
    map and the learned head run none; the learner loads its refit's in ``LearnNode.warm_up``)."""
    if trained or features:
        from pipeline.classify import mog_kernel
        from pipeline.features import kernels

        kernels.warm_up()
        if trained:
            mog_kernel.warm_up()
