"""The camera pictures, their calibrations and the ground-truth labels, logged as the pipeline sees them: decoded,
the left image rectified, anything larger than the pipeline takes refused from its header."""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import rerun as rr

from pipeline.classes import UNKNOWN
from schemas import codec
from schemas import topics as T
from schemas.errors import SchemaError
from schemas.images import compressed_image_array, image_array
from services.io.camera_images import camera_image
from services.io.frames import image_size, size_problem
from services.io.rectification import rectifier_of
from services.runtime.node import Envelope, NodeStats
from services.viewer.convert import encoded_bytes, media_type, rr_image, segmentation_image
from services.viewer.scene import Scene

log = logging.getLogger(__name__)

__all__ = ["IMAGE_ENTITY", "CameraLogger"]

IMAGE_ENTITY = {
    **{t: T.LEFT_IMAGE for t in (T.LEFT_IMAGE_RECT_COLOR, T.LEFT_IMAGE_RECT)},
    **{t: T.RIGHT_IMAGE for t in (T.RIGHT_IMAGE_RECT_COLOR, T.RIGHT_IMAGE_RECT)},
    **{t: T.LEFT_IMAGE_COMPRESSED for t in (T.LEFT_IMAGE_RECT_COLOR_COMPRESSED, T.LEFT_IMAGE_RECT_COMPRESSED)},
    **{t: T.RIGHT_IMAGE_COMPRESSED for t in (T.RIGHT_IMAGE_RECT_COLOR_COMPRESSED, T.RIGHT_IMAGE_RECT_COMPRESSED)},
}
"""Already rectified images (stereo_image_proc's ``image_rect[_color]``), shown on their camera's image entity."""
_SHOWN_AS_IS = ("rgb8", "rgba8", "mono8", "8UC1")  # encodings Rerun shows from the message's pixels


