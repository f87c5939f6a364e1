"""The ``view`` service: every topic of the pipeline logged to Rerun (entity paths mirror the topics).

Entity paths mirror the topic keys (``rover/stereo/left/image_raw``, ``rover/terrain/fused/bayes`` ...), on two
timelines: ``frame`` (the source frame's sequence number) and ``stamp`` (the message header stamp). Class maps are
``SegmentationImage`` / class-id boxes whose names and colours come from an ``AnnotationContext`` logged static
(ids -> the message's ``class_names`` coloured as in :mod:`pipeline.classes`, 255 = unknown in grey).

3-D data lives in named transform frames, as in ROS: each 3-D entity carries a ``CoordinateFrame`` (its header's
``frame_id``), ``tf_static`` / ``tf`` and odometry become ``Transform3D`` relations between frames, and the
default blueprint's 3-D view looks from the world frame (``odom``). The camera pinhole connects the camera entity
(``rover/stereo/left``, parent of the image and the labels) to the camera's optical frame.

Sinks (:func:`open_sink`): an ``.rrd`` file, a spawned viewer, a remote viewer (gRPC URL) and a gRPC server bound
to loopback unless asked otherwise (``rr.serve_grpc`` would bind 0.0.0.0), any several at once.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from pipeline.classes import BEACH, GREY, MARS, UNKNOWN, ClassSet, class_colors, color_table
from pipeline.mapping.terrain_map import METHODS as MAP_METHODS  # the map layers of class ids; the rest are scalar
from schemas import codec
from schemas import topics as T
from schemas.gridmap import grid_map_layers
from schemas.images import compressed_image_array, image_array, pointcloud_array
from services.runtime.bus_flags import RERUN_GRPC_PORT
from services.runtime.node import Envelope, Node

log = logging.getLogger(__name__)

__all__ = [
    "APPLICATION_ID",
    "DEFAULT_GRPC_PORT",
    "ViewNode",
    "annotation_context",
    "blueprint",
    "main",
    "main_cli",
    "open_sink",
]

APPLICATION_ID = "terrain-fusion"
DEFAULT_GRPC_PORT = RERUN_GRPC_PORT
_PATCH_Z = 0.01  # half height of a patch box [m]
_MAX_TRAJECTORY = 100_000


# ---------------------------------------------------------------------------------------------------------------
# sinks and blueprint


def open_sink(
    *,
    save: Path | None = None,
    spawn: bool = False,
    connect: str | None = None,
    serve: bool = False,
    serve_host: str = "127.0.0.1",
    serve_port: int = DEFAULT_GRPC_PORT,
    spawn_port: int = DEFAULT_GRPC_PORT,
    default_blueprint: rrb.Blueprint | None = None,
) -> rr.RecordingStream:
    """One Rerun recording (application id ``terrain-fusion``) streaming to every requested sink at once.

    Parameters
    ----------
    save : Path, optional
        Write an ``.rrd`` file.
    spawn : bool
        Start a native viewer (listening on ``spawn_port``) and stream to it.
    connect : str, optional
        Stream to a running viewer, e.g. ``rerun+http://127.0.0.1:9876/proxy``.
    serve : bool
        Serve the recording over gRPC on ``serve_host:serve_port`` (viewers connect to
        ``rerun+http://<host>:<port>/proxy``); buffered in memory for late viewers.
    serve_host : str
        Address the server binds: loopback by default (nothing listens beyond loopback unless asked).
    default_blueprint : rerun.blueprint.Blueprint, optional
        Layout sent to every sink; :func:`blueprint` when omitted.

    Returns
    -------
    rerun.RecordingStream
        Not the global recording; pass it to :class:`ViewNode`.

    Raises
    ------
    ValueError
        When no sink is requested, or ``spawn`` and ``connect`` name the same viewer.
    """
    if not (save or spawn or connect or serve):
        raise ValueError("open_sink: no sink requested (give save, spawn, connect and/or serve)")
    rec = rr.RecordingStream(APPLICATION_ID)
    sinks: list[Any] = []
    if save is not None:
        Path(save).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(save)))
    urls: list[str] = []
    if spawn:
        rr.spawn(port=spawn_port, connect=False, recording=rec)
        urls.append(f"rerun+http://127.0.0.1:{spawn_port}/proxy")
    if connect:
        if connect in urls:
            raise ValueError(f"open_sink: connect={connect!r} is the spawned viewer already")
        urls.append(connect)
    sinks.extend(rr.GrpcSink(url) for url in urls)
    if serve:
        sinks.append(rr.GrpcServerSink(bind_ip=serve_host, port=serve_port))
        log.info("view: serving on rerun+http://%s:%d/proxy", serve_host, serve_port)
    rec.set_sinks(*sinks, default_blueprint=default_blueprint or blueprint())
    return rec


def blueprint(namespace: str = T.DEFAULT_NAMESPACE, *, world_frame: str = "odom") -> rrb.Blueprint:
    """The default layout: cameras, labels and class maps in 2-D views, points/patches/map/trajectory in one 3-D
    view (looking from ``world_frame``), time series below."""
    p = _Paths(namespace)

    def view2d(origin: str, name: str, contents: Sequence[str] | str = "$origin/**") -> rrb.Spatial2DView:
        return rrb.Spatial2DView(origin=origin, contents=contents, name=name)

    cameras = rrb.Tabs(
        view2d(p.camera(T.LEFT_IMAGE), "left + labels"),
        view2d(p.entity(T.RIGHT_IMAGE), "right"),
        view2d(p.entity(T.DISPARITY), "stereo depth"),
        view2d(p.entity(T.LEFT_LABELS), "ground truth"),
    )
    classes = rrb.Tabs(*(
        view2d(p.entity(topic), f"{modality} classes", ["$origin", "$origin/max_posterior"])
        for modality, topic in T.CLASS_IMAGE.items()
    ))
    maps = rrb.Tabs(*(view2d(p.map_layer(m), f"map: {m}") for m in MAP_METHODS))
    world = rrb.Spatial3DView(
        origin="/",
        name="world",
        contents=[
            f"{p.entity(T.POINTS)}/**",
            f"{p.entity(T.ODOM)}/**",
            f"{p.camera(T.LEFT_IMAGE)}/**",
            f"{namespace}/terrain/fused/**" if namespace else "terrain/fused/**",
            f"{p.entity(T.MAP)}/grid",
            p.entity(T.MAP_OCCUPANCY),
        ],
        spatial_information=rrb.archetypes.SpatialInformation(target_frame=world_frame),
    )
    series = rrb.Tabs(
        rrb.TimeSeriesView(origin=p.entity(T.DIAGNOSTICS), name="diagnostics"),
        rrb.TimeSeriesView(origin=f"{p.entity(T.DIAGNOSTICS)}/view/latency_ms", name="latency (ms)"),
    )
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(cameras, classes, maps),
            world,
            series,
            row_shares=[2, 3, 1],
        ),
        collapse_panels=False,
    )


# ---------------------------------------------------------------------------------------------------------------
# class colours


def annotation_context(class_names: Sequence[str]) -> rr.AnnotationContext:
    """Ids 0..k-1 -> ``class_names`` with :func:`class_colors`; 255 -> ``unknown`` in grey."""
    names = list(class_names)
    if len(names) > UNKNOWN:
        raise ValueError(f"class_names: {len(names)} classes do not fit below the unknown id {UNKNOWN}")
    infos = [rr.AnnotationInfo(id=i, label=n, color=c) for i, (n, c) in enumerate(zip(names, class_colors(names),
                                                                                         strict=True))]
    infos.append(rr.AnnotationInfo(id=UNKNOWN, label="unknown", color=GREY))
    return rr.AnnotationContext(infos)


def _class_ids(values: np.ndarray) -> np.ndarray:
    """uint8 class ids of a float array of ids; NaN / out of range -> 255."""
    v = np.asarray(values, dtype=np.float32)
    ok = np.isfinite(v) & (v >= 0) & (v < UNKNOWN)
    out = np.full(v.shape, UNKNOWN, dtype=np.uint8)
    out[ok] = v[ok].astype(np.uint8)
    return out


# ---------------------------------------------------------------------------------------------------------------
# message helpers


class _Paths:
    """Entity paths of topics under a namespace."""

    def __init__(self, namespace: str) -> None:
        self.namespace = namespace

    def entity(self, topic: str) -> str:
        return T.topic(topic, self.namespace)

    def camera(self, image_topic: str) -> str:
        """The camera entity (pinhole) of an image topic: ``rover/stereo/left``."""
        return self.entity(image_topic).rsplit("/", 1)[0]

    def map_layer(self, layer: str) -> str:
        return f"{self.entity(T.MAP)}/layers/{rr.escape_entity_path_part(layer)}"


DEPTH_RANGE_M = 8.0
"""Stereo depth shown from 0 to this range (``FeatureConfig.max_range``): beyond it the stereo is not trusted."""


def depth_mm(disparity: np.ndarray, f_times_baseline: float, max_range_m: float) -> np.ndarray:
    """(H, W) uint16 depth in millimetres Z = f T / d of a disparity image [px], 0 where the disparity is invalid
    or the depth beyond ``max_range_m`` (outliers of thousands of metres would stretch any colour scale)."""
    valid = np.isfinite(disparity) & (disparity > 0)
    depth = np.zeros(disparity.shape, dtype=np.float64)
    depth[valid] = f_times_baseline / disparity[valid]
    depth[depth > max_range_m] = 0.0
    return np.rint(1000.0 * depth).astype(np.uint16)


def _north_up(layer: np.ndarray) -> np.ndarray:
    """A world-indexed (nx, ny) map layer as an image with +x to the right and +y up (row 0 = largest y)."""
    return layer.T[::-1]


def _quaternion(q: Any) -> list[float]:
    return [float(q.x), float(q.y), float(q.z), float(q.w)]


def _rotate(q: Sequence[float], v: np.ndarray) -> np.ndarray:
    x, y, z, w = q
    u = np.array([x, y, z])
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if np.isfinite(value) else None


# ---------------------------------------------------------------------------------------------------------------
# the node


class ViewNode(Node):
    """Logs every visualised topic to a Rerun recording; publishes nothing.

    Parameters
    ----------
    recording : rerun.RecordingStream
        Where to log (:func:`open_sink`).
    namespace : str
        Topic namespace; entity paths are the full topic keys.
    world_frame : str
        Frame of 3-D entities whose header has no ``frame_id``.
    label_classes : ClassSet
        Class names of the ground-truth label ids (labels carry no names), default the beach classes.
    """

    name = "view"
    inputs: tuple[str, ...] = (
        T.LEFT_IMAGE,
        T.RIGHT_IMAGE,
        T.LEFT_IMAGE_COMPRESSED,
        T.RIGHT_IMAGE_COMPRESSED,
        T.LEFT_CAMERA_INFO,
        T.RIGHT_CAMERA_INFO,
        T.LEFT_LABELS,
        T.LEFT_DEPTH,
        T.ODOM,
        T.DISPARITY,
        T.POINTS,
        *T.CLASS.values(),
        *T.CLASS_IMAGE.values(),
        *T.FUSED.values(),
        T.MAP,
        T.MAP_OCCUPANCY,
        T.DIAGNOSTICS,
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
    ) -> None:
        super().__init__()
        self.rec = recording
        self.max_range_m = max_range_m
        self.paths = _Paths(namespace)
        self.world_frame = world_frame
        self.label_classes = label_classes
        self._contexts: dict[str, tuple[str, ...]] = {}
        self._statics: dict[str, Any] = {}
        self._trajectory: list[tuple[float, float, float]] = []
        self._map_classes: tuple[str, ...] = label_classes.names
        self._last_frame = 0
        self._counters: dict[str, tuple[float, float]] = {}
        self._handlers = {
            T.LEFT_IMAGE: self._image,
            T.RIGHT_IMAGE: self._image,
            T.LEFT_IMAGE_COMPRESSED: self._compressed,
            T.RIGHT_IMAGE_COMPRESSED: self._compressed,
            T.LEFT_CAMERA_INFO: self._camera_info,
            T.RIGHT_CAMERA_INFO: self._camera_info,
            T.LEFT_LABELS: self._labels,
            T.LEFT_DEPTH: self._depth,
            T.ODOM: self._odometry,
            T.DISPARITY: self._disparity,
            T.POINTS: self._points,
            **{t: self._patch_classes for t in (*T.CLASS.values(), *T.FUSED.values())},
            **{t: self._class_image for t in T.CLASS_IMAGE.values()},
            T.MAP: self._grid_map,
            T.MAP_OCCUPANCY: self._occupancy,
            T.DIAGNOSTICS: self._diagnostics,
            T.TF_STATIC: self._tf,
            T.TF: self._tf,
        }

    # -- driving -------------------------------------------------------------------------------------------------

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """Log one message; returns no envelopes. Bad payloads raise ``SchemaError`` / ``ValueError``."""
        handler = self._handlers.get(env.topic)
        if handler is None:
            log.debug("view: no visualisation for %s", env.topic)
            return []
        msg = env.decode()
        if env.sequence:
            self._last_frame = max(self._last_frame, int(env.sequence))
        self._set_time(env, msg)
        handler(env, msg)
        if env.source_time > 0:
            latency = 1000.0 * (time.time() - env.source_time)
            self._log(f"{self.paths.entity(T.DIAGNOSTICS)}/view/latency_ms/{env.topic}", rr.Scalars(latency))
        return []

    def close(self) -> None:
        """Flush everything logged so far to the sinks and disconnect them (the ``.rrd`` gets its footer)."""
        self.rec.flush()
        self.rec.disconnect()

    def _set_time(self, env: Envelope, msg: Any) -> None:
        """``frame`` = the envelope's sequence (the latest frame for frameless messages such as diagnostics),
        ``stamp`` = the header stamp when it has one."""
        self.rec.reset_time()
        self.rec.set_time("frame", sequence=int(env.sequence) or self._last_frame)
        header = getattr(msg, "header", None)
        if header is not None:
            ns = codec.stamp_ns(header)
            if ns > 0:
                self.rec.set_time("stamp", timestamp=np.datetime64(ns, "ns"))

    def _log(self, path: str, *archetypes: Any, static: bool = False) -> None:
        self.rec.log(path, *archetypes, static=static)

    def _frame_of(self, msg: Any) -> rr.CoordinateFrame:
        return rr.CoordinateFrame(str(msg.header.frame_id) or self.world_frame)

    def _context(self, path: str, class_names: Sequence[str]) -> None:
        """Log the annotation context of ``path`` (static) when its class names change."""
        names = tuple(str(n) for n in class_names)
        if self._contexts.get(path) != names:
            self._log(path, annotation_context(names), static=True)
            self._contexts[path] = names

    def _static_changed(self, path: str, key: Any) -> bool:
        if path in self._statics and self._statics[path] == key:
            return False
        self._statics[path] = key
        return True

    # -- cameras -------------------------------------------------------------------------------------------------

    def _image(self, env: Envelope, msg: Any) -> None:
        pixels = image_array(msg, topic=env.topic)
        self._log(self.paths.entity(env.topic), _rr_image(pixels, msg.encoding))

    def _compressed(self, env: Envelope, msg: Any) -> None:
        fmt = str(msg.format).lower()
        if "jpeg" in fmt or "jpg" in fmt:
            media = "image/jpeg"
        elif "png" in fmt:
            media = "image/png"
        else:
            raise ValueError(f"{env.topic}: unsupported compressed format {msg.format!r} (png or jpeg)")
        data = np.asarray(msg.data, dtype=np.uint8)
        if data.size == 0:
            raise ValueError(f"{env.topic}: empty compressed image")
        self._log(self.paths.entity(env.topic), rr.EncodedImage(contents=data.tobytes(), media_type=media))

    def _camera_info(self, env: Envelope, msg: Any) -> None:
        """The pinhole on the camera entity (parent of image_raw and labels), connecting it to the optical frame;
        static, logged again only when the calibration changes."""
        k = np.asarray(msg.k, dtype=np.float64)
        width, height = int(msg.width), int(msg.height)
        if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0 or width <= 0 or height <= 0:
            raise ValueError(f"{env.topic}: CameraInfo needs a finite k with fx, fy > 0 and a size, got k={k.tolist()}"
                             f" {width}x{height}")
        camera = self.paths.camera(env.topic)
        frame = str(msg.header.frame_id)
        if not self._static_changed(camera, (k.tobytes(), width, height, frame)):
            return
        pinhole = rr.Pinhole(
            image_from_camera=k.reshape(3, 3),
            width=width,
            height=height,
            camera_xyz=rr.ViewCoordinates.RDF,
            image_plane_distance=1.0,
            **({"parent_frame": frame, "child_frame": f"tf#/{camera}"} if frame else {}),
        )
        self._log(camera, pinhole, static=True)

    def _labels(self, env: Envelope, msg: Any) -> None:
        if codec.typename_of(msg) == "sensor_msgs/msg/CompressedImage":
            ids = compressed_image_array(msg, topic=env.topic)
        else:
            ids = image_array(msg, topic=env.topic)
        if ids.dtype != np.uint8 or ids.ndim != 2:
            raise ValueError(f"{env.topic}: labels must be mono8 class ids, got {ids.dtype} {ids.shape}")
        n = len(self.label_classes.names)
        unknown = (ids >= n) & (ids != UNKNOWN)
        if unknown.any():  # shown as unlabelled, counted on diagnostics; the image still goes to the viewer
            bad = sorted(int(i) for i in np.unique(ids[unknown]))
            self.stats.count("bad", "label_ids",
                             f"{env.topic}: class ids {bad} are not among the {n} classes (shown as unknown)")
            log.warning("%s", self.stats.last_error)
            ids = np.where(unknown, np.uint8(UNKNOWN), ids)
        self._context(self.paths.camera(env.topic), self.label_classes.names)
        self._log(self.paths.entity(env.topic), rr.SegmentationImage(ids, opacity=0.5))

    def _depth(self, env: Envelope, msg: Any) -> None:
        depth = compressed_image_array(msg, topic=env.topic)
        if depth.ndim != 2 or depth.dtype != np.uint16:
            raise ValueError(f"{env.topic}: depth must be a 16-bit mono PNG (mm), got {depth.dtype} {depth.shape}")
        self._log(self.paths.entity(env.topic), rr.DepthImage(depth, meter=1000.0, colormap="turbo"))

    def _disparity(self, env: Envelope, msg: Any) -> None:
        """Disparity as metric depth Z = f T / d (``DisparityImage.f``, ``.t``) where d > 0; raw disparity [px]
        when f or T is unknown."""
        disparity = image_array(msg.image, topic=env.topic)
        if disparity.ndim != 2 or disparity.dtype != np.float32:
            raise ValueError(f"{env.topic}: disparity must be 32FC1, got {msg.image.encoding!r}")
        ft = float(msg.f) * float(msg.t)
        valid = np.isfinite(disparity) & (disparity > 0)
        if ft <= 0:
            self._log(self.paths.entity(env.topic), rr.DepthImage(np.where(valid, disparity, 0).astype(np.float32),
                                                                  meter=1.0, colormap="turbo"))
            return
        self._log(self.paths.entity(env.topic), rr.DepthImage(depth_mm(disparity, ft, self.max_range_m), meter=1000.0,
                                                              colormap="turbo",
                                                              depth_range=(0.0, 1000.0 * self.max_range_m)))

    # -- 3-D -----------------------------------------------------------------------------------------------------

    def _points(self, env: Envelope, msg: Any) -> None:
        xyz = pointcloud_array(msg, topic=env.topic)
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
        self._log(self.paths.entity(env.topic), rr.Points3D(xyz, radii=0.01), self._frame_of(msg))

    def _tf(self, env: Envelope, msg: Any) -> None:
        static = env.topic == T.TF_STATIC
        for t in msg.transforms:
            child = str(t.child_frame_id)
            parent = str(t.header.frame_id)
            if not child or not parent:
                raise ValueError(f"{env.topic}: transform without frame ids ({parent!r} -> {child!r})")
            tr = t.transform
            transform = rr.Transform3D(
                translation=[tr.translation.x, tr.translation.y, tr.translation.z],
                quaternion=rr.Quaternion(xyzw=_quaternion(tr.rotation)),
                parent_frame=parent,
                child_frame=child,
            )
            self._log(f"{env.topic}/{rr.escape_entity_path_part(child)}", transform, static=static)

    def _odometry(self, env: Envelope, msg: Any) -> None:
        """The growing trajectory (odom frame) and the odom -> base_link transform."""
        pose = msg.pose.pose
        position = (float(pose.position.x), float(pose.position.y), float(pose.position.z))
        if not np.all(np.isfinite(position)):
            raise ValueError(f"{env.topic}: non-finite odometry position {position}")
        self._trajectory.append(position)
        if len(self._trajectory) > _MAX_TRAJECTORY:
            self._trajectory = self._trajectory[::2]
        path = self.paths.entity(env.topic)
        parent = str(msg.header.frame_id) or self.world_frame
        child = str(msg.child_frame_id) or "base_link"
        self._log(
            path,
            rr.LineStrips3D([self._trajectory], radii=0.02, colors=[(255, 200, 0)]),
            rr.CoordinateFrame(parent),
            rr.Transform3D(
                translation=list(position),
                quaternion=rr.Quaternion(xyzw=_quaternion(pose.orientation)),
                parent_frame=parent,
                child_frame=child,
            ),
        )

    # -- classes -------------------------------------------------------------------------------------------------

    def _patch_classes(self, env: Envelope, msg: Any) -> None:
        """Patch-wise classes as flat boxes at the cell centres, coloured by class id through the entity's own
        annotation context (the color, texture and range class spaces differ, so they share no parent)."""
        n, k = int(msg.n_patches), len(msg.class_names)
        centers = np.asarray(msg.cell_centers, dtype=np.float32)
        labels = np.asarray(msg.labels, dtype=np.uint8)
        if centers.size != 2 * n or labels.size != n:
            raise ValueError(f"{env.topic}: PatchClasses with n_patches={n} has {centers.size} cell_centers values "
                             f"(expected {2 * n}) and {labels.size} labels (expected {n})")
        if k == 0:
            raise ValueError(f"{env.topic}: PatchClasses without class_names")
        path = self.paths.entity(env.topic)
        self._context(path, msg.class_names)
        if env.topic in T.FUSED.values():
            self._map_classes = tuple(str(c) for c in msg.class_names)
        xy = centers.reshape(n, 2)
        half = 0.5 * float(msg.cell_size) if msg.cell_size > 0 else 0.1
        boxes = rr.Boxes3D(
            centers=np.column_stack((xy, np.zeros(n, dtype=np.float32))),
            half_sizes=np.tile(np.array([half, half, _PATCH_Z], dtype=np.float32), (n, 1)),
            class_ids=labels,
            fill_mode="solid",
        )
        self._log(path, boxes, self._frame_of(msg))

    def _class_image(self, env: Envelope, msg: Any) -> None:
        """ML labels as a segmentation image (argmax of the posteriors when no labels were sent) and the max
        posterior as a grey image below it."""
        k = len(msg.class_names)
        probabilities = image_array(msg.probabilities, topic=env.topic)
        if probabilities.ndim == 2:
            probabilities = probabilities[..., None]
        if probabilities.dtype != np.float32 or probabilities.shape[2] != k or k == 0:
            raise ValueError(f"{env.topic}: probabilities must be 32FC{k} for {k} classes, got "
                             f"{msg.probabilities.encoding!r}")
        finite = np.isfinite(probabilities).all(axis=2)
        if msg.labels.height and msg.labels.width:
            labels = image_array(msg.labels, topic=env.topic)
            if labels.shape != probabilities.shape[:2] or labels.dtype != np.uint8:
                raise ValueError(f"{env.topic}: labels {labels.dtype} {labels.shape} do not match probabilities "
                                 f"{probabilities.shape[:2]}")
        else:
            labels = np.where(finite, np.argmax(np.nan_to_num(probabilities, nan=-1.0), axis=2), UNKNOWN)
            labels = labels.astype(np.uint8)
        best = np.where(finite, np.nanmax(np.where(finite[..., None], probabilities, 0), axis=2), 0)
        path = self.paths.entity(env.topic)
        self._context(path.rsplit("/", 1)[0], msg.class_names)
        self._log(path, rr.SegmentationImage(labels))
        best8 = np.rint(255.0 * best).astype(np.uint8)  # a quarter of float32's bytes; 1/255 is finer than the eye
        self._log(f"{path}/max_posterior", rr.DepthImage(best8, meter=255.0, colormap="viridis",
                                                         depth_range=(0.0, 255.0)))

    # -- map -----------------------------------------------------------------------------------------------------

    def _grid_map(self, env: Envelope, msg: Any) -> None:
        """Each class-id layer as a segmentation image (+x right, +y up), other layers (cost ...) as scalar images,
        and the first class-id layer as a coloured ``GridMap`` on the ground in the 3-D view."""
        layers = grid_map_layers(msg, topic=env.topic).layers
        root = self.paths.entity(env.topic)
        self._context(f"{root}/layers", self._map_classes)
        colors = color_table(self._map_classes)
        grid_logged = False
        for name, layer in layers.items():
            image = _north_up(layer)
            path = self.paths.map_layer(name)
            if name in MAP_METHODS:
                ids = _class_ids(image)
                self._log(path, rr.SegmentationImage(ids))
                if not grid_logged:
                    self._log(f"{root}/grid", self._ground_grid(msg, ids[::-1], colors), self._frame_of(msg))
                    grid_logged = True
            else:
                self._log(path, rr.Image(np.nan_to_num(image, nan=0.0).astype(np.float32)))

    def _ground_grid(self, msg: Any, ids_y_up: np.ndarray, colors: np.ndarray) -> rr.GridMap:
        """A coloured ``rr.GridMap`` (row 0 = smallest y, as rerun lays out grid maps) at the map's pose."""
        height, width = ids_y_up.shape
        rgba = np.dstack((colors[ids_y_up], np.where(ids_y_up == UNKNOWN, 0, 200).astype(np.uint8)))
        pose = msg.info.pose
        q = _quaternion(pose.orientation)
        centre = np.array([pose.position.x, pose.position.y, pose.position.z])
        corner = centre + _rotate(q, np.array([-msg.info.length_x / 2, -msg.info.length_y / 2, 0.0]))
        return rr.GridMap(
            data=np.ascontiguousarray(rgba).tobytes(),
            format=rr.components.ImageFormat(width=width, height=height, color_model="RGBA", channel_datatype="U8"),
            cell_size=float(msg.info.resolution),
            translation=corner.tolist(),
            quaternion=rr.Quaternion(xyzw=q),
        )

    def _occupancy(self, env: Envelope, msg: Any) -> None:
        width, height = int(msg.info.width), int(msg.info.height)
        data = np.asarray(msg.data, dtype=np.int8)
        if data.size != width * height:
            raise ValueError(f"{env.topic}: OccupancyGrid {width}x{height} has {data.size} values")
        origin = msg.info.origin
        self._log(
            self.paths.entity(env.topic),
            rr.GridMap(
                data=data.tobytes(),
                format=rr.components.ImageFormat(width=width, height=height, color_model="L", channel_datatype="U8"),
                cell_size=float(msg.info.resolution),
                translation=[origin.position.x, origin.position.y, origin.position.z],
                quaternion=rr.Quaternion(xyzw=_quaternion(origin.orientation)),
                colormap=rr.components.Colormap.RvizMap,
            ),
            self._frame_of(msg),
        )

    # -- diagnostics ---------------------------------------------------------------------------------------------

    def _diagnostics(self, env: Envelope, msg: Any) -> None:
        """Every numeric KeyValue of every status as a scalar series ``diagnostics/<stage>/<key>`` (counters,
        processing and latency percentiles, accuracy_* ...), plus ``rate_hz``: frames per second from the ``in``
        counter between two reports."""
        root = self.paths.entity(T.DIAGNOSTICS)
        stamp_s = codec.stamp_ns(msg.header) / 1e9
        for status in msg.status:
            stage = "/".join(rr.escape_entity_path_part(p) for p in str(status.name).split("/") if p) or "unnamed"
            for kv in status.values:
                value = _number(kv.value)
                if value is not None:
                    self._log(f"{root}/{stage}/{rr.escape_entity_path_part(str(kv.key))}", rr.Scalars(value))
            counts = {str(kv.key): _number(kv.value) for kv in status.values}
            received = counts.get("in")
            if received is None or stamp_s <= 0:
                continue
            previous = self._counters.get(stage)
            self._counters[stage] = (stamp_s, received)
            if previous is not None and stamp_s > previous[0]:
                self._log(f"{root}/{stage}/rate_hz", rr.Scalars((received - previous[1]) / (stamp_s - previous[0])))


def _rr_image(pixels: np.ndarray, encoding: str) -> rr.Image:
    """An ``rr.Image`` of decoded pixels (RGB order already): mono, RGB, RGBA or a float/int scalar image."""
    if pixels.ndim == 2:
        return rr.Image(np.ascontiguousarray(pixels), color_model="L")
    channels = pixels.shape[2]
    if channels in (3, 4) and pixels.dtype in (np.uint8, np.uint16):
        return rr.Image(np.ascontiguousarray(pixels), color_model="RGB" if channels == 3 else "RGBA")
    if channels == 1:
        return rr.Image(np.ascontiguousarray(pixels[..., 0]), color_model="L")
    raise ValueError(f"image encoding {encoding!r} ({channels} channels) cannot be shown")


# ---------------------------------------------------------------------------------------------------------------
# CLI


def main_cli(args: argparse.Namespace) -> int:
    """``terrain service view``: :func:`main` with the zenoh options of the command line."""
    from services.runtime.bus_flags import bus_options

    return main(args, bus_options(args))


def main(args: argparse.Namespace, bus_options: Any) -> int:
    """Open the sinks, build the node and serve it behind zenoh until stopped; returns 0."""
    from services.runtime import bus

    namespace = bus_options.namespace
    world_frame = getattr(args, "world_frame", "odom")
    recording = open_sink(
        save=args.save,
        spawn=args.spawn,
        connect=args.connect,
        serve=args.serve,
        serve_host=args.serve_host,
        serve_port=getattr(args, "serve_port", DEFAULT_GRPC_PORT),
        default_blueprint=blueprint(namespace, world_frame=world_frame),
    )
    classes = MARS if getattr(args, "label_classes", "beach") == "mars" else BEACH
    node = ViewNode(recording, namespace=namespace, world_frame=world_frame, label_classes=classes)
    try:
        return bus.serve(node, bus_options, idle_timeout=getattr(args, "idle_timeout", None))
    finally:
        node.close()
