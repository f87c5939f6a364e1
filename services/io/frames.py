"""Assemble stereo frames: left/right images paired by stamp, with their camera_info, pose and labels.

One :class:`FrameAssembler` makes every frame the pipeline sees: ``terrain train`` and ``terrain eval recording``
drive it over a recording (:func:`read_stereo_frames`; ours, or another robot's bag with ``--remap``), the
``features`` service over what the bus delivers. It is fed camera_info, ``tf_static``, odometry and images (raw
``sensor_msgs/Image`` or compressed png/jpeg) in arrival order, and gives back each frame once it is complete, or
its refusal with a named reason: images that never make a frame are counted, not silently lost. What a frame waits
for, and when it is given up, is a :class:`FramePolicy`.
"""

from __future__ import annotations

import bisect
import logging
from collections.abc import Collection, Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.features.frame import StereoInput
from pipeline.sensors.camera import PinholeCamera
from schemas import codec
from schemas import topics as T
from schemas.images import compressed_image_array, image_array
from services.io.camera_info import baseline_from_info, camera_from_info
from services.io.recording import RecordingError, open_recording

log = logging.getLogger(__name__)

IMAGE_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}
LEFT = (T.LEFT_IMAGE, T.LEFT_IMAGE_COMPRESSED)
RIGHT = (T.RIGHT_IMAGE, T.RIGHT_IMAGE_COMPRESSED)
INFOS = (T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO)
#: Every (relative) topic a :class:`FrameAssembler` takes.
FRAME_TOPICS = (*LEFT, *RIGHT, T.LEFT_LABELS, *INFOS, T.ODOM, T.TF_STATIC)

#: Refusal reasons: the right image never came within the tolerance; the calibration (or a required pose) never
#: came; the left and right images differ in size.
UNPAIRED, INCOMPLETE, MISMATCHED = "unpaired", "incomplete", "mismatched"


# ------------------------------------------------------------------------------------------------ poses


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """3x3 rotation of a unit quaternion (x, y, z, w), as ROS orders it."""
    n = np.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_matrix(position: Any, orientation: Any) -> np.ndarray:
    """4x4 transform from a geometry_msgs Point/Vector3 and Quaternion."""
    out = np.eye(4)
    out[:3, :3] = quaternion_matrix(orientation.x, orientation.y, orientation.z, orientation.w)
    out[:3, 3] = (position.x, position.y, position.z)
    return out


def checked_pose_matrix(position: Any, orientation: Any, topic: str, where: str) -> np.ndarray:
    """:func:`pose_matrix`, refusing a pose the pipeline cannot use.

    Raises
    ------
    ValueError
        Naming ``topic`` and the field (``where``): a position that is not finite, or an orientation that is no
        rotation (not finite, or a quaternion of norm ~0).
    """
    p = np.array([position.x, position.y, position.z], dtype=np.float64)
    q = np.array([orientation.x, orientation.y, orientation.z, orientation.w], dtype=np.float64)
    if not np.isfinite(p).all():
        raise ValueError(f"{topic}: {where} position is not finite ({', '.join(f'{v:g}' for v in p)})")
    norm = float(np.linalg.norm(q)) if np.isfinite(q).all() else float("nan")
    if not norm > 1e-6:
        raise ValueError(f"{topic}: {where} orientation is not a rotation (quaternion {q.tolist()})")
    return pose_matrix(position, orientation)


class PoseHistory:
    """Odometry poses by stamp, looked up at the latest pose not after a frame's stamp."""

    def __init__(self) -> None:
        self.stamps: list[int] = []
        self.poses: list[np.ndarray] = []

    #: How far back a pose may come and still be taken as a re-sent one (lockstep re-sends the frames in flight):
    #: farther back is a looped replay or a new recording, which starts a new history.
    RESEND_HORIZON_NS = 10_000_000_000

    def add(self, stamp: int, pose: np.ndarray) -> None:
        """Add a pose in stamp order (a re-sent one replaces its stamp's); time going back by more than
        ``RESEND_HORIZON_NS`` starts a new history."""
        if self.stamps and stamp < self.stamps[-1] - self.RESEND_HORIZON_NS:
            self.stamps.clear()
            self.poses.clear()
        i = bisect.bisect_left(self.stamps, stamp)
        if i < len(self.stamps) and self.stamps[i] == stamp:
            self.poses[i] = pose
            return
        self.stamps.insert(i, stamp)
        self.poses.insert(i, pose)

    def at(self, stamp: int) -> np.ndarray | None:
        """The latest pose at or before ``stamp`` (None before the first)."""
        i = bisect.bisect_right(self.stamps, stamp) - 1
        return self.poses[i] if i >= 0 else None

    def reaches(self, stamp: int) -> bool:
        """Whether a pose at or after ``stamp`` is in: odometry comes in stamp order, so the pose at ``stamp`` is
        then final."""
        return bool(self.stamps) and self.stamps[-1] >= stamp


