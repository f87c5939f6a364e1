"""The synthetic frame every processing stage runs once before serving (:meth:`services.runtime.node.Node.warm_up`)."""

from __future__ import annotations

import logging
import os
import time

import numpy as np

from pipeline.features.frame import FeatureConfig, FrameFeatures, StereoInput, extract_features
from pipeline.sensors.camera import PinholeCamera
from services.runtime.start_status import signal_phase

WARM_SHAPE = (480, 640)  # (H, W): the cameras this project meets; another size warms most of the same code
WARM_DELAY_ENV = "TERRAIN_WARM_UP_DELAY_S"
"""Seconds a warm-up sleeps before it starts (unset: none): a deliberately slow start, with which the tests show
that the supervisor's wait names a slow service and its phase (``services.runtime.launch.wait_ready``)."""
WARMING = "warming up on a synthetic frame"
"""The start phase of a stage running its warm-up (as its ``starting`` health says, ``services.runtime.bus``)."""
_SHIFT_PX = 8  # the right image is the left one shifted: a plane 500 px x 0.1 m / 8 px = 6.25 m ahead


def warm_stereo_frame(shape: tuple[int, int] = WARM_SHAPE) -> StereoInput:
    """A random-textured (fixed seed) stereo pair of a plane within range, so that every stage finds patches."""
    h, w = shape
    scene = np.random.default_rng(0).integers(0, 256, (h, w + _SHIFT_PX, 3), dtype=np.uint8)
    camera = PinholeCamera(width=w, height=h, fx=500.0, fy=500.0, cx=w / 2, cy=h / 2)
    return StereoInput(
        sequence=0,
        stamp_ns=0,
        left=np.ascontiguousarray(scene[:, :w]),
        right=np.ascontiguousarray(scene[:, _SHIFT_PX:]),
        camera=camera,
        baseline=0.1,
        camera_to_world=np.eye(4),
    )


def warm_features(config: FeatureConfig, shape: tuple[int, int] = WARM_SHAPE) -> FrameFeatures:
    """The features of :func:`warm_stereo_frame` under ``config``."""
    signal_phase(WARMING)  # its supervisor's wait sees it, even when the ``starting`` health went unheard
    if delay := float(os.environ.get(WARM_DELAY_ENV) or 0.0):
        logging.getLogger(__name__).warning("warm-up delayed %.1f s (%s)", delay, WARM_DELAY_ENV)
        time.sleep(delay)
    return extract_features(warm_stereo_frame(shape), config)
