"""Topic names (= zenoh keys = MCAP topics) and the message type each one carries.

Names here are relative (``"stereo/left/image_raw"``); :func:`topic` puts them under a namespace
(``"rover/stereo/left/image_raw"``), except the global ``tf_static`` and ``tf``, as ROS 2 does. Names have no
leading slash, so the same string is a valid zenoh key expression; a recording names the channel as ROS 2 does
(``/rover/odom``, ``/tf_static``: ``services.io.recording_writer`` adds the slash, ``services.io.recording_reader``
strips it).

A topic has one canonical type (:data:`TOPIC_TYPES`, what a publisher should send); :data:`ACCEPTED_TYPES` lists
what a reader should also take: ground-truth labels arrive as ``Image`` (mono8) or as a lossless PNG
``CompressedImage`` (as recordings store them).

Per-modality classifier output comes in two forms: patch-wise ``PatchClasses`` on ``terrain/class/<modality>``
(what fusion consumes; range is patch-wise only) and pixel-wise ``ClassImage`` on
``terrain/class/<modality>/image`` (for the viewer; color and texture).
"""

from __future__ import annotations

import re

from schemas.errors import UnknownTopicError

__all__ = [
    "ACCEPTED_TYPES",
    "CLASS",
    "CLASS_IDS",
    "CLASS_IMAGE",
    "CLASS_POSTERIORS",
    "CLASS_OVERLAY",
    "CLASS_LEARNED",
    "DEFAULT_NAMESPACE",
    "DIAGNOSTICS",
    "DISPARITY",
    "DONE",
    "SHOWN",
    "FEATURES",
    "FEATURES_IMAGE",
    "PATCH_FEATURES",
    "FUSED",
    "FUSION_METHODS",
    "GLOBAL_TOPICS",
    "LEFT_CAMERA_INFO",
    "LEFT_DEPTH",
    "LEFT_IMAGE",
    "LEFT_IMAGE_COMPRESSED",
    "LEFT_IMAGE_RECT",
    "LEFT_IMAGE_RECT_COLOR",
    "LEFT_IMAGE_RECT_COLOR_COMPRESSED",
    "LEFT_IMAGE_RECT_COMPRESSED",
    "LATCHED_TOPICS",
    "LEARNED",
    "LEARN_MODEL",
    "LEFT_LABELS",
    "MAP",
    "MAP_CELLS",
    "MAP_OCCUPANCY",
    "MODALITIES",
    "ODOM",
    "PATCH_CLOUD",
    "POINTS",
    "RIGHT_CAMERA_INFO",
    "RIGHT_IMAGE",
    "RIGHT_IMAGE_COMPRESSED",
    "RIGHT_IMAGE_RECT",
    "RIGHT_IMAGE_RECT_COLOR",
    "RIGHT_IMAGE_RECT_COLOR_COMPRESSED",
    "RIGHT_IMAGE_RECT_COMPRESSED",
    "ROS_IMAGE_SOURCES",
    "ROS_IMAGE_TOPICS",
    "TF",
    "TF_STATIC",
    "TOPIC_TYPES",
    "WHEELS",
    "WHEEL_IMU",
    "WHEEL_STATE",
    "relative",
    "topic",
    "topic_type",
    "topic_types",
]

DEFAULT_NAMESPACE = "rover"

# source: stereo camera (live or replayed), odometry, ground truth
LEFT_IMAGE = "stereo/left/image_raw"
RIGHT_IMAGE = "stereo/right/image_raw"
LEFT_IMAGE_COMPRESSED = "stereo/left/image_raw/compressed"  # image_transport's name for the compressed stream
RIGHT_IMAGE_COMPRESSED = "stereo/right/image_raw/compressed"
# already rectified images, as stereo_image_proc publishes them (mono and colour); image_raw is preferred when both
LEFT_IMAGE_RECT = "stereo/left/image_rect"
RIGHT_IMAGE_RECT = "stereo/right/image_rect"
LEFT_IMAGE_RECT_COLOR = "stereo/left/image_rect_color"
RIGHT_IMAGE_RECT_COLOR = "stereo/right/image_rect_color"
LEFT_IMAGE_RECT_COMPRESSED = "stereo/left/image_rect/compressed"
RIGHT_IMAGE_RECT_COMPRESSED = "stereo/right/image_rect/compressed"
LEFT_IMAGE_RECT_COLOR_COMPRESSED = "stereo/left/image_rect_color/compressed"
RIGHT_IMAGE_RECT_COLOR_COMPRESSED = "stereo/right/image_rect_color/compressed"
LEFT_CAMERA_INFO = "stereo/left/camera_info"
RIGHT_CAMERA_INFO = "stereo/right/camera_info"
ODOM = "odom"
LEFT_LABELS = "stereo/left/labels"  # ground truth class ids of the left image (mono8), when a recording has it
LEFT_DEPTH = "stereo/left/depth"  # ground-truth depth of the left image (synthetic recordings): 16-bit PNG, mm