# ------------------------------------------------------------------------------------------------ calibration, images


def camera_image(msg: Any, typename: str, topic: str) -> np.ndarray:
    """RGB (H, W, 3) uint8 of an Image or CompressedImage (gray is repeated into three bands).

    Raises
    ------
    schemas.errors.DecodeError
        For an image that cannot be decoded.
    ValueError
        Naming ``topic``, for an image that is not 8-bit RGB or mono.
    """
    img = _image_array(msg, typename, topic)
    if img.ndim == 2:  # grayscale cameras feed the RGB pipeline as three equal bands
        img = np.repeat(img[..., None], 3, axis=2)
    if img.dtype != np.uint8 or img.shape[2] != 3:
        raise ValueError(f"{topic}: the pipeline takes 8-bit RGB or mono images, got {img.dtype} {img.shape}")
    return img


def _image_array(msg: Any, typename: str, topic: str) -> np.ndarray:
    if typename.endswith("CompressedImage"):
        return compressed_image_array(msg, topic=topic)
    return image_array(msg, topic=topic)


# ------------------------------------------------------------------------------------------------ assembly


@dataclass(frozen=True)
class FramePolicy:
    """How frames are assembled: what pairs, what a frame waits for, and when it is given up.

    A frame (a left image) waits for its right image (in stereo), both camera_infos, and as set here for the
    odometry up to its stamp, its camera's ``tf_static`` mount and its labels. Each input comes in stamp order
    on its own topic, so a later message on that topic means the awaited one will not come: a right image later
    than the tolerance refuses the frame as unpaired, a later label image lets it go on without labels. A frame is
    given up when more than ``max_pending`` frames wait, and at the end of a stream.

    Attributes
    ----------
    stereo : bool
        Pair each left image with a right image; False: mono frames (``right = None``, baseline 0).
    tolerance_ns : int
        Largest |right − left| (and |labels − left|) stamp difference [ns] of one frame.
    max_pending : int
        Frames that may wait; beyond, the oldest is given up.
    wait_for_odometry, wait_for_mount : bool
        A frame waits for the odometry up to its stamp / the ``tf_static`` transform of its camera's frame.
    require_pose : bool
        A frame given up without what it waited for of its pose is refused; else it takes the latest pose at or
        before its stamp (the identity when there is none, counted ``without_pose``) and the identity mount.
    wait_for_labels : bool
        A frame waits for its label image.
    """

    stereo: bool = True
    tolerance_ns: int = 0
    max_pending: int = 128
    wait_for_odometry: bool = True
    wait_for_mount: bool = True
    require_pose: bool = True
    wait_for_labels: bool = False

    def __post_init__(self) -> None:
        if self.tolerance_ns < 0:
            raise ValueError(f"tolerance_ns must be >= 0, got {self.tolerance_ns}")
        if self.max_pending < 1:
            raise ValueError(f"max_pending must be >= 1, got {self.max_pending}")


@dataclass
class FrameStats:
    """What assembling frames saw: frames made, images that made no frame, frames without a pose, frames whose
    images disagree, and (from a recording) its metadata."""

    frames: int = 0
    unpaired: int = 0
    without_pose: int = 0
    bad: int = 0
    metadata: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Assembled:
    """A complete frame, with the publish time of its left image and its camera's frame id."""

    frame: StereoInput
    source_time: float
    frame_id: str


@dataclass(frozen=True)
class Refusal:
    """A frame given up: ``reason`` is :data:`UNPAIRED`, :data:`INCOMPLETE` or :data:`MISMATCHED`, ``detail``
    says what happened (``"left image at ... ns never paired with a right image within 5 ms"``)."""

    sequence: int
    stamp_ns: int
    reason: str
    detail: str


@dataclass
class _Image:
    stamp_ns: int
    sequence: int
    source_time: float
    image: np.ndarray