class CameraLogger:
    """Camera images (raw, compressed, rectified), camera_info as pinholes, the labels over the left picture.

    Parameters
    ----------
    scene : Scene
        Where to log.
    stats : NodeStats
        The node's counters: images too large and label ids outside the classes are counted ``bad`` there.
    max_image_pixels : int or None
        Images (camera pictures, labels) larger than this (width x height, read from the message's header or its
        JPEG/PNG header) are not decoded: counted ``bad.too_large``, their entity cleared; a camera_info larger
        builds no rectifier. None: no limit.
    labelled : callable of (int, ndarray)
        Given each frame's label ids as shown (sequence, (H, W) uint8), to score the frame's classes.
    """

    def __init__(
        self,
        scene: Scene,
        stats: NodeStats,
        *,
        max_image_pixels: int | None,
        labelled: Callable[[int, np.ndarray], None],
    ) -> None:
        self.scene, self.stats, self.max_image_pixels, self.labelled = scene, stats, max_image_pixels, labelled
        self.left_info: Any = None  # the latest left camera_info: the left picture is shown rectified with it
        self._left_raw = True  # the latest left picture came on image_raw (rectified here), not on image_rect

    def image(self, env: Envelope, msg: Any) -> None:
        """A camera image as the pipeline sees it: a Bayer mosaic demosaiced, 4:2:2 and 16-bit images in 8-bit RGB
        (``services.io.camera_images``), the left image_raw rectified; an ``image_rect*`` topic's on the camera's
        image entity (the views show the camera's image_raw); one larger than ``max_image_pixels`` is not decoded
        (counted, its entity cleared)."""
        self._note_left(env.topic)
        entity = self.scene.paths.entity(IMAGE_ENTITY.get(env.topic, env.topic))
        if self._too_large(env, image_size(msg, codec.typename_of(msg)), clear=entity):
            return
        if msg.encoding in _SHOWN_AS_IS:
            pixels = image_array(msg, topic=env.topic)
        else:
            pixels = camera_image(msg, env.typename, env.topic)
        if env.topic == T.LEFT_IMAGE and (rectifier := self._left_rectifier()) is not None:
            pixels = rectifier.rectify(pixels)  # in the pixels of the features' patch ids
        self.scene.log(entity, rr_image(pixels, msg.encoding))

    def compressed(self, env: Envelope, msg: Any) -> None:
        """The JPEG / PNG bytes as they came: the viewer decodes them (a left image to rectify is decoded here); one
        whose JPEG/PNG header says it is larger than ``max_image_pixels`` is neither decoded here nor passed to the
        viewer (counted, its entity cleared)."""
        self._note_left(env.topic)
        entity = self.scene.paths.entity(IMAGE_ENTITY.get(env.topic, env.topic))
        if self._too_large(env, image_size(msg, codec.typename_of(msg)), clear=entity):
            return
        if env.topic == T.LEFT_IMAGE_COMPRESSED and (rectifier := self._left_rectifier()) is not None:
            pixels = rectifier.rectify(compressed_image_array(msg, topic=env.topic))
            self.scene.log(entity, rr_image(pixels, str(msg.format)))
            return
        self.scene.log(
            entity, rr.EncodedImage(contents=encoded_bytes(env.topic, msg), media_type=media_type(env.topic, msg))
        )

    def camera_info(self, env: Envelope, msg: Any) -> None:
        """The pinhole on the camera entity (parent of image_raw and labels), connecting it to the optical frame;
        static, logged again only when the calibration changes. A left one larger than ``max_image_pixels`` builds
        no rectifier (counted; its pictures, refused as too large too, would need maps of that size)."""
        k = np.asarray(msg.k, dtype=np.float64)
        width, height = int(msg.width), int(msg.height)
        if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0 or width <= 0 or height <= 0:
            raise ValueError(
                f"{env.topic}: CameraInfo needs a finite k with fx, fy > 0 and a size, got k={k.tolist()}"
                f" {width}x{height}"
            )
        camera = self.scene.paths.camera(env.topic)
        if env.topic == T.LEFT_CAMERA_INFO:
            too_large = self._too_large(env, (width, height), clear=None, what="camera_info says ")
            self.left_info = None if too_large else msg
            if self._left_rectifier() is not None:  # the left picture is shown rectified: its camera is P's
                k = np.asarray(msg.p, dtype=np.float64).reshape(3, 4)[:, :3].ravel()
        frame = str(msg.header.frame_id)
        if not self.scene.static_changed(camera, (k.tobytes(), width, height, frame)):
            return
        pinhole = rr.Pinhole(
            image_from_camera=k.reshape(3, 3),
            width=width,
            height=height,
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=0.5,
            **({"parent_frame": frame, "child_frame": f"tf#/{camera}"} if frame else {}),
        )
        self.scene.log(camera, pinhole, static=True)

    def labels(self, env: Envelope, msg: Any) -> None:
        """The labels over the left picture (half transparent; rectified with it, nearest class id), given to
        ``labelled`` to score the methods; labels larger than ``max_image_pixels`` are not decoded (counted,
        cleared, not scored)."""
        entity = self.scene.paths.entity(env.topic)
        if self._too_large(env, image_size(msg, codec.typename_of(msg)), clear=entity):
            return
        ids = self._label_ids(env, msg)
        if self._left_raw and (rectifier := self._left_rectifier()) is not None:  # in the raw picture's pixels
            ids = rectifier.rectify_labels(ids)
        self.scene.context(self.scene.paths.camera(env.topic), self.scene.label_classes.names)
        self.scene.log(entity, segmentation_image(ids, opacity=0.5))
        self.labelled(int(env.sequence), ids)

    def _label_ids(self, env: Envelope, msg: Any) -> np.ndarray:
        """The label image's class ids; ids past the label classes (not 255) counted ``bad.label_ids``, shown as
        unknown."""
        if codec.typename_of(msg) == "sensor_msgs/msg/CompressedImage":
            ids = compressed_image_array(msg, topic=env.topic)
        else:
            ids = image_array(msg, topic=env.topic)
        if ids.dtype != np.uint8 or ids.ndim != 2:
            raise ValueError(f"{env.topic}: labels must be mono8 class ids, got {ids.dtype} {ids.shape}")
        n = len(self.scene.label_classes.names)
        unknown = (ids >= n) & (ids != UNKNOWN)
        if unknown.any():  # shown as unlabelled, counted on diagnostics; the image still goes to the viewer
            bad = sorted(int(i) for i in np.unique(ids[unknown]))
            self.stats.count(
                "bad", "label_ids", f"{env.topic}: class ids {bad} are not among the {n} classes (shown as unknown)"
            )
            log.warning("%s", self.stats.last_error)
            ids = np.where(unknown, np.uint8(UNKNOWN), ids)
        return ids

    def _too_large(self, env: Envelope, size: tuple[int, int] | None, *, clear: str | None, what: str = "") -> bool:
        """Whether ``size`` (width, height; None: unknown, taken) is beyond ``max_image_pixels``: then counted
        ``bad.too_large`` with the size and the limit (the first one logged), and ``clear`` (an image's entity; None
        for a calibration) cleared, so no older picture stays under this frame's classes."""
        why = None if size is None else size_problem(*size, self.max_image_pixels, what)
        if why is None:
            return False
        first = "bad.too_large" not in self.stats.reasons
        done = "not decoded, cleared" if clear is not None else "no rectifier built"
        self.stats.count("bad", "too_large", f"frame {env.sequence}: {env.topic}: {why} ({done})")
        if first:
            log.warning("view: %s; counted bad.too_large", self.stats.last_error)
        if clear is not None:
            self.scene.clear(clear)
        return True

    def _note_left(self, topic: str) -> None:
        if topic in (T.LEFT_IMAGE, T.LEFT_IMAGE_COMPRESSED):
            self._left_raw = True
        elif IMAGE_ENTITY.get(topic, "").startswith("stereo/left/"):
            self._left_raw = False

    def _left_rectifier(self) -> Any:
        """The rectifier of the latest left camera_info (cached per calibration), None when its images pass through
        (already rectified, none yet, or a calibration that cannot rectify: features refuses those frames)."""
        if self.left_info is None:
            return None
        try:
            return rectifier_of(self.left_info, topic=T.LEFT_CAMERA_INFO)
        except (SchemaError, ValueError):
            return None