# proprioception (synthetic recordings): each wheel leg's IMU at 100 Hz, its sinkage and speed at 10 Hz
WHEELS: tuple[str, ...] = ("front_left", "front_right", "rear_left", "rear_right")
"""The rover's wheels, as ``pipeline.proprio.wheel_signals.ROVER_WHEELS`` (spelled again here; a test checks)."""
WHEEL_IMU: dict[str, str] = {w: f"wheels/{w}/imu" for w in WHEELS}
"""Per wheel its leg's ``sensor_msgs/Imu`` (linear acceleration only; orientation and rates not given)."""
WHEEL_STATE: dict[str, str] = {w: f"wheels/{w}/state" for w in WHEELS}
"""Per wheel its ``WheelState`` (sinkage, ground speed)."""
# features
DISPARITY = "stereo/disparity"
POINTS = "stereo/points2"
FEATURES = "terrain/features"
"""The frame's ``PatchFeatures`` with its pixel -> patch id image (for the stages that work on pixels)."""
PATCH_FEATURES = "terrain/features/patches"
"""The same ``PatchFeatures`` without the id image (0x0): for the stages that read patches only (range, fusion, the
learner and its head), 5 % of the bytes that each of them would otherwise receive and decode a frame."""
FEATURES_IMAGE = "terrain/features/image_rect_color"
"""The frame's left image as the features stage decoded and rectified it (``Image`` rgb8, the size of the patch
ids; a gray camera's repeated into three bands), sent only when listened to: the colour, texture and block stages
read it instead of decoding and rectifying the camera's JPEG again (stereo_image_proc's ``image_rect_color``)."""

# classifiers and fusion
MODALITIES: tuple[str, ...] = ("color", "texture", "range", "block")
"""The modalities, as ``pipeline.classes.STREAM_MODALITIES`` (spelled again here: schemas import nothing of
pipeline): the thesis's three and the learned block classifier."""
FUSION_METHODS: tuple[str, ...] = ("bayes", "meta", "data")
"""The fusion methods, as ``pipeline.classes.FUSION_METHODS``."""
CLASS: dict[str, str] = {m: f"terrain/class/{m}" for m in MODALITIES}
"""Patch-wise per-modality posteriors (``PatchClasses``)."""
CLASS_IMAGE: dict[str, str] = {m: f"terrain/class/{m}/image" for m in ("color", "texture")}
"""Pixel-wise per-modality ML labels (``ClassImage``, its ``probabilities`` empty: 0.3 MB a 640x480 frame)."""
CLASS_POSTERIORS: dict[str, str] = {m: f"terrain/class/{m}/posteriors" for m in CLASS_IMAGE}
"""Pixel-wise per-modality posteriors and labels (``ClassImage``: 32FC<k>, 3.7 MB a 640x480 frame of 3 classes)."""
FUSED: dict[str, str] = {m: f"terrain/fused/{m}" for m in FUSION_METHODS}
"""Patch-wise fused posteriors (``PatchClasses``)."""
LEARNED = "learned"
"""The near-to-far learner's remote head (thesis §5.2), classified by ``classify --modality learned``."""
LEARN_MODEL = "terrain/learn/model"
"""The learner's model after each features frame (``ModelVersion``)."""
CLASS_LEARNED = f"terrain/class/{LEARNED}"
"""Patch-wise posteriors of the learned head (``PatchClasses``, ``model_version`` set)."""
ROS_IMAGE_SOURCES: dict[str, str] = {**CLASS, LEARNED: CLASS_LEARNED, **FUSED}
"""The patch classes drawn as standard messages for Foxglove (``services.nodes.ros_images``): each modality's, the
learned head's and each fusion method's ``PatchClasses`` topic, by source name."""
CLASS_IDS: dict[str, str] = {name: f"{t}/ids" for name, t in ROS_IMAGE_SOURCES.items()}
"""Per source its class ids over the left image (``Image`` mono8, the left image's size; 255 = no patch)."""
CLASS_OVERLAY: dict[str, str] = {name: f"{t}/overlay/compressed" for name, t in ROS_IMAGE_SOURCES.items()}
"""Per source the class colours blended over the left image (``CompressedImage`` JPEG; image_transport's name for
the compressed stream of ``<source>/overlay``, which is not sent raw)."""
PATCH_CLOUD = "terrain/patches/points2"
"""Every patch of a frame as a point at its ground cell centre with ``class_<source>`` (uint8) and
``confidence_<source>`` (float32) fields per source (``PointCloud2``)."""
ROS_IMAGE_TOPICS: tuple[str, ...] = (*CLASS_IDS.values(), *CLASS_OVERLAY.values(), PATCH_CLOUD)
"""Every topic ``services.nodes.ros_images`` publishes."""
MAP_STREAMS: tuple[str, ...] = (*FUSION_METHODS, "block")
"""What the map may integrate: a fused stream, or the block classifier's own (in place of a fused output)."""