class FrameAssembler:
    """Stereo frames from camera_info, ``tf_static``, odometry and left/right (and label) images, fed in arrival
    order (:meth:`add`); see :class:`FramePolicy` for what a frame waits for.

    A frame's pose is the odometry at its stamp composed with its camera's mount (base_link → the camera_info's
    frame, from ``tf_static``); its camera and baseline come from the camera_infos. Frames are given back in the
    order of their left images.
    """

    def __init__(self, policy: FramePolicy | None = None, *, stats: FrameStats | None = None) -> None:
        self.policy = policy or FramePolicy()
        self.stats = stats if stats is not None else FrameStats()
        self.infos: dict[str, Any] = {}
        self.camera: PinholeCamera | None = None
        self.baseline = 0.0
        self.mounts: dict[str, np.ndarray] = {}
        self.poses = PoseHistory()
        self.lefts: list[_Image] = []
        self.rights: list[_Image] = []
        self.labels: list[_Image] = []

    @property
    def pending(self) -> int:
        """Frames (left images) waiting."""
        return len(self.lefts)

    # ---- inputs

    def add(
        self, topic: str, typename: str, msg: Any, *, sequence: int = 0, source_time: float = 0.0
    ) -> list[Assembled | Refusal]:
        """Take one decoded message on a relative ``topic`` (one of :data:`FRAME_TOPICS`); return the frames it
        completes and those it gives up, oldest first.

        ``sequence`` and ``source_time`` are the frame's, for an image.

        Raises
        ------
        schemas.errors.SchemaError, ValueError
            Naming topic and field, for input the pipeline cannot use (it is not kept).
        """
        if topic in INFOS:
            self._camera_info(topic, msg)
        elif topic == T.TF_STATIC:
            self._tf_static(msg)
        elif topic == T.ODOM:
            self.poses.add(codec.stamp_ns(msg.header),
                           checked_pose_matrix(msg.pose.pose.position, msg.pose.pose.orientation, topic, "pose.pose"))
        elif topic in (*LEFT, *RIGHT, T.LEFT_LABELS):
            self._image(topic, typename, msg, sequence, source_time)
        else:
            raise ValueError(f"{topic}: not an input of frame assembly ({', '.join(FRAME_TOPICS)})")
        return self._decide(flushing=False)

    def flush(self) -> list[Assembled | Refusal]:
        """The end of the stream: decide every waiting frame; images left without a frame are counted unpaired."""
        decided = self._decide(flushing=True)
        self.stats.unpaired += len(self.rights) + len(self.labels)
        self.rights.clear()
        self.labels.clear()
        return decided

    def _camera_info(self, topic: str, msg: Any) -> None:
        camera = camera_from_info(msg, topic=topic)  # refuses a calibration the pipeline cannot use, before keeping it
        if topic == T.LEFT_CAMERA_INFO:
            self.camera = camera
        elif self.policy.stereo:
            self.baseline = baseline_from_info(msg, topic=topic)
        self.infos[topic] = msg

    def _tf_static(self, msg: Any) -> None:
        mounts = {}
        for i, tf in enumerate(msg.transforms):
            where = f"transforms[{i}] ({tf.child_frame_id!r})"
            mounts[tf.child_frame_id] = checked_pose_matrix(
                tf.transform.translation, tf.transform.rotation, T.TF_STATIC, where
            )
        self.mounts.update(mounts)

    def _image(self, topic: str, typename: str, msg: Any, sequence: int, source_time: float) -> None:
        stamp = codec.stamp_ns(msg.header)
        if topic == T.LEFT_LABELS:
            self.labels.append(_Image(stamp, sequence, source_time, _image_array(msg, typename, topic)))
            return
        image = camera_image(msg, typename, topic)
        info_topic = T.LEFT_CAMERA_INFO if topic in LEFT else T.RIGHT_CAMERA_INFO
        info = self.infos.get(info_topic)
        if info is not None and info.width and info.height and image.shape[:2] != (info.height, info.width):
            raise ValueError(
                f"{topic}: image is {image.shape[1]}x{image.shape[0]} but {info_topic} says "
                f"{info.width}x{info.height} (fields width, height)"
            )
        (self.lefts if topic in LEFT else self.rights).append(_Image(stamp, sequence, source_time, image))

    # ---- what a frame waits for

    def _missing_calibration(self) -> list[str]:
        wanted = INFOS if self.policy.stereo else (T.LEFT_CAMERA_INFO,)
        return [t for t in wanted if t not in self.infos]

    def _missing_pose(self, left: _Image) -> list[str]:
        missing = []
        if self.policy.wait_for_odometry and not self.poses.reaches(left.stamp_ns):
            missing.append(T.ODOM)
        info = self.infos.get(T.LEFT_CAMERA_INFO)
        if self.policy.wait_for_mount and info is not None and info.header.frame_id not in self.mounts:
            missing.append(f"{T.TF_STATIC} ({info.header.frame_id!r})")
        return missing

    def _labels_pending(self, left: _Image) -> bool:
        """Waiting for labels that may still come: none within the tolerance, and none later either."""
        earliest = left.stamp_ns - self.policy.tolerance_ns
        return self.policy.wait_for_labels and not any(lb.stamp_ns >= earliest for lb in self.labels)

    def waiting_for(self) -> str:
        """What the oldest waiting frame still waits for, other than its right image ("" when nothing)."""
        if not self.lefts:
            return ""
        left = self.lefts[0]
        missing = self._missing_calibration() + self._missing_pose(left)
        if self._labels_pending(left):
            missing.append(T.LEFT_LABELS)
        return ", ".join(missing)

    # ---- deciding

    def _decide(self, *, flushing: bool) -> list[Assembled | Refusal]:
        decided = []
        while self.lefts:
            outcome = self._outcome(self.lefts[0], given_up=flushing or len(self.lefts) > self.policy.max_pending)
            if outcome is None:
                break
            decided.append(outcome)
        self._trim()
        return decided

    def _outcome(self, left: _Image, *, given_up: bool) -> Assembled | Refusal | None:
        """The oldest frame's outcome (it leaves the queue), or None while it waits."""
        calibration, pose = self._missing_calibration(), self._missing_pose(left)
        if (calibration or pose or self._labels_pending(left)) and not given_up:
            return None
        refused_for = calibration + (pose if self.policy.require_pose else [])
        if refused_for:
            return self._refuse(INCOMPLETE, f"no {', '.join(refused_for)} for it")
        right = None
        if self.policy.stereo:
            right = self._match(self.rights, left)
            if right is None:
                if not (given_up or any(r.stamp_ns > left.stamp_ns + self.policy.tolerance_ns for r in self.rights)):
                    return None
                return self._refuse(
                    UNPAIRED,
                    f"left image at {left.stamp_ns} ns never paired with a right image within "
                    f"{self.policy.tolerance_ns / 1e6:g} ms",
                )
        self.lefts.pop(0)
        labels = self._take(self.labels, self._match(self.labels, left))
        if right is not None:
            self._take(self.rights, right)
            if right.image.shape != left.image.shape:
                self.stats.bad += 1
                return Refusal(
                    left.sequence,
                    left.stamp_ns,
                    MISMATCHED,
                    f"left {left.image.shape[1]}x{left.image.shape[0]} and right "
                    f"{right.image.shape[1]}x{right.image.shape[0]} images differ in size",
                )
        return self._assembled(left, right, labels)

    def _refuse(self, reason: str, detail: str) -> Refusal:
        """Give up the oldest frame; its left image is counted unpaired."""
        left = self.lefts.pop(0)
        self.stats.unpaired += 1
        return Refusal(left.sequence, left.stamp_ns, reason, detail)

    def _match(self, images: list[_Image], left: _Image) -> _Image | None:
        """The first of ``images`` within the tolerance of ``left``."""
        return next((i for i in images if abs(i.stamp_ns - left.stamp_ns) <= self.policy.tolerance_ns), None)

    def _take(self, images: list[_Image], match: _Image | None) -> np.ndarray | None:
        """Remove ``match`` from ``images`` with those not after it (the older ones counted unpaired: they can
        pair no more); its image."""
        if match is None:
            return None
        self.stats.unpaired += sum(1 for i in images if i.stamp_ns < match.stamp_ns)
        images[:] = [i for i in images if i.stamp_ns > match.stamp_ns]
        return match.image

    def _assembled(self, left: _Image, right: _Image | None, labels: np.ndarray | None) -> Assembled:
        info = self.infos[T.LEFT_CAMERA_INFO]
        odom = self.poses.at(left.stamp_ns)
        if odom is None:
            self.stats.without_pose += 1
            odom = np.eye(4)
        mount = self.mounts.get(info.header.frame_id, np.eye(4))
        frame = StereoInput(
            left.sequence,
            left.stamp_ns,
            left.image,
            None if right is None else right.image,
            self.camera,
            self.baseline if right is not None else 0.0,
            odom @ mount,
            labels,
        )
        self.stats.frames += 1
        return Assembled(frame, left.source_time, info.header.frame_id)

    def _trim(self) -> None:
        """Beyond ``max_pending`` right (label) images, forget those no waiting frame can use (the newest
        ``max_pending`` when none waits), counted unpaired."""
        for images in (self.rights, self.labels):
            if len(images) <= self.policy.max_pending:
                continue
            if self.lefts:
                oldest = self.lefts[0].stamp_ns - self.policy.tolerance_ns
                keep = [i for i in images if i.stamp_ns >= oldest]
            else:
                keep = images[-self.policy.max_pending :]
            self.stats.unpaired += len(images) - len(keep)
            images[:] = keep


