"""``ros-images`` service: the classes as standard ROS messages that Foxglove's Image and 3D panels draw.

The results' own messages (``terrain_msgs/PatchClasses`` ...) are nothing a Foxglove panel draws; this node turns
them into standard ones, beside them (every topic of :data:`schemas.topics.ROS_IMAGE_TOPICS`):

* ``<source>/ids`` (``sensor_msgs/Image`` mono8, the left image's size): per modality (``terrain/class/<m>``), the
  learned head (``terrain/class/learned``) and fusion method (``terrain/fused/<method>``), its patch labels painted
  through the frame's pixel -> patch map (``PatchFeatures.patch_ids``): class ids in the order of the message's
  ``class_names``, 255 = no patch (or no class: an abstaining method's image is all 255);
* ``<source>/overlay/compressed`` (``sensor_msgs/CompressedImage`` JPEG, image_transport's naming): the class
  colours of :mod:`pipeline.classes` blended over the left image (rectified as the features stage rectified it) at
  every :data:`OVERLAY_STEP`-th pixel (half size by default), made once the frame's left image came;
* ``terrain/patches/points2`` (``sensor_msgs/PointCloud2``, frame of the features' points, ``odom``): one point per
  ground patch at its cell centre (z = 0: the ground plane, where the map's GridMap lies) with fields x, y, z,
  ``confidence_<source>`` (float32, NaN unknown) and ``class_<source>`` (uint8, 255 unknown) for every source the
  stream runs (:func:`services.viewer.foxglove.patch_cloud`); one cloud per frame, sent once every source's classes
  came, or once :data:`WAIT_S` of wall time passed with none of its inputs coming (or :data:`KEEP_FRAMES` newer
  frames came) with those that did.

The map needs nothing here: ``terrain/map`` is a ``grid_map_msgs/GridMap`` (class-id layers of the four map methods
and ``cost``) and ``terrain/map/occupancy`` an ``OccupancyGrid`` of the traversability cost 0-100
(−1 unknown) of the configured method's classes (:mod:`services.nodes.mapping`), both standard already.

Off the lockstep path: it sends no ``FrameDone``, and every output is optional (made only for a topic someone
subscribes to: behind zenoh the bus's matching status, asked at most every :data:`LISTEN_S`). The pixel work is a
frame's left image decoded once (a JPEG that needs no rectification straight at the overlays' step: libjpeg's scaled
decode, a third of the full one's time; kept in OpenCV's BGR order), and per source one pass that blends each pixel
at the overlays' step with its patch's class colour (:func:`services.viewer.foxglove.patch_overlay`) and a JPEG
encode of that as it is (quality :data:`JPEG_QUALITY`).
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import OrderedDict
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from pipeline.classes import UNKNOWN
from pipeline.features.frame import FrameFeatures
from pipeline.features.kernels import paint_by_id
from pipeline.features.patches import PatchGrid
from schemas import codec
from schemas import topics as T
from schemas.clouds import structured_cloud_msg
from schemas.errors import SchemaError
from schemas.images import compressed_encodings, compressed_image_msg, image_msg
from services.io.frame_groups import LEFT, RECTIFIED
from services.io.frames import image_size
from services.io.messages import features_from_msg
from services.io.rectification import rectifier_of
from services.nodes.features import decode_rectified
from services.runtime.node import Envelope, Node, out
from services.viewer.foxglove import DEFAULT_ALPHA, patch_cloud, patch_labels, patch_overlay

log = logging.getLogger(__name__)

__all__ = [
    "JPEG_QUALITY",
    "KEEP_FRAMES",
    "LISTEN_S",
    "OVERLAY_STEP",
    "WAIT_S",
    "RosImagesNode",
    "default_sources",
    "main",
    "main_cli",
]

JPEG_QUALITY = 75
"""Quality of the overlays' JPEG (a 640x480 overlay: ~40 KB, ~1 ms to encode)."""
OVERLAY_STEP = 2
"""The overlays take every ``OVERLAY_STEP``-th pixel along each axis of the left image (320x240 of a 640x480
camera): a quarter of the pixels to blend and encode, ~14 ms less CPU a frame for the seven sources of the demo
(36 → 20 ms a frame with the ids painted by ``np.take``, the node run in one process on the bundled traverse); the
class-id images keep every pixel. 1 = full size (``--overlay-step 1``)."""
KEEP_FRAMES = 8
"""Frames kept waiting for their inputs; an older one's cloud goes with the sources that came."""
WAIT_S = 10.0
"""Wall seconds a frame's cloud waits, after its last input, for its missing sources (a dead classifier, a source off
the lockstep path). Not shorter: with two busy loops beside `terrain demo`, the colour stage's first classes came
2.2 s after their frame's features, and at 2 s the first three frames lost their colour and fusion overlays."""
LISTEN_S = 0.5
"""Seconds a topic's listened status is kept (a subscriber that comes gets the frames from at most this late on)."""
CAMERA_FRAME = "left_camera_optical_frame"
"""Frame of the images when the left image names none (as the classifiers' ``ClassImage``)."""
CLOUD_FRAME = "odom"
"""Frame of the patch cloud when the features name none: that of their ground cells and point cloud."""
_REDUCED_JPEG = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}
"""Overlay steps libjpeg decodes to directly (its DCT scaling: each pixel the mean of its step x step block)."""


