"""The ``view`` service: every stage of the pipeline logged to Rerun, laid out for a rover engineer.

Entity paths mirror the topic keys (``rover/stereo/left/image_raw``, ``rover/terrain/fused/bayes`` ...), except
the class maps drawn over the left picture, which live under the left camera (``rover/stereo/left/classes/<name>``:
the color and texture classes pixel by pixel, the range classes and each fusion method's classes painted on their
patches through the features' pixel -> patch map) with the patch grid (``rover/stereo/left/patches``). Every entity
is on the ``frame`` timeline (the source frame's sequence; diagnostics on the latest frame) and the ``stamp``
timeline (the source frame's header stamp; diagnostics on the latest frame's). Class maps are ``SegmentationImage``
/ class-id boxes whose names and colours come from an ``AnnotationContext`` logged static (ids -> the message's
``class_names`` coloured as in :mod:`pipeline.classes`, 255 = unknown in grey, transparent over the picture); a
legend panel names them. Where the recording has labels, each method's patch accuracy against them (Eq. 25
truth) is plotted per frame.

3-D data lives in named transform frames, as in ROS: each 3-D entity carries a ``CoordinateFrame`` (its header's
``frame_id``), ``tf_static`` / ``tf`` and odometry become ``Transform3D`` relations between frames, and the
default blueprint's 3-D view (:mod:`services.viewer.layout`) looks from behind and above ``base_link``.

Compact by default (about 0.4 MB a frame on the bundled traverse): cameras as their JPEG/PNG bytes, depth as
16-bit PNG millimetres, class maps as uint8, the point cloud decimated, posteriors only with ``posteriors=True``.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable, Iterable
from typing import Any

import rerun as rr

from pipeline.classes import BEACH, MARS, ClassSet
from schemas import codec
from schemas import topics as T
from services.runtime.config import DEFAULT_MAX_IMAGE_PIXELS
from services.runtime.node import Envelope, Node, frame_done_msg, out
from services.viewer.cameras import IMAGE_ENTITY, CameraLogger
from services.viewer.classes import ClassesLogger
from services.viewer.convert import DEPTH_RANGE_M
from services.viewer.diagnostics import DiagnosticsLogger
from services.viewer.grid_map import MapLogger
from services.viewer.layout import blueprint
from services.viewer.learner import LearnerLogger
from services.viewer.patches import PatchFrames
from services.viewer.scene import Scene
from services.viewer.sinks import (
    DEFAULT_GRPC_PORT,
    DEFAULT_WEB_PORT,
    WebViewer,
    default_recording_name,
    grpc_url,
    open_sink,
)
from services.viewer.stereo import StereoLogger
from services.viewer.transforms import TransformLogger

log = logging.getLogger(__name__)

_POSTERIORS_OF = {T.CLASS_IMAGE[m]: T.CLASS_POSTERIORS[m] for m in T.CLASS_IMAGE}
"""The labels' topic -> the labels-and-posteriors topic, which ``posteriors=True`` takes instead."""

__all__ = ["ViewNode", "main", "main_cli"]

Handler = Callable[[Envelope, Any], None]