# ------------------------------------------------------------------------------------------------ recordings


def recording_policy(topics: Collection[str], *, max_pending: int = 32) -> FramePolicy:
    """How a recording's frames are assembled, from the (relative) topics it has: exact stamps, stereo when it has
    a right image topic; a frame waits for the odometry and mount only when the recording has them, and for
    labels when it has a labels topic; without a pose it takes the identity (counted ``without_pose``)."""
    return FramePolicy(
        stereo=bool(set(RIGHT) & set(topics)),
        tolerance_ns=0,
        max_pending=max_pending,
        wait_for_odometry=T.ODOM in topics,
        wait_for_mount=T.TF_STATIC in topics,
        require_pose=False,
        wait_for_labels=T.LEFT_LABELS in topics,
    )


def _relative_topics(topics: Iterable[str], namespace: str) -> dict[str, str]:
    """Recording topic → the relative name the assembler takes, for the topics it takes (``tf_static`` also under
    a namespace)."""
    names = {T.topic(k, namespace): k for k in FRAME_TOPICS}
    return {
        t: T.TF_STATIC if t.endswith("/" + T.TF_STATIC) else names[t]
        for t in topics
        if t in names or t.endswith("/" + T.TF_STATIC)
    }


def read_stereo_frames(
    path: str | Path,
    *,
    namespace: str = T.DEFAULT_NAMESPACE,
    remap: Mapping[str, str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    stats: FrameStats | None = None,
) -> Iterator[StereoInput]:
    """Yield one :class:`~pipeline.features.frame.StereoInput` per left image that has what the pipeline needs.

    The recording's messages go through a :class:`FrameAssembler` in log-time order with :func:`recording_policy`
    (what the ``features`` service does with what the bus delivers): a frame needs the left image, its camera_info
    and (in stereo) the right image of the same stamp; the pose is odometry (latest at or before the stamp)
    composed with ``tf_static`` base_link → the camera's frame, or the identity when the recording has neither.
    Mono recordings (no right image topic) give frames with ``right = None``. Frames are numbered in order from 0;
    refused ones are logged and counted in ``stats``.

    Raises
    ------
    RecordingError
        When the recording has no left image topic.
    schemas.errors.SchemaError, ValueError
        For a message the pipeline cannot use (naming topic and field).
    """
    stats = stats if stats is not None else FrameStats()
    rec = open_recording(path, start_ns=start_ns, end_ns=end_ns, remap=remap)
    summary = rec.summary()
    stats.metadata = {name: dict(values) for name, values in summary.metadata}
    relative = _relative_topics(summary.topics, namespace)
    if not set(LEFT) & set(relative.values()):
        left_topics = sorted(T.topic(k, namespace) for k in LEFT)
        raise RecordingError(
            f"no left image topic ({' or '.join(left_topics)}); topics are "
            f"{', '.join(sorted(summary.topics))} — use --remap",
            path=path,
        )
    assembler = FrameAssembler(recording_policy(relative.values()), stats=stats)
    sequence = 0
    for outcome in _outcomes(rec.messages(), relative, assembler):
        if isinstance(outcome, Refusal):
            log.warning("%s: frame at %d ns skipped: %s", path, outcome.stamp_ns, outcome.detail)
            continue
        yield replace(outcome.frame, sequence=sequence)
        sequence += 1
    if stats.unpaired:
        log.warning("%s: %d images never paired into a frame", path, stats.unpaired)


def _outcomes(
    messages: Iterable[Any], relative: Mapping[str, str], assembler: FrameAssembler
) -> Iterator[Assembled | Refusal]:
    """Feed a recording's messages (log-time order) to ``assembler``, then flush it: every outcome in order."""
    lefts = 0
    for m in messages:
        topic = relative.get(m.topic)
        if topic is None or (topic in (*LEFT, *RIGHT, T.LEFT_LABELS) and m.typename not in IMAGE_TYPES):
            continue
        if topic in LEFT:
            lefts += 1
        yield from assembler.add(topic, m.typename, m.decode(), sequence=lefts - 1)
    yield from assembler.flush()