def map_stream_topic(stream: str) -> str:
    """The topic of a map stream: ``terrain/fused/<method>``, or ``terrain/class/block``."""
    if stream not in MAP_STREAMS:
        raise ValueError(f"unknown map stream {stream!r}; use one of {', '.join(MAP_STREAMS)}")
    return FUSED.get(stream) or CLASS[stream]


# map, lockstep, diagnostics
MAP = "terrain/map"
MAP_OCCUPANCY = "terrain/map/occupancy"
MAP_CELLS = "terrain/map/cells"  # cells written out of the rover-centred window (MapCells)
DONE = "terrain/done"
SHOWN = "terrain/shown"  # the view's FrameDone: the frame is in the Rerun recording (lockstep waits for it)
DIAGNOSTICS = "diagnostics"

# global (never namespaced)
TF_STATIC = "tf_static"
TF = "tf"
GLOBAL_TOPICS: frozenset[str] = frozenset({TF_STATIC, TF})
LATCHED_TOPICS: frozenset[str] = frozenset({TF_STATIC})
"""Topics offered transient local (latched) with a history of one, as tf2's static broadcaster offers ``tf_static``:
a late subscriber still gets the last message. Every other topic is volatile."""
STATE_TOPICS: frozenset[str] = frozenset(
    {TF_STATIC, TF, ODOM, LEFT_CAMERA_INFO, RIGHT_CAMERA_INFO, LEARN_MODEL, DONE, SHOWN, DIAGNOSTICS}
    | set(WHEEL_IMU.values())
    | set(WHEEL_STATE.values())
)
"""Topics that carry state rather than a frame (poses, calibration, the learner's model, what ended): a live stage
that falls behind drops whole frames (``services.runtime.live_inbox``), not these (only beyond its bound on them);
a lost one would refuse the frames after it that did come."""

_IMAGE = "sensor_msgs/msg/Image"
_PATCH_CLASSES = "terrain_msgs/msg/PatchClasses"

TOPIC_TYPES: dict[str, str] = {
    LEFT_IMAGE: _IMAGE,
    RIGHT_IMAGE: _IMAGE,
    LEFT_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    RIGHT_IMAGE_COMPRESSED: "sensor_msgs/msg/CompressedImage",
    **{name: _IMAGE for name in (LEFT_IMAGE_RECT, RIGHT_IMAGE_RECT, LEFT_IMAGE_RECT_COLOR, RIGHT_IMAGE_RECT_COLOR)},
    **{
        name: "sensor_msgs/msg/CompressedImage"
        for name in (
            LEFT_IMAGE_RECT_COMPRESSED,
            RIGHT_IMAGE_RECT_COMPRESSED,
            LEFT_IMAGE_RECT_COLOR_COMPRESSED,
            RIGHT_IMAGE_RECT_COLOR_COMPRESSED,
        )
    },
    LEFT_CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    RIGHT_CAMERA_INFO: "sensor_msgs/msg/CameraInfo",
    ODOM: "nav_msgs/msg/Odometry",
    LEFT_LABELS: _IMAGE,
    LEFT_DEPTH: "sensor_msgs/msg/CompressedImage",
    **{name: "sensor_msgs/msg/Imu" for name in WHEEL_IMU.values()},
    **{name: "rover_msgs/msg/WheelState" for name in WHEEL_STATE.values()},
    DISPARITY: "stereo_msgs/msg/DisparityImage",
    POINTS: "sensor_msgs/msg/PointCloud2",
    FEATURES: "terrain_msgs/msg/PatchFeatures",
    PATCH_FEATURES: "terrain_msgs/msg/PatchFeatures",
    FEATURES_IMAGE: _IMAGE,
    **{name: _PATCH_CLASSES for name in CLASS.values()},
    **{name: "terrain_msgs/msg/ClassImage" for name in (*CLASS_IMAGE.values(), *CLASS_POSTERIORS.values())},
    **{name: _PATCH_CLASSES for name in FUSED.values()},
    CLASS_LEARNED: _PATCH_CLASSES,
    **{name: _IMAGE for name in CLASS_IDS.values()},
    **{name: "sensor_msgs/msg/CompressedImage" for name in CLASS_OVERLAY.values()},
    PATCH_CLOUD: "sensor_msgs/msg/PointCloud2",
    LEARN_MODEL: "terrain_msgs/msg/ModelVersion",
    MAP: "grid_map_msgs/msg/GridMap",
    MAP_OCCUPANCY: "nav_msgs/msg/OccupancyGrid",
    MAP_CELLS: "terrain_msgs/msg/MapCells",
    DONE: "terrain_msgs/msg/FrameDone",
    SHOWN: "terrain_msgs/msg/FrameDone",
    DIAGNOSTICS: "diagnostic_msgs/msg/DiagnosticArray",
    TF_STATIC: "tf2_msgs/msg/TFMessage",
    TF: "tf2_msgs/msg/TFMessage",
}
"""Relative topic name -> canonical message type name, for every topic of the project."""

