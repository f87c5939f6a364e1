"""``features`` service: stereo pairing by stamp, disparity, points, color/texture/range patch features.

Inputs: left/right images (raw or compressed), camera_info, odometry, ``tf_static``. A left image is paired with the
right image whose stamp is within the tolerance; images that never pair are counted (``unpaired``) and reported on
diagnostics, never silently lost. Without a right camera (no right camera_info seen) the service runs in mono mode:
image-block patches, range absent (``has_range = false`` downstream). Output: ``PatchFeatures`` on
``terrain/features``, plus disparity (``stereo/disparity``) and a decimated point cloud (``stereo/points2``) for the
viewer.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from pipeline.frame import FeatureConfig, StereoInput, extract_features
from schemas import topics as T
from schemas.images import camera_from_info, compressed_image_array, image_array, image_msg, pointcloud_msg
from services.frames import PoseHistory, baseline_from_info, pose_matrix
from services.messages import features_msg
from services.node import Envelope, Node, SeenSequences, out

log = logging.getLogger(__name__)

LEFT = (T.LEFT_IMAGE, T.LEFT_IMAGE_COMPRESSED)
RIGHT = (T.RIGHT_IMAGE, T.RIGHT_IMAGE_COMPRESSED)
CLOUD_STEP = 4  # every 4th pixel in each direction goes into the viewer's point cloud


def decode_image(env: Envelope) -> np.ndarray:
    """RGB (H, W, 3) uint8 of an Image or CompressedImage envelope (gray is repeated into three bands)."""
    msg = env.decode()
    img = (
        compressed_image_array(msg, topic=env.topic)
        if env.typename.endswith("CompressedImage")
        else image_array(msg, topic=env.topic)
    )
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.dtype != np.uint8 or img.shape[2] != 3:
        raise ValueError(f"{env.topic}: the pipeline takes 8-bit RGB or mono images, got {img.dtype} {img.shape}")
    return img


@dataclass
class _Side:
    stamp_ns: int
    sequence: int
    source_time: float
    image: np.ndarray


@dataclass
class FeaturesNode(Node):
    """Pairs stereo images and extracts a frame's features."""

    config: FeatureConfig = field(default_factory=FeatureConfig)
    tolerance_ns: int = 5_000_000
    max_pending: int = 8
    publish_clouds: bool = True

    name = "features"
    inputs = (*LEFT, *RIGHT, T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO, T.ODOM, T.TF_STATIC)

    def __post_init__(self) -> None:
        super().__init__()
        self.infos: dict[str, object] = {}
        self.mounts: dict[str, np.ndarray] = {}
        self.poses = PoseHistory()
        self.lefts: list[_Side] = []
        self.rights: list[_Side] = []
        self.done = SeenSequences()
        self.unpaired = 0

    @property
    def stereo(self) -> bool:
        """True once a right camera_info has been seen."""
        return T.RIGHT_CAMERA_INFO in self.infos

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        topic = env.topic
        if topic in (T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO):
            self.infos[topic] = env.decode()
            return []
        if topic == T.TF_STATIC:
            for tf in env.decode().transforms:
                self.mounts[tf.child_frame_id] = pose_matrix(tf.transform.translation, tf.transform.rotation)
            return []
        if topic == T.ODOM:
            msg = env.decode()
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            self.poses.add(stamp, pose_matrix(msg.pose.pose.position, msg.pose.pose.orientation))
            return []
        msg = env.decode()
        side = _Side(
            msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec,
            env.sequence,
            env.source_time,
            decode_image(env),
        )
        (self.lefts if topic in LEFT else self.rights).append(side)
        return list(self._pair())

    def _pair(self) -> Iterable[Envelope]:
        while self.lefts:
            left = self.lefts[0]
            if not self.stereo:
                self.lefts.pop(0)
                yield from self._frame(left, None)
                continue
            match = next((r for r in self.rights if abs(r.stamp_ns - left.stamp_ns) <= self.tolerance_ns), None)
            if match is None:
                if len(self.lefts) > self.max_pending or any(
                    r.stamp_ns > left.stamp_ns + self.tolerance_ns for r in self.rights
                ):
                    self.lefts.pop(0)  # its partner will not come: count it, go on
                    self.unpaired += 1
                    self.stats.last_error = f"left image at {left.stamp_ns} ns never paired"
                    log.warning("features: %s", self.stats.last_error)
                    continue
                return
            self.lefts.pop(0)
            stale = [r for r in self.rights if r.stamp_ns < match.stamp_ns]
            self.unpaired += len(stale)
            self.rights = [r for r in self.rights if r.stamp_ns > match.stamp_ns]
            yield from self._frame(left, match)
        if len(self.rights) > self.max_pending:
            self.unpaired += len(self.rights) - self.max_pending
            self.rights = self.rights[-self.max_pending :]

    def _frame(self, left: _Side, right: _Side | None) -> Iterable[Envelope]:
        if not self.done.add(left.sequence):
            self.stats.duplicates += 1
            return
        info_l = self.infos.get(T.LEFT_CAMERA_INFO)
        if info_l is None:
            raise ValueError(f"frame {left.sequence}: no left camera_info received yet")
        camera = camera_from_info(info_l, topic=T.LEFT_CAMERA_INFO)
        baseline = baseline_from_info(self.infos[T.RIGHT_CAMERA_INFO]) if right is not None else 0.0
        odom = self.poses.at(left.stamp_ns)
        pose = (np.eye(4) if odom is None else odom) @ self.mounts.get(info_l.header.frame_id, np.eye(4))
        frame = StereoInput(
            left.sequence, left.stamp_ns, left.image, None if right is None else right.image, camera, baseline, pose
        )
        f = extract_features(frame, self.config)
        t = left.source_time
        yield out(T.FEATURES, features_msg(f, camera_to_world=pose, source_time=t), left.sequence, t)
        if self.publish_clouds and f.has_range:
            frame_id = info_l.header.frame_id
            yield out(
                T.DISPARITY,
                image_msg(np.nan_to_num(f.extras["disparity"], nan=0.0), stamp_ns=left.stamp_ns, frame_id=frame_id),
                left.sequence,
                t,
            )
            pts = f.extras["points"][::CLOUD_STEP, ::CLOUD_STEP].reshape(-1, 3)
            pts = np.ascontiguousarray(pts[np.isfinite(pts).all(axis=1)])
            yield out(T.POINTS, pointcloud_msg(pts, stamp_ns=left.stamp_ns, frame_id="odom"), left.sequence, t)
