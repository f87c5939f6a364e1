"""``classify`` service: one low-level classifier (``--modality color|texture|range|block``) on each frame's patches.

Color and texture are pixel-wise (§2.3, §2.4): their pixel features are computed here from the left image as the
features stage decoded and rectified it (``terrain/features/image_rect_color``: a raw rgb8 image is read in 0.015 ms,
a view on its bytes, where decoding the camera's JPEG again cost 2.4 ms; cheaper than shipping a float image too)
and their posteriors averaged over the frame's patches (Eq. 17). The texture stage also sends its HDV features'
patch means (Eq. 23, ``PatchClasses.feature_means``): in a stream with a texture classifier
no other stage computes the texture features. Range is patch-wise (§2.5) on the range features of
``PatchFeatures``. Block (when the models hold a block classifier) classifies the left image's 16 px blocks into the
fused classes and averages them over the patches. Output: ``PatchClasses`` on ``terrain/class/<modality>`` and, for
color and texture, when listened to, the pixel-wise ``ClassImage``: the ML labels on ``terrain/class/<modality>/image``
(the viewer's overlays), the labels and posteriors on ``terrain/class/<modality>/posteriors`` (its ``--posteriors``).

A left image larger than ``max_image_pixels`` (its message's header, before it is read) is not kept: the features
stage refuses its frame (``too_large``), so no ``PatchFeatures`` would come for it; counted ``dropped.too_large``.
A left image is read only once its frame's ``PatchFeatures`` came and its header's size is that of their patch ids.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from pipeline.classes import BLOCK, STREAM_MODALITIES
from pipeline.classify.terrain_models import TerrainModels
from pipeline.features.color import color_features, intensity
from pipeline.features.frame import FeatureConfig, FrameFeatures
from pipeline.features.texture import FEATURE_NAMES as TEXTURE_NAMES
from pipeline.features.texture import texture_features
from schemas import codec
from schemas import topics as T
from schemas.images import image_msg
from services.io.frames import image_size, size_problem
from services.io.messages import abstained_msg, classes_msg, features_from_msg
from services.nodes.features import decode_image
from services.nodes.warm import warm_features
from services.runtime.config import DEFAULT_MAX_IMAGE_PIXELS
from services.runtime.node import Envelope, FrameGather, Node, out

log = logging.getLogger(__name__)


def with_pixel_features(
    features: FrameFeatures, left: np.ndarray | None, config: FeatureConfig, modality: str
) -> FrameFeatures:
    """``features`` (as ``PatchFeatures`` carries them) with what ``modality`` computes from the left image (H, W, 3)
    uint8: the color or texture pixel features, or the image itself for the block classifier; unchanged for range
    or without a left image."""
    if left is None or modality == "range":
        return features
    if modality == BLOCK:
        return replace(features, left=left)
    if modality == "color":  # the image too: its 8-bit colours index the distinct colours evaluated
        return replace(features, color=color_features(left), left=left)
    texture = texture_features(intensity(left), levels=config.texture_levels, windows=config.texture_windows)
    return replace(features, texture=texture)


def _check_left_size(env: Envelope, shape: tuple[int, ...], sequence: int) -> None:
    """Refuse a left image whose header says another size than the patch ids' (H, W), before it is decoded.

    Raises
    ------
    ValueError
        Naming the topic, both sizes and the frame.
    """
    size = image_size(env.decode(), env.typename)
    if size is not None and size != (shape[1], shape[0]):
        raise ValueError(
            f"{env.topic}: image is {size[0]}x{size[1]} but {T.FEATURES} patch_ids are "
            f"{shape[1]}x{shape[0]} (frame {sequence})"
        )


@dataclass
class ClassifyNode(Node):
    """One modality's classifier; left images beyond ``max_image_pixels`` (``[features] max_image_pixels``) are
    dropped undecoded."""

    models: TerrainModels
    modality: str
    stride: int = 1
    max_image_pixels: int | None = DEFAULT_MAX_IMAGE_PIXELS

    name = "classify"
    ends_bad_frames = True

    def __post_init__(self) -> None:
        super().__init__()
        if self.modality not in STREAM_MODALITIES:
            raise ValueError(f"modality must be one of {', '.join(STREAM_MODALITIES)}, got {self.modality!r}")
        if self.modality not in self.models.modalities_:
            raise ValueError(
                f"the models have no {self.modality} classifier (they have {', '.join(self.models.modalities_)})"
            )
        self.name = f"classify_{self.modality}"
        # range reads patches only: the features without their pixel id image
        self.features_topic = T.PATCH_FEATURES if self.modality == "range" else T.FEATURES
        self.inputs = (self.features_topic,) if self.modality == "range" else (self.features_topic, T.FEATURES_IMAGE)
        self.outputs = (T.CLASS[self.modality],)
        self.optional_outputs = (
            (T.CLASS_IMAGE[self.modality], T.CLASS_POSTERIORS[self.modality]) if self.modality in T.CLASS_IMAGE else ()
        )
        self.classes = self.models.setup.modality(self.modality).classes
        self.frames = FrameGather(self.stats)

    def new_source(self) -> None:
        """A new source session: the frames gathered or done are forgotten."""
        self.frames.clear()

    def warm_up(self) -> None:
        """Classify :func:`~services.nodes.warm.warm_stereo_frame` (color and texture: without and with the pixel
        labels; the color stage's colour table is page-faulted in here, not on the first frame)."""
        f = warm_features(self.models.feature_config)
        f = with_pixel_features(f, f.left, self.models.feature_config, self.modality)
        if self.modality not in T.CLASS_IMAGE:
            self.models.classify_modality(self.modality, f, stride=self.stride, pixels=False)
            return
        for labels in (False, True):  # as without and with a listener of the class image
            self.models.classify_pixelwise(
                self.modality, f, stride=self.stride, labels=labels, feature_means=self.modality == "texture"
            )

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """Gather a frame's features (and left image); bad payloads raise ``SchemaError`` naming topic and field
        before they take the frame's slot."""
        slot = "features" if env.topic == self.features_topic else "left"
        if slot == "features":
            env.parsed(features_from_msg)  # validated on arrival: lengths against n_patches, patch ids
        elif self._too_large(env):
            return []
        frame = self.frames.add(env, slot, 1 if self.modality == "range" else 2)
        return [] if frame is None else list(self._classify(frame))

    def _too_large(self, env: Envelope) -> bool:
        """Whether a left image is beyond ``max_image_pixels`` by its header (counted, not kept, not decoded)."""
        size = image_size(env.decode(), env.typename)
        why = None if size is None else size_problem(*size, self.max_image_pixels)
        if why is None:
            return False
        if "dropped.too_large" not in self.stats.reasons:
            log.warning(
                "%s: frame %d: %s: %s (not decoded; counted dropped.too_large)", self.name, env.sequence, env.topic, why
            )
        self.stats.count("dropped", "too_large", f"frame {env.sequence}: {env.topic}: {why}")
        return True

    def _classify(self, slot: dict[str, Envelope]) -> Iterable[Envelope]:
        feats_env = slot["features"]
        data = feats_env.parsed(features_from_msg)
        if "left" in slot:
            _check_left_size(slot["left"], data.grid.ids.shape, feats_env.sequence)
        left = decode_image(slot["left"]) if "left" in slot else None  # rectified by the features stage
        if left is not None and left.shape[:2] != data.grid.ids.shape:
            raise ValueError(
                f"{slot['left'].topic}: image is {left.shape[1]}x{left.shape[0]} but {T.FEATURES} patch_ids are "
                f"{data.grid.ids.shape[1]}x{data.grid.ids.shape[0]} (frame {feats_env.sequence})"
            )
        seq, t = feats_env.sequence, feats_env.source_time
        if (abstention := self.models.abstention(self.modality, left)) is not None:
            yield self._abstain(data, *abstention, seq, t)
            return
        f = with_pixel_features(data, left, self.models.feature_config, self.modality)
        image_topics = self._image_topics()
        labels = pixel = means = None
        if self.modality in T.CLASS_IMAGE:  # color, texture: pixel outputs only when listened to
            got = self.models.classify_pixelwise(
                self.modality,
                f,
                stride=self.stride,
                posteriors=T.CLASS_POSTERIORS[self.modality] in image_topics,
                labels=bool(image_topics),
                # the texture stage's HDV patch means (Eq. 23): data fusion and the learner take them from here
                feature_means=self.modality == "texture",
            )
            post, conf, labels, pixel, means = got.posteriors, got.confidence, got.labels, got.pixel, got.feature_means
        else:
            post, conf, _ = self.models.classify_modality(self.modality, f, stride=self.stride, pixels=False)
        yield out(
            T.CLASS[self.modality],
            classes_msg(
                method=self.modality,
                class_names=self.classes,
                features=data,
                posteriors=post,
                confidence=conf,
                source_time=t,
                feature_names=TEXTURE_NAMES if means is not None else (),
                feature_means=means,
            ),
            seq,
            t,
        )
        if labels is not None:
            yield from self._class_images(labels, pixel, image_topics, data.stamp_ns, seq, t)

    def _image_topics(self) -> tuple[str, ...]:
        """The pixel-wise outputs someone listens to: the labels (``terrain/class/<m>/image``) and the posteriors
        (``.../posteriors``, 9-13x the bytes); none for range and block."""
        if self.modality not in T.CLASS_IMAGE:
            return ()
        return tuple(t for t in (T.CLASS_IMAGE[self.modality], T.CLASS_POSTERIORS[self.modality]) if self.listened(t))

    def _class_images(
        self,
        labels: np.ndarray,
        pixel: np.ndarray | None,
        topics: tuple[str, ...],
        stamp_ns: int,
        seq: int,
        t: float,
    ) -> Iterable[Envelope]:
        """The ``ClassImage`` of each topic of ``topics``: the (H, W) uint8 ML labels, and on the posteriors topic
        the (H, W, k) pixel posteriors ``pixel`` too."""
        frame_id = "left_camera_optical_frame"
        label_image = image_msg(labels, stamp_ns=stamp_ns, frame_id=frame_id)
        for topic in topics:
            with_posteriors = topic == T.CLASS_POSTERIORS[self.modality] and pixel is not None
            probabilities = (
                image_msg(np.ascontiguousarray(pixel, dtype=np.float32), stamp_ns=stamp_ns, frame_id=frame_id)
                if with_posteriors
                else codec.make("sensor_msgs/msg/Image", header=codec.header(stamp_ns, frame_id))
            )
            msg = codec.make(
                "terrain_msgs/msg/ClassImage",
                header=codec.header(stamp_ns, frame_id),
                sequence=seq,
                source_publish_time=t,
                modality=self.modality,
                class_names=list(self.classes),
                probabilities=probabilities,
                labels=label_image,
            )
            yield out(topic, msg, seq, t)

    def _abstain(self, data: FrameFeatures, reason: str, detail: str, seq: int, t: float) -> Envelope:
        """The frame's abstained ``PatchClasses``, counted ``abstained.<reason>``; the first of a reason is logged."""
        if f"abstained.{reason}" not in self.stats.reasons:
            log.warning(
                "%s abstains from frame %d on: %s (counted abstained.%s; fusion goes on without it)",
                self.name,
                seq,
                detail,
                reason,
            )
        self.stats.count("abstained", reason)
        msg = abstained_msg(
            method=self.modality, class_names=self.classes, features=data, reason=reason, detail=detail, source_time=t
        )
        return out(T.CLASS[self.modality], msg, seq, t)
