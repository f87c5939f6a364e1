"""Assemble recorded messages into stereo frames: left/right images paired by stamp, camera_info, odometry, TF, labels.

This is how ``terrain train`` and ``terrain eval recording`` read a traverse (ours, or another robot's bag with
``--remap``). Images may be raw (``sensor_msgs/Image``) or compressed (png/jpeg). Frames whose partner never comes
are counted, not silently lost.
"""

from __future__ import annotations

import bisect
import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.features.frame import StereoInput
from schemas import topics as T
from schemas.images import compressed_image_array, image_array
from services.io.camera_info import camera_from_info
from services.io.recording import RecordingError, open_recording

log = logging.getLogger(__name__)

IMAGE_TYPES = {"sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"}
_SLOTS = {(True, False, False): "left", (False, True, False): "right", (False, False, True): "labels"}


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


@dataclass
class FrameStats:
    """What assembling frames saw: frames made, images without a partner, frames without a pose."""

    frames: int = 0
    unpaired: int = 0
    without_pose: int = 0
    metadata: dict = field(default_factory=dict)


@dataclass
class _Pending:
    left: np.ndarray | None = None
    right: np.ndarray | None = None
    labels: np.ndarray | None = None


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
        i = bisect.bisect_right(self.stamps, stamp) - 1
        return self.poses[i] if i >= 0 else None


def _image(msg: Any, typename: str, topic: str) -> np.ndarray:
    if typename == "sensor_msgs/msg/CompressedImage":
        return compressed_image_array(msg, topic=topic)
    return image_array(msg, topic=topic)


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

    A frame needs the left image, its camera_info and (in stereo) the right image of the same stamp; the pose is
    odometry (latest at or before the stamp) composed with ``tf_static`` base_link → the camera's frame, or the
    identity with a warning when the recording has neither. Mono recordings (no right image topic) give frames with
    ``right = None``.
    """
    stats = stats if stats is not None else FrameStats()
    rec = open_recording(path, start_ns=start_ns, end_ns=end_ns, remap=remap)
    summary = rec.summary()
    stats.metadata = {name: dict(values) for name, values in summary.metadata}
    names = {
        k: T.topic(k, namespace)
        for k in (
            T.LEFT_IMAGE,
            T.RIGHT_IMAGE,
            T.LEFT_IMAGE_COMPRESSED,
            T.RIGHT_IMAGE_COMPRESSED,
            T.LEFT_CAMERA_INFO,
            T.RIGHT_CAMERA_INFO,
            T.ODOM,
            T.LEFT_LABELS,
        )
    }
    present = set(summary.topics)
    left_topics = {names[T.LEFT_IMAGE], names[T.LEFT_IMAGE_COMPRESSED]}
    right_topics = {names[T.RIGHT_IMAGE], names[T.RIGHT_IMAGE_COMPRESSED]}
    if not left_topics & present:
        raise RecordingError(
            f"no left image topic ({' or '.join(sorted(left_topics))}); topics are "
            f"{', '.join(sorted(present))} — use --remap",
            path=path,
        )
    stereo = bool(right_topics & present)
    pending: dict[int, _Pending] = {}
    poses = PoseHistory()
    infos: dict[str, Any] = {}
    base_to_camera: dict[str, np.ndarray] = {}
    sequence = 0

    def complete(p: _Pending) -> bool:
        return p.left is not None and (p.right is not None or not stereo)

    def emit(stamp: int, p: _Pending) -> StereoInput | None:
        nonlocal sequence
        info_l = infos.get(names[T.LEFT_CAMERA_INFO])
        if info_l is None:
            log.warning("%s: frame at %d has no camera_info yet; skipped", path, stamp)
            stats.unpaired += 1
            return None
        camera = camera_from_info(info_l, topic=names[T.LEFT_CAMERA_INFO])
        baseline = baseline_from_info(infos.get(names[T.RIGHT_CAMERA_INFO])) if stereo else 0.0
        odom = poses.at(stamp)
        if odom is None:
            stats.without_pose += 1
            odom = np.eye(4)
        mount = base_to_camera.get(info_l.header.frame_id, np.eye(4))
        frame = StereoInput(
            sequence, stamp, p.left, p.right if stereo else None, camera, baseline, odom @ mount, p.labels
        )
        sequence += 1
        stats.frames += 1
        return frame

    def finish(before: int | None) -> Iterator[StereoInput]:
        """Emit (or count as unpaired) the pending stamps older than ``before`` (all of them when None): a
        recording is in log-time order, so once a later stamp shows up every message of an older one is in."""
        for s in sorted(pending):
            if before is not None and s >= before:
                break
            q = pending.pop(s)
            if not complete(q):
                stats.unpaired += 1
                continue
            frame = emit(s, q)
            if frame is not None:
                yield frame

    for m in rec.messages():
        yield from finish(m.log_time_ns)
        if m.topic == T.TF_STATIC or m.topic.endswith("/" + T.TF_STATIC):
            for tf in m.decode().transforms:
                base_to_camera[tf.child_frame_id] = pose_matrix(tf.transform.translation, tf.transform.rotation)
            continue
        if m.topic == names[T.ODOM]:
            msg = m.decode()
            poses.add(_stamp(msg), pose_matrix(msg.pose.pose.position, msg.pose.pose.orientation))
            continue
        if m.topic in (names[T.LEFT_CAMERA_INFO], names[T.RIGHT_CAMERA_INFO]):
            infos[m.topic] = m.decode()
            continue
        slot = _SLOTS.get((m.topic in left_topics, m.topic in right_topics, m.topic == names[T.LEFT_LABELS]))
        if slot is None or m.typename not in IMAGE_TYPES:
            continue
        msg = m.decode()
        img = _image(msg, m.typename, m.topic)
        if slot != "labels" and img.ndim == 2:  # grayscale cameras feed the RGB pipeline as three equal bands
            img = np.repeat(img[..., None], 3, axis=2)
        setattr(pending.setdefault(_stamp(msg), _Pending()), slot, img)
    yield from finish(None)
    if stats.unpaired:
        log.warning("%s: %d images never paired into a frame", path, stats.unpaired)


def _stamp(msg: Any) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def baseline_from_info(info_r: Any) -> float:
    """Baseline from the right camera_info's P: P[0, 3] = -fx * b (ROS stereo convention)."""
    if info_r is None:
        raise RecordingError("stereo frame without the right camera_info", path="<stream>")
    p = np.asarray(info_r.p, dtype=np.float64).reshape(3, 4)
    if p[0, 0] <= 0 or p[0, 3] >= 0:
        raise RecordingError(f"right camera_info P has no baseline (P[0,3] = {p[0, 3]})", path="<stream>")
    return float(-p[0, 3] / p[0, 0])