class ViewNode(Node):
    """Logs every visualised topic to a Rerun recording; publishes nothing but the frames shown.

    Each topic goes to the stage logger of :mod:`services.viewer` that draws it (cameras, stereo, transforms,
    classes, map, learner, diagnostics), on the time of its message.

    Parameters
    ----------
    recording : rerun.RecordingStream
        Where to log (:func:`services.viewer.sinks.open_sink`).
    namespace : str
        Topic namespace; entity paths are the full topic keys.
    world_frame : str
        Frame of 3-D entities whose header has no ``frame_id``.
    label_classes : ClassSet
        Class names of the ground-truth label ids (labels carry no names), default the beach classes.
    max_range_m : float
        Depth images are shown from 0 to this range.
    ground_boxes : str
        The fusion method whose patches are drawn as boxes on the ground in 3-D (every method is drawn over the
        picture).
    max_points : int
        The point cloud is decimated to at most this many points.
    posteriors : bool
        Also log each pixel-wise classifier's max posterior (uint8; about 0.2 MB a frame each).
    max_image_pixels : int or None
        Images (camera pictures, labels) larger than this (width x height, read from the message's header or its
        JPEG/PNG header) are not decoded: counted ``bad.too_large`` with the size and the limit, their entity
        cleared (no older picture stays under a newer frame's classes); a camera_info larger builds no rectifier.
        Default :data:`~services.runtime.config.DEFAULT_MAX_IMAGE_PIXELS`, the pipeline's; None: no limit.
    """

    name = "view"
    drains_on_stop = True  # what it has received goes into the recording before it closes
    outputs = (T.SHOWN,)
    inputs: tuple[str, ...] = (
        T.LEFT_IMAGE,
        T.RIGHT_IMAGE,
        T.LEFT_IMAGE_COMPRESSED,
        T.RIGHT_IMAGE_COMPRESSED,
        *IMAGE_ENTITY,
        T.LEFT_CAMERA_INFO,
        T.RIGHT_CAMERA_INFO,
        T.LEFT_LABELS,
        T.LEFT_DEPTH,
        T.ODOM,
        T.DISPARITY,
        T.POINTS,
        T.FEATURES,
        *T.CLASS.values(),
        *T.CLASS_IMAGE.values(),
        *T.FUSED.values(),
        T.CLASS_LEARNED,
        T.LEARN_MODEL,
        T.MAP,
        T.DIAGNOSTICS,
        T.DONE,
        T.TF_STATIC,
        T.TF,
    )

    def __init__(
        self,
        recording: rr.RecordingStream,
        *,
        namespace: str = T.DEFAULT_NAMESPACE,
        world_frame: str = "odom",
        label_classes: ClassSet = BEACH,
        max_range_m: float = DEPTH_RANGE_M,
        ground_boxes: str = "bayes",
        max_points: int = 4_000,
        posteriors: bool = False,
        max_image_pixels: int | None = DEFAULT_MAX_IMAGE_PIXELS,
    ) -> None:
        super().__init__()
        if ground_boxes not in T.FUSED:
            raise ValueError(f"ground_boxes: {ground_boxes!r} is not a fusion method {list(T.FUSED)}")
        self.rec = recording
        self._scene = Scene(recording, namespace=namespace, world_frame=world_frame, label_classes=label_classes)
        frames = PatchFrames(self._scene, n_label_classes=len(label_classes.names))
        self._classes = ClassesLogger(self._scene, frames, ground_boxes=ground_boxes, posteriors=posteriors)
        self._cameras = CameraLogger(
            self._scene, self.stats, max_image_pixels=max_image_pixels, labelled=self._classes.labels
        )
        self._stereo = StereoLogger(self._scene, max_range_m=max_range_m, max_points=max_points)
        self._transforms = TransformLogger(self._scene)
        self._map = MapLogger(self._scene, class_names=self._classes.fused_class_names)
        self._learner = LearnerLogger(self._scene)
        self._health = DiagnosticsLogger(self._scene)
        self._handlers = self._routes()
        if posteriors:  # the posteriors' topic carries the labels too: one ClassImage a frame, not two
            self.inputs = tuple(_POSTERIORS_OF.get(t, t) for t in self.inputs)
        self._scene.legend()

    def _routes(self) -> dict[str, tuple[Handler, ...]]:
        """Topic -> the loggers' handlers that draw it, in order."""
        cameras, classes = self._cameras, self._classes
        return {
            T.LEFT_IMAGE: (cameras.image,),
            T.RIGHT_IMAGE: (cameras.image,),
            T.LEFT_IMAGE_COMPRESSED: (cameras.compressed,),
            T.RIGHT_IMAGE_COMPRESSED: (cameras.compressed,),
            **{t: (cameras.compressed if t.endswith("/compressed") else cameras.image,) for t in IMAGE_ENTITY},
            T.LEFT_CAMERA_INFO: (cameras.camera_info,),
            T.RIGHT_CAMERA_INFO: (cameras.camera_info,),
            T.LEFT_LABELS: (cameras.labels,),
            T.LEFT_DEPTH: (self._stereo.depth,),
            T.DISPARITY: (self._stereo.disparity,),
            T.POINTS: (self._stereo.points,),
            T.ODOM: (self._transforms.odometry,),
            T.TF_STATIC: (self._transforms.tf,),
            T.TF: (self._transforms.tf,),
            T.FEATURES: (classes.features,),
            **{t: (classes.patch_classes,) for t in (*T.CLASS.values(), *T.FUSED.values(), T.CLASS_LEARNED)},
            **{t: (classes.class_image,) for t in (*T.CLASS_IMAGE.values(), *T.CLASS_POSTERIORS.values())},
            T.LEARN_MODEL: (self._learner.model,),
            T.MAP: (self._map.grid_map, self._health.map_shown),  # the last stage's output: camera to screen
            T.DIAGNOSTICS: (self._health.diagnostics,),
            T.DONE: (self._health.frame_done,),
        }

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """Log one message; returns the frame's ``terrain/shown`` once a ``FrameDone`` ended it (what lockstep
        waits for: everything of the frame that came before is in the recording), else nothing. Bad payloads
        raise ``SchemaError`` / ``ValueError``."""
        handlers = self._handlers.get(env.topic)
        if handlers is None:
            log.debug("view: no visualisation for %s", env.topic)
            return []
        msg = env.decode()
        self._scene.set_time(env, msg)
        for handler in handlers:
            handler(env, msg)
        if env.topic == T.DONE and (msg.stage == "map" or not msg.ok):
            shown = frame_done_msg(
                int(env.sequence),
                codec.stamp_ns(msg.header),
                stage=self.name,
                source_time=env.source_time,
                message=f"after {msg.stage}",
            )
            return [out(T.SHOWN, shown, env.sequence, env.source_time)]
        return []

    def close(self) -> None:
        """Flush everything logged so far to the sinks and disconnect them (the ``.rrd`` gets its footer)."""
        self.rec.flush()
        self.rec.disconnect()