ACCEPTED_TYPES: dict[str, tuple[str, ...]] = {
    name: (typename, "sensor_msgs/msg/CompressedImage") if name == LEFT_LABELS else (typename,)
    for name, typename in TOPIC_TYPES.items()
}
"""Relative topic name -> the message types a reader accepts on it (the canonical one first)."""

_CHUNK = re.compile(r"^[A-Za-z0-9_\-.~]+$")  # no zenoh wildcards/specials (* $ ? #), no empty chunks


def _check_name(name: str, what: str) -> None:
    if not isinstance(name, str):
        raise ValueError(f"{what} must be a str, got {name!r}")
    if name and not all(_CHUNK.match(chunk) for chunk in name.split("/")):
        raise ValueError(
            f"{what} {name!r} is not a relative key: no leading/trailing/double '/', no '*', '$', '?', '#', spaces"
        )


def topic(name: str, namespace: str = DEFAULT_NAMESPACE) -> str:
    """The full topic (zenoh key, MCAP topic) of a relative ``name`` under ``namespace``.

    >>> topic(LEFT_IMAGE)
    'rover/stereo/left/image_raw'
    >>> topic(LEFT_IMAGE, namespace="")
    'stereo/left/image_raw'
    >>> topic(TF_STATIC, namespace="rover2")
    'tf_static'
    """
    _check_name(name, "topic name")
    if not name:
        raise ValueError("topic name must not be empty")
    _check_name(namespace, "namespace")
    if name in GLOBAL_TOPICS or not namespace:
        return name
    return f"{namespace}/{name}"


def relative(full: str, namespace: str | None = None) -> str:
    """The relative name of a full topic: ``"rover/stereo/left/image_raw"`` -> ``"stereo/left/image_raw"``.

    With ``namespace=None`` any namespace is accepted: the longest known relative name the topic ends with
    (a topic that is itself a known relative name is returned as is). With a namespace, its prefix is removed.

    Raises
    ------
    UnknownTopicError
        If ``full`` is not a known topic (under ``namespace`` when given).
    """
    _check_name(full, "topic")
    if full in GLOBAL_TOPICS:
        return full
    if namespace is not None:
        _check_name(namespace, "namespace")
        if not namespace:
            rel = full
        elif full.startswith(namespace + "/"):
            rel = full[len(namespace) + 1 :]
        else:
            raise UnknownTopicError(full)
        if rel not in TOPIC_TYPES or rel in GLOBAL_TOPICS:
            raise UnknownTopicError(full)
        return rel
    if full in TOPIC_TYPES:
        return full
    matches = [rel for rel in TOPIC_TYPES if rel not in GLOBAL_TOPICS and full.endswith("/" + rel)]
    if not matches:
        raise UnknownTopicError(full)
    return max(matches, key=len)


def topic_type(full_or_relative: str, namespace: str | None = None) -> str:
    """The message type name of a topic, relative or under any (or the given) namespace.

    >>> topic_type("rover/terrain/fused/bayes")
    'terrain_msgs/msg/PatchClasses'
    """
    return TOPIC_TYPES[relative(full_or_relative, namespace)]


def topic_types(namespace: str = DEFAULT_NAMESPACE) -> dict[str, str]:
    """Full topic -> message type name for every topic under ``namespace`` (what a recorder subscribes to)."""
    return {topic(name, namespace): typename for name, typename in TOPIC_TYPES.items()}