def default_sources(modalities: Sequence[str], methods: Sequence[str], *, learned: bool = False) -> tuple[str, ...]:
    """The sources of a stream, in cloud field order: its modalities, the learned head (with ``learned``), its
    fusion methods.

    Raises
    ------
    ValueError
        Naming a modality or method that has no topic.
    """
    sources = (*modalities, *((T.LEARNED,) if learned else ()), *methods)
    if unknown := [s for s in sources if s not in T.ROS_IMAGE_SOURCES]:
        raise ValueError(f"no classes topic for {unknown} (sources are {', '.join(T.ROS_IMAGE_SOURCES)})")
    return tuple(dict.fromkeys(sources))


@dataclass
class _Frame:
    """What one frame has gathered, and what of it has left."""

    arrived: float
    last_input: float = 0.0
    features: FrameFeatures | None = None
    left_env: Envelope | None = None
    left: np.ndarray | None = None  # the decoded, rectified picture at the overlays' step, BGR (decoded once)
    frame_id: str = CAMERA_FRAME
    cloud_frame: str = "odom"
    stamp_ns: int = 0
    source_time: float = 0.0
    classes: dict[str, Any] = field(default_factory=dict)  # source -> PatchClasses
    sent_ids: set[str] = field(default_factory=set)
    sent_overlay: set[str] = field(default_factory=set)
    cloud_sent: bool = False