# ---------------------------------------------------------------------------------------------------------------
# CLI


def main_cli(args: argparse.Namespace) -> int:
    """``terrain service view``: :func:`main` with the zenoh options of the command line."""
    from services.runtime.bus_flags import bus_options

    return main(args, bus_options(args))


def main(args: argparse.Namespace, bus_options: Any) -> int:
    """Open the sinks (and the web viewer with ``--web``), build the node and serve it behind zenoh until stopped;
    returns 0."""
    from services.runtime import bus

    namespace = bus_options.namespace
    web = getattr(args, "web", False)
    serve_port = getattr(args, "serve_port", DEFAULT_GRPC_PORT)
    ground_boxes = getattr(args, "ground_boxes", "bayes")
    recording = open_sink(
        save=args.save,
        spawn=args.spawn,
        connect=args.connect,
        serve=args.serve or web,
        serve_host=args.serve_host,
        serve_port=serve_port,
        default_blueprint=blueprint(namespace, ground_boxes=ground_boxes),
        recording_name=getattr(args, "recording_name", None) or default_recording_name(args.save),
    )
    classes = MARS if getattr(args, "label_classes", "beach") == "mars" else BEACH
    node = ViewNode(
        recording,
        namespace=namespace,
        world_frame=getattr(args, "world_frame", "odom"),
        label_classes=classes,
        ground_boxes=ground_boxes,
        posteriors=getattr(args, "posteriors", False),
    )
    viewer = None
    try:
        if web:
            viewer = WebViewer(
                grpc_url(args.serve_host, serve_port),
                host=args.serve_host,
                port=getattr(args, "web_port", DEFAULT_WEB_PORT),
            )
            print(f"view: open {viewer.url} in a browser", flush=True)
        # a queue that holds a few frames in flight without blocking zenoh's delivery (lockstep bounds it)
        return bus.serve(node, bus_options, idle_timeout=getattr(args, "idle_timeout", None), queue_size=4096)
    finally:
        if viewer is not None:
            viewer.close()
        node.close()
