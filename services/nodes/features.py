"""``features`` service: stereo pairing by stamp, disparity, points, color/texture/range patch features.

Inputs: left/right images (raw or compressed), camera_info, odometry or ``/tf``, ``tf_static``, assembled into frames
by :class:`services.io.frames.FrameAssembler`, as training and evaluation read a recording. A left image is paired
with the right image whose stamp is within the tolerance; images that never pair are counted (``unpaired``) and
reported on diagnostics, never silently lost. A frame waits for its camera_info and (unless ``require_pose`` is off)
the rover pose up to its stamp and the camera's ``tf_static`` mount: zenoh orders messages per key, not across keys.
A frame the stage refuses (never paired, no pose, bad input), or that has waited ``max_wait_s`` with no input coming,
ends with a ``FrameDone`` (``ok = false``, stage ``features``, the reason), so lockstep replay moves on. An image
larger than ``[features] max_image_pixels`` is refused from its header before it is decoded (``too_large: 6000x4000
= 24.0 MP > [features] max_image_pixels 3.0 MP``, counted ``dropped.too_large``). For a
recording without a right camera the service runs in mono mode (``mono``): image-block patches, range absent
(``has_range = false`` downstream). Output: ``PatchFeatures`` on ``terrain/features``, plus, each only when listened
to, the left image as decoded and rectified here (``terrain/features/image_rect_color``, rgb8: the colour, texture
and block stages take it instead of decoding the camera's image again), disparity (``stereo/disparity``) and a
decimated point cloud (``stereo/points2``) for the viewer.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import InitVar, dataclass, field
from typing import Any

import numpy as np

from pipeline.features.color import is_gray
from pipeline.features.frame import FeatureConfig, StereoInput, extract_features
from schemas import codec
from schemas import topics as T
from schemas.errors import SchemaError
from schemas.images import image_msg, pointcloud_msg
from services.io.bundles import BundleInfo
from services.io.frame_groups import RECTIFIED
from services.io.frames import (
    LEFT,
    MISMATCHED,
    RIGHT,
    Assembled,
    FrameAssembler,
    FramePolicy,
    Refusal,
    camera_image,
)
from services.io.messages import features_msg
from services.io.rectification import rectifier_of
from services.runtime.config import FeaturesSection
from services.runtime.node import Envelope, Node, NodeStats, SeenSequences, frame_done_msg, out

log = logging.getLogger(__name__)

WAIT_REPORTED = NodeStats.WAITING_WARN  # frames queued for calibration/pose before diagnostics say what they wait for
CLOUD_STEP = 4  # every 4th pixel in each direction goes into the viewer's point cloud


def decode_image(env: Envelope) -> np.ndarray:
    """RGB (H, W, 3) uint8 of an Image or CompressedImage envelope (gray is repeated into three bands)."""
    return camera_image(env.decode(), env.typename, env.topic)


def decode_rectified(env: Envelope, camera_info: Any | None) -> np.ndarray:
    """The left image of an envelope as frame assembly gave it to the features: :func:`decode_image`, rectified
    with ``camera_info``'s cached rectifier (:func:`services.io.rectification.rectifier_of`), so that it lines up
    with the frame's ``PatchFeatures.patch_ids``. Unchanged when ``camera_info`` is None (a message without one),
    already rectified, or the image came on an ``image_rect`` topic.

    Raises
    ------
    schemas.errors.SchemaError, ValueError
        For an image that cannot be decoded, a calibration that cannot rectify (``Unrectifiable``) or an image of
        another size than the calibration's.
    """
    image = decode_image(env)
    if camera_info is None or env.topic in RECTIFIED:
        return image
    rectifier = rectifier_of(camera_info, topic=T.LEFT_CAMERA_INFO)
    return image if rectifier is None else rectifier.rectify(image)


def serving_policy(section: FeaturesSection) -> FramePolicy:
    """The frame policy of a ``[features]`` section: stereo pairing within ``sync_tolerance_ms``, at most
    ``max_pending`` frames waiting, each at most ``max_wait_s`` while no input comes, (``require_pose``) frames
    wait for their pose and mount, and are refused without them, and images beyond ``max_image_pixels`` are refused
    before they are decoded (``too_large``)."""
    return FramePolicy(
        stereo=not section.mono,
        tolerance_ns=int(section.sync_tolerance_ms * 1e6),
        max_pending=section.max_pending,
        wait_for_pose=section.require_pose,
        wait_for_mount=section.require_pose,
        require_pose=section.require_pose,
        max_gap_ns=int(section.max_pose_gap_ms * 1e6),
        max_extrapolation_ns=int(section.max_extrapolation_ms * 1e6),
        max_wait_s=section.max_wait_s,
        max_image_pixels=section.max_image_pixels,
    )


def disparity_msg(disparity: np.ndarray, camera, baseline: float, stamp_ns: int, frame_id: str) -> object:
    """``stereo_msgs/DisparityImage`` (32FC1, invalid = −1 below min_disparity) with f and T for depth = f T / d."""
    d = np.where(np.isfinite(disparity), disparity, -1.0).astype(np.float32)
    valid = d[d > 0]
    return codec.make(
        "stereo_msgs/msg/DisparityImage",
        header=codec.header(stamp_ns, frame_id),
        image=image_msg(d, stamp_ns=stamp_ns, frame_id=frame_id),
        f=float(camera.fx),
        t=float(baseline),
        min_disparity=float(valid.min()) if valid.size else 0.0,
        max_disparity=float(valid.max()) if valid.size else 0.0,
        delta_d=1.0 / 16.0,
    )


@dataclass
class FeaturesNode(Node):
    """Assembles stereo frames (:class:`~services.io.frames.FrameAssembler`, with ``policy``) and extracts each
    frame's features."""

    config: FeatureConfig = field(default_factory=FeatureConfig)
    policy: InitVar[FramePolicy | None] = None
    publish_clouds: bool = True
    bundle: BundleInfo | None = None  # what the models were trained on: a frame unlike it is named once
    #: Whether this stage computes the texture patch means (Eq. 23); False when the stream runs a texture classifier,
    #: which computes the HDV pixel features anyway and sends their means (``PatchClasses.feature_means``)
    texture_means: bool = True

    name = "features"
    inputs = (*LEFT, *RIGHT, T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO, T.ODOM, T.TF, T.TF_STATIC)
    outputs = (T.FEATURES, T.PATCH_FEATURES, T.DONE)
    optional_outputs = (T.FEATURES_IMAGE, T.DISPARITY, T.POINTS)

    def __post_init__(self, policy: FramePolicy | None) -> None:
        super().__init__()
        self.frames = FrameAssembler(policy or serving_policy(FeaturesSection()))
        self.done = SeenSequences()
        self.ended: list[Envelope] = []  # FrameDones of the frames refused since the last handle/idle
        self.mismatches: set[str] = set()  # how frames differed from the models' training input, said once each

    def new_source(self) -> None:
        """A new source session: its frames, poses and calibration start afresh."""
        self.frames = FrameAssembler(self.frames.policy)
        self.done = SeenSequences()

    def warm_up(self) -> None:
        """Extract the features of :func:`~services.nodes.warm.warm_stereo_frame` once (the matcher's buffers, the
        compiled kernels' first calls)."""
        from services.nodes.warm import warm_features  # warm imports this module's neighbours

        warm_features(self.config)

    @property
    def unpaired(self) -> int:
        """Images that never made a frame."""
        return self.frames.stats.unpaired

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """Take one input; bad ones raise ``SchemaError``/``ValueError`` naming topic and field, and are not kept (a
        bad left image also ends its frame with a FrameDone, as lockstep needs)."""
        try:
            return self._outputs(self.assemble(env))
        except (SchemaError, ValueError) as exc:
            if env.topic not in LEFT:
                raise
            self._bad_frame(
                env.sequence, 0, str(exc) if env.topic in str(exc) else f"{env.topic}: {exc}", env.source_time
            )
            return self._outputs([])

    def idle(self) -> Iterable[Envelope]:
        """No input for a while: end the frames that have waited ``max_wait_s`` (refused, naming what they wait
        for; in lockstep nothing else would come)."""
        return self._outputs(self._new_frames(self.frames.expire()))

    def _outputs(self, frames: list[Assembled]) -> list[Envelope]:
        """The features of ``frames`` and the FrameDones of the frames refused on the way."""
        outputs = []
        for a in frames:
            try:  # one bad frame must not take the outputs of the others made in this call with it
                outputs.extend(self._features(a))
            except (SchemaError, ValueError) as exc:
                self._bad_frame(a.frame.sequence, a.frame.stamp_ns, str(exc), a.source_time)
        outputs += self.ended
        self.ended = []
        return outputs

    def assemble(self, env: Envelope) -> list[Assembled]:
        """Feed one input to the frame assembler; the new frames it completes (refusals and re-sent frames are
        counted). zenoh keeps order per key, not across keys: a frame waits until its calibration and pose are in."""
        decided = self.frames.add(
            env.topic, env.typename, env.decode(), sequence=env.sequence, source_time=env.source_time
        )
        return self._new_frames(decided)

    def _new_frames(self, decided: list[Assembled | Refusal]) -> list[Assembled]:
        """The frames among ``decided`` not made before; refusals counted and answered."""
        frames = []
        for outcome in decided:
            if isinstance(outcome, Refusal):
                self._refused(outcome)
            elif not self.done.add(outcome.frame.sequence):
                self.stats.duplicates += 1
            else:
                frames.append(outcome)
        self._report_waiting()
        return frames

    def _refused(self, refusal: Refusal) -> None:
        """Count a frame the assembler gave up (bad input when its images disagree, else dropped) and end it."""
        if refusal.reason == MISMATCHED:
            self._bad_frame(refusal.sequence, refusal.stamp_ns, refusal.detail, refusal.source_time)
            return
        self.stats.count("dropped", refusal.reason, f"frame {refusal.sequence}: {refusal.detail}")
        log.warning("features: %s", self.stats.last_error)
        self._end(refusal.sequence, refusal.stamp_ns, f"{refusal.reason}: {refusal.detail}", refusal.source_time)

    def _bad_frame(self, sequence: int, stamp_ns: int, reason: str, source_time: float) -> None:
        """Count a frame refused for bad input (its other outputs and the frames around it go on) and end it."""
        self.stats.count("bad", "frame", f"features: frame {sequence}: {reason}")
        log.warning("%s", self.stats.last_error)
        self._end(sequence, stamp_ns, f"bad_input: {reason}", source_time)

    def _end(self, sequence: int, stamp_ns: int, message: str, source_time: float) -> None:
        """Answer a refused frame with a FrameDone (``ok = false``): lockstep replay moves on at once."""
        done = frame_done_msg(sequence, stamp_ns, stage=self.name, source_time=source_time, ok=False, message=message)
        self.ended.append(out(T.DONE, done, sequence, source_time))

    def _check_training_input(self, frame: StereoInput) -> None:
        """Say once (a warning, and diagnostics' ``last_error``) how this stream's frames differ from the input the
        models were trained on (a gray camera into colour models, another image size), if they do."""
        if self.bundle is None:
            return
        h, w = frame.left.shape[:2]
        why = self.bundle.input_mismatch(is_gray(frame.left), w, h)
        if why is not None and why not in self.mismatches:
            self.mismatches.add(why)
            self.stats.last_error = f"frame {frame.sequence}: {why}"
            log.warning("features: frame %d: %s (said once)", frame.sequence, why)

    def _report_waiting(self) -> None:
        """Beyond the usual cross-key skew (zenoh orders per key; under a backlog the keys drift apart by seconds),
        say on diagnostics what the oldest frame waits for (WARN while they wait)."""
        what = self.frames.waiting_for()
        self.stats.waiting = self.frames.pending if what else 0
        if self.frames.pending < WAIT_REPORTED or not what:
            return
        note = f"{self.frames.pending} frames wait for {what}"
        if note != self.stats.last_error:
            self.stats.last_error = note
            log.warning("features: %s", note)

    def _features(self, assembled: Assembled) -> Iterable[Envelope]:
        """The frame's ``PatchFeatures`` (with and without its id image) and, when listened to, its rectified left
        image, disparity and point cloud."""
        frame, t = assembled.frame, assembled.source_time
        self._check_training_input(frame)
        f = extract_features(frame, self.config, texture=self.texture_means)
        seq, stamp = frame.sequence, frame.stamp_ns
        if f.grid.n_patches == 0:  # a tiny or blank image, no valid disparity: nothing to classify, said so
            h, w = frame.left.shape[:2]
            why = f"no patches in the {w}x{h} frame (too small, blank, or no valid disparity)"
            self.stats.count("dropped", "no_patches", f"frame {seq}: {why}")
            log.warning("features: %s", self.stats.last_error)
            self._end(seq, stamp, f"no_patches: {why}", t)
            return
        info = assembled.camera_info
        if self.listened(T.FEATURES_IMAGE):  # one JPEG decode a frame in the stream, not one per pixel stage
            yield out(T.FEATURES_IMAGE, image_msg(frame.left, stamp_ns=stamp, frame_id=assembled.frame_id), seq, t)
        yield out(T.FEATURES, features_msg(f, source_time=t, camera_info=info), seq, t)
        yield out(T.PATCH_FEATURES, features_msg(f, source_time=t, camera_info=info, with_patch_ids=False), seq, t)
        if not (self.publish_clouds and f.has_range):
            return
        if self.listened(T.DISPARITY):
            disparity = disparity_msg(f.extras["disparity"], frame.camera, frame.baseline, stamp, assembled.frame_id)
            yield out(T.DISPARITY, disparity, seq, t)
        if self.listened(T.POINTS):
            pts = f.extras["points"][::CLOUD_STEP, ::CLOUD_STEP].reshape(-1, 3)
            pts = np.ascontiguousarray(pts[np.isfinite(pts).all(axis=1)])
            yield out(T.POINTS, pointcloud_msg(pts, stamp_ns=stamp, frame_id="odom"), seq, t)
