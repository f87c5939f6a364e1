"""``terrain service NAME``: run one streaming service as its own process, connected through zenoh.

Processing stages (``features``, ``classify --modality M``, ``fuse --method M ...``, ``map``) share the flags
``--config pipeline.toml``, ``--namespace``, ``--zenoh-config FILE``, ``--connect``, ``--mode``, ``--max-messages``,
``--idle-timeout`` and ``--live`` (drop the oldest queued input when a stage falls behind, so the newest frame wins;
default: never drop, as lockstep replay needs). ``replay``, ``record``, ``view`` and ``router`` are registered here too.
"""

from __future__ import annotations

import argparse
import logging
import os
from dataclasses import replace
from pathlib import Path

from pipeline.features.kernels import warm_up
from services.io.bundles import load_models
from services.nodes.stages import build_node
from services.runtime.bus import serve
from services.runtime.bus_flags import add_bus_arguments, bus_options
from services.runtime.config import load_config
from services.runtime.node import FrameGather

log = logging.getLogger(__name__)


def _stage_parser(sub: argparse._SubParsersAction, name: str, help_text: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help_text, description=help_text)
    p.add_argument("--config", type=Path, help="pipeline.toml (default: the bundled traverse's settings)")
    p.add_argument("--max-messages", type=int, help="stop after this many inputs")
    p.add_argument("--idle-timeout", type=float, help="stop after this many seconds without input")
    p.add_argument("--live", action="store_true", help="live source: drop the oldest queued input when behind")
    add_bus_arguments(p)
    p.set_defaults(func=_run_stage, stage=name)
    return p


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``terrain service`` and its services."""
    p = sub.add_parser(
        "service",
        help="run one streaming service (features, classify, fuse, map, replay, record, view, router)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    services = p.add_subparsers(dest="service", metavar="NAME", required=True)
    fp = _stage_parser(services, "features", "stereo pairing, disparity, points, color/texture/range patch features")
    fp.add_argument("--mono", action="store_true", help="no right camera: image-block patches, no range")
    fp.add_argument("--no-pose", action="store_true", help="do not wait for odometry and tf_static (no map)")
    c = _stage_parser(services, "classify", "one low-level classifier on each frame's patches")
    c.add_argument("--modality", required=True, choices=("color", "texture", "range"))
    f = _stage_parser(services, "fuse", "Bayesian, meta-classifier and/or data fusion")
    f.add_argument("--method", nargs="+", choices=("bayes", "meta", "data"), help="default: [fuse] methods")
    _stage_parser(services, "map", "successive-frame fusion into a grid map (GridMap, OccupancyGrid, FrameDone)")
    from services.nodes import capture, record, replay, view
    from services.runtime import router  # noqa: PLC0415 - rerun is a heavy import

    for module in (replay, record, router, capture):
        module.add_parser(services)
    v = services.add_parser(
        "view",
        help="the Rerun sink: every stage on the frame timeline",
        description=view.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    view.add_arguments(v)
    add_bus_arguments(v, connect_flag="--zenoh-connect")
    v.set_defaults(func=lambda a: view.main(a, bus_options(a)))


LIVE_QUEUE = 16
"""Inbox of a live stage (messages): when it is full the oldest is dropped; a few frames' worth, so queueing adds at
most a few frame periods of latency."""
LIVE_MAX_PENDING = 4
"""Live features: frames waiting for a missing message (right image, pose) before the oldest is given up."""
LIVE_GATHER = 8
"""Live classify/fuse: incomplete frames (an input dropped upstream) kept before the oldest is given up; 256 in
lockstep, where nothing is dropped (in a 60 s overload run fuse grew to 830 MB holding them)."""


def _run_stage(args: argparse.Namespace) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    config = load_config(args.config)
    if getattr(args, "mono", False) or getattr(args, "no_pose", False):
        features = replace(
            config.features,
            mono=config.features.mono or args.mono,
            require_pose=config.features.require_pose and not args.no_pose,
        )
        config = replace(config, features=features)
    if args.live and args.stage == "features":
        # live: a frame missing a message (dropped by a full inbox) is given up after a few newer frames, not
        # after max_pending, so frames do not queue behind it (latency stays bounded)
        config = replace(config, features=replace(config.features, max_pending=min(config.features.max_pending,
                                                                                  LIVE_MAX_PENDING)))
    models = load_models(config.models)
    node = build_node(
        args.stage,
        config,
        models,
        modality=getattr(args, "modality", None),
        methods=tuple(args.method) if getattr(args, "method", None) else None,
    )
    gather = getattr(node, "frames", None)
    if args.live and isinstance(gather, FrameGather):
        gather.capacity = LIVE_GATHER
    warm_up()  # numba kernels compiled before the first frame, not during it
    return serve(
        node,
        bus_options(args),
        max_messages=args.max_messages,
        idle_timeout=args.idle_timeout,
        drop_oldest=args.live,
        queue_size=LIVE_QUEUE if args.live else 64,
    )