class RosImagesNode(Node):
    """Patch classes -> class-id images, JPEG overlays and a patch cloud (module docstring).

    Parameters
    ----------
    sources : sequence of str
        The modalities / learned head / fusion methods the stream runs (:func:`default_sources`): their topics
        are the inputs, and the cloud has their fields in this order.
    jpeg_quality : int
        Of the overlays.
    alpha : float
        Weight of the class colour in the overlays.
    overlay_step : int
        The overlays' pixel step (:data:`OVERLAY_STEP`).
    """

    name = "ros_images"

    def __init__(
        self,
        sources: Sequence[str],
        *,
        jpeg_quality: int = JPEG_QUALITY,
        alpha: float = DEFAULT_ALPHA,
        overlay_step: int = OVERLAY_STEP,
    ) -> None:
        super().__init__()
        if int(overlay_step) < 1:
            raise ValueError(f"overlay_step must be a whole number >= 1, got {overlay_step!r}")
        self.overlay_step = int(overlay_step)
        self.sources = default_sources(sources, ())
        if not self.sources:
            raise ValueError("ros_images needs at least one source")
        self.jpeg_quality = jpeg_quality
        self.alpha = alpha
        self.topic_source = {T.ROS_IMAGE_SOURCES[s]: s for s in self.sources}
        self.inputs = (T.FEATURES, *LEFT, *self.topic_source)
        self.outputs = ()
        self.optional_outputs = (
            *(T.CLASS_IDS[s] for s in self.sources),
            *(T.CLASS_OVERLAY[s] for s in self.sources),
            T.PATCH_CLOUD,
        )
        self.frames: OrderedDict[int, _Frame] = OrderedDict()
        self.done: set[int] = set()  # frames whose cloud has left (their late classes still make images)
        self._listening: dict[str, tuple[bool, float]] = {}  # topic -> (listened to, until when: monotonic s)

    def new_source(self) -> None:
        """A new source session: every frame kept is forgotten."""
        self.frames.clear()
        self.done.clear()

    def warm_up(self) -> None:
        """Paint, blend, encode and pack a small synthetic frame once (OpenCV's JPEG encoder, numpy's paths)."""
        ids = np.zeros((48, 64), np.int32)
        ids[24:] = 1
        grid = PatchGrid(
            ids=ids,
            n_patches=2,
            cells=np.array([[0, 0], [0, 1]], np.int32),
            counts=np.array([1536, 1536]),
            cell_size=0.2,
            kind="ground",
        )
        labels = patch_labels(np.array([0, 1], np.uint8), grid)
        paint_by_id(labels, grid.ids, UNKNOWN)
        step = self.overlay_step
        left = np.zeros((-(-48 // step), -(-64 // step), 3), np.uint8)
        picture = patch_overlay(left, ids, labels, ("rock", "sand"), alpha=self.alpha, step=step, bgr=True)
        compressed_image_msg(
            picture, fmt="jpeg", quality=self.jpeg_quality, stamp_ns=0, frame_id=CAMERA_FRAME, bgr=True
        )
        cloud = patch_cloud(np.zeros((2, 2)), {}, sources=self.sources)
        codec.encode(structured_cloud_msg(cloud, stamp_ns=0, frame_id="odom"))

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        seq = int(env.sequence)
        if seq in self.done and seq not in self.frames:  # a re-sent frame, or a source later than its frame's end
            self.stats.duplicates += 1
            return []
        if env.topic == T.FEATURES:
            features = env.parsed(features_from_msg)  # validated: lengths against n_patches, patch ids
            frame = self._frame(seq)
            if frame.features is not None:
                self.stats.duplicates += 1
                return []
            frame.features, frame.stamp_ns, frame.source_time = features, features.stamp_ns, env.source_time
            frame.cloud_frame = str(env.decode().header.frame_id) or CLOUD_FRAME
            info = features.camera_info
            if frame.left_env is None and info is not None and info.header.frame_id:
                frame.frame_id = str(info.header.frame_id)
        elif env.topic in self.topic_source:
            source = self.topic_source[env.topic]
            msg = env.decode()
            frame = self._frame(seq)
            if source in frame.classes:
                self.stats.duplicates += 1
                return []
            frame.classes[source] = msg
            frame.source_time = frame.source_time or env.source_time
        else:  # a left image: the first one of its frame (image_raw or its compressed stream ...)
            frame = self._frame(seq)
            if frame.left_env is not None:
                return []
            frame.left_env = env
            frame.frame_id = str(env.decode().header.frame_id) or frame.frame_id
        frame.last_input = time.monotonic()
        outs = list(self._emit(seq, frame))
        outs += self._expire(newest=seq)
        return outs

    def idle(self) -> Iterable[Envelope]:
        """Send the clouds of frames that waited :data:`WAIT_S` since their last input for a source that did not
        come."""
        now = time.monotonic()
        outs: list[Envelope] = []
        for seq, frame in list(self.frames.items()):
            if now - frame.last_input >= WAIT_S:
                outs += self._finish(seq)
        return outs

    # ---- frames
    def _frame(self, seq: int) -> _Frame:
        frame = self.frames.get(seq)
        if frame is None:
            now = time.monotonic()
            frame = self.frames[seq] = _Frame(arrived=now, last_input=now)
        return frame

    def _expire(self, *, newest: int) -> list[Envelope]:
        """Finish (send what came) the frames :data:`KEEP_FRAMES` older than ``newest``, and any beyond that many."""
        outs: list[Envelope] = []
        for seq in list(self.frames):
            if seq <= newest - KEEP_FRAMES or len(self.frames) > KEEP_FRAMES:
                outs += self._finish(seq)
        return outs

    def _finish(self, seq: int) -> list[Envelope]:
        """The frame's last outputs (its cloud, with the sources that came), and the frame forgotten."""
        frame = self.frames.pop(seq)
        outs = [] if frame.cloud_sent or frame.features is None else self._cloud(seq, frame)
        if (frame.features is not None or frame.classes) and len(frame.classes) < len(self.sources):
            # (a frame of a left image alone is one the features stage refused: nothing of it was due)
            missing = [s for s in self.sources if s not in frame.classes]
            self.stats.count(
                "dropped",
                "incomplete",
                f"frame {seq}: no {', '.join(missing)} after "
                f"{time.monotonic() - frame.arrived:.1f} s" + ("" if frame.features else " and no features"),
            )
        self._mark_done(seq)
        return outs

    def _mark_done(self, seq: int) -> None:
        self.done.add(seq)
        while len(self.done) > 4096:
            self.done.discard(min(self.done))

    def _emit(self, seq: int, frame: _Frame) -> Iterable[Envelope]:
        """Everything the frame can make now and has not sent: per source its ids and overlay, then its cloud."""
        if frame.features is None:
            return
        grid = frame.features.grid
        for source, msg in frame.classes.items():
            wants_overlay = source not in frame.sent_overlay and self._listened(T.CLASS_OVERLAY[source])
            wants_ids = source not in frame.sent_ids and self._listened(T.CLASS_IDS[source])
            if not (wants_ids or (wants_overlay and frame.left_env is not None)):
                continue
            labels = self._labels(msg, grid, T.ROS_IMAGE_SOURCES[source])
            if wants_ids:
                frame.sent_ids.add(source)
                yield out(
                    T.CLASS_IDS[source],
                    image_msg(
                        paint_by_id(labels, grid.ids, UNKNOWN),
                        encoding="mono8",
                        stamp_ns=frame.stamp_ns,
                        frame_id=frame.frame_id,
                    ),
                    seq,
                    frame.source_time,
                )
            if wants_overlay and (left := self._left(frame)) is not None:
                frame.sent_overlay.add(source)
                names = tuple(str(c) for c in msg.class_names)
                step = self.overlay_step
                picture = patch_overlay(left, grid.ids, labels, names, alpha=self.alpha, step=step, bgr=True)
                yield out(
                    T.CLASS_OVERLAY[source],
                    compressed_image_msg(
                        picture,
                        fmt="jpeg",
                        quality=self.jpeg_quality,
                        stamp_ns=frame.stamp_ns,
                        frame_id=frame.frame_id,
                        bgr=True,
                    ),
                    seq,
                    frame.source_time,
                )
        if not frame.cloud_sent and len(frame.classes) == len(self.sources):
            yield from self._cloud(seq, frame)
        if frame.cloud_sent and (
            frame.left is not None or not any(self._listened(T.CLASS_OVERLAY[s]) for s in self.sources)
        ):
            self.frames.pop(seq, None)  # nothing more to make of it
            self._mark_done(seq)

    def _listened(self, topic: str) -> bool:
        """Whether ``topic`` is listened to, asked at most once every :data:`LISTEN_S` (behind zenoh each question
        is the publisher's matching status, ~30 us: 15 topics asked at each of a frame's nine inputs were ~1 ms a
        frame)."""
        now = time.monotonic()
        known = self._listening.get(topic)
        if known is None or now >= known[1]:
            known = self._listening[topic] = (bool(self.listened(topic)), now + LISTEN_S)
        return known[0]

    def _labels(self, msg: Any, grid: PatchGrid, topic: str) -> np.ndarray:
        """(n_patches,) uint8 class ids of one source's ``PatchClasses`` (255 beyond 254; all 255 when it
        abstained)."""
        labels = np.asarray(msg.labels)
        if labels.size != grid.n_patches:
            raise ValueError(
                f"{topic}: {labels.size} labels for the frame's {grid.n_patches} patches "
                f"({T.FEATURES} of another run of frame {msg.sequence}?)"
            )
        if msg.abstained:
            return np.full(grid.n_patches, UNKNOWN, np.uint8)
        return patch_labels(labels, grid)

    def _left(self, frame: _Frame) -> np.ndarray | None:
        """The frame's left picture at the overlays' step, decoded and rectified once, BGR (None: none came)."""
        if frame.left is None and frame.left_env is not None:
            env, shape = frame.left_env, frame.features.grid.ids.shape
            frame.left_env = None  # one that cannot be used is not tried again (another left topic may come)
            size = image_size(env.decode(), env.typename)
            if size is not None and size != (shape[1], shape[0]):
                raise ValueError(
                    f"{env.topic}: image is {size[0]}x{size[1]} but {T.FEATURES} patch_ids are "
                    f"{shape[1]}x{shape[0]} (frame {env.sequence})"
                )
            step = self.overlay_step
            left = self._reduced_jpeg(env, frame.features.camera_info, shape)
            if left is None:
                left = decode_rectified(env, frame.features.camera_info)
                if left.shape[:2] != shape:
                    raise ValueError(
                        f"{env.topic}: rectified image is {left.shape[1]}x{left.shape[0]} but "
                        f"{T.FEATURES} patch_ids are {shape[1]}x{shape[0]} (frame {env.sequence})"
                    )
                left = cv2.cvtColor(left if step == 1 else left[::step, ::step], cv2.COLOR_RGB2BGR)
            frame.left, frame.left_env = left, env
        return frame.left

    def _reduced_jpeg(self, env: Envelope, camera_info: Any, shape: tuple[int, int]) -> np.ndarray | None:
        """A colour JPEG left image that needs no rectification, decoded straight at the overlays' step (BGR); None
        for any other (a PNG, a Bayer mosaic, one to rectify, a step libjpeg does not scale by): decoded in full."""
        flag = _REDUCED_JPEG.get(self.overlay_step)
        if flag is None or not env.typename.endswith("CompressedImage"):
            return None
        msg = env.decode()
        fmt = str(msg.format).lower()
        original, stored = compressed_encodings(str(msg.format))
        colour = ("", "rgb8", "bgr8", "mono8")
        if not ("jpeg" in fmt or "jpg" in fmt) or original not in colour or stored not in colour:
            return None
        if camera_info is not None and env.topic not in RECTIFIED:
            try:
                if rectifier_of(camera_info, topic=T.LEFT_CAMERA_INFO) is not None:
                    return None
            except (SchemaError, ValueError):
                return None  # the full decode says why
        picture = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), flag)
        wanted = tuple(-(-n // self.overlay_step) for n in shape)
        if picture is None or picture.shape[:2] != wanted:
            return None
        return picture

    def _cloud(self, seq: int, frame: _Frame) -> list[Envelope]:
        """The frame's patch cloud (ground patches only; when listened to)."""
        frame.cloud_sent = True
        f = frame.features
        if f.grid.kind != "ground" or not self._listened(T.PATCH_CLOUD):
            return []
        results = {}
        for source, msg in frame.classes.items():
            labels = np.asarray(msg.labels, dtype=np.uint8)
            if msg.abstained or labels.size != f.grid.n_patches:
                continue  # no classes for these patches: 255 / NaN
            results[source] = (labels, np.asarray(msg.confidence, dtype=np.float32))
        points = patch_cloud(f.grid.cell_centers(), results, sources=self.sources)
        msg = structured_cloud_msg(points, stamp_ns=frame.stamp_ns, frame_id=frame.cloud_frame)
        return [out(T.PATCH_CLOUD, msg, seq, frame.source_time)]


# ---------------------------------------------------------------------------------------------------------------
# CLI


def main_cli(args: argparse.Namespace) -> int:
    """``terrain service ros-images``: :func:`main` with the zenoh options of the command line."""
    from services.runtime.bus_flags import bus_options

    return main(args, bus_options(args))


def main(args: argparse.Namespace, bus_options: Any) -> int:
    """Build the node for the stream's sources (``--modalities``, default the bundle's; ``--methods``, default
    ``[fuse] methods``; ``--learned``) and serve it behind zenoh until stopped; returns 0."""
    from dataclasses import replace

    from services.io.bundles import read_bundle_info
    from services.runtime import bus
    from services.runtime.config import load_config

    config = load_config(getattr(args, "config", None))
    if getattr(args, "models", None) is not None:
        config = replace(config, models=args.models)
    modalities = getattr(args, "modalities", None) or read_bundle_info(config.models).modalities
    methods = getattr(args, "methods", None) or config.fuse.methods
    sources = default_sources(modalities, methods, learned=getattr(args, "learned", False))
    node = RosImagesNode(
        sources,
        jpeg_quality=getattr(args, "jpeg_quality", JPEG_QUALITY),
        overlay_step=getattr(args, "overlay_step", OVERLAY_STEP),
    )
    log.info("ros_images: sources %s", ", ".join(sources))
    return bus.serve(
        node,
        bus_options,
        max_messages=getattr(args, "max_messages", None),
        idle_timeout=getattr(args, "idle_timeout", None),
        queue_size=KEEP_FRAMES if getattr(args, "live", False) else 1024,  # live: frames (a sink, off the path)
        drop_oldest=getattr(args, "live", False),
    )
