"""``features`` service: stereo pairing by stamp, disparity, points, color/texture/range patch features.

Inputs: left/right images (raw or compressed), camera_info, odometry, ``tf_static``. A left image is paired with the
right image whose stamp is within the tolerance; images that never pair are counted (``unpaired``) and reported on
diagnostics, never silently lost. A frame waits for its camera_info and (unless ``require_pose`` is off) the
odometry up to its stamp and the camera's ``tf_static`` mount: zenoh orders messages per key, not across keys. For a
recording without a right camera the service runs in mono mode (``mono``): image-block patches, range absent
(``has_range = false`` downstream). Output: ``PatchFeatures`` on ``terrain/features``, plus disparity
(``stereo/disparity``) and a decimated point cloud (``stereo/points2``) for the viewer.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from pipeline.features.frame import FeatureConfig, StereoInput, extract_features
from schemas import codec
from schemas import topics as T
from schemas.errors import SchemaError
from schemas.images import compressed_image_array, image_array, image_msg, pointcloud_msg
from services.io.camera_info import camera_from_info
from services.io.frames import PoseHistory, baseline_from_info, pose_matrix
from services.io.messages import features_msg
from services.runtime.node import Envelope, Node, SeenSequences, out

log = logging.getLogger(__name__)

LEFT = (T.LEFT_IMAGE, T.LEFT_IMAGE_COMPRESSED)
RIGHT = (T.RIGHT_IMAGE, T.RIGHT_IMAGE_COMPRESSED)
WAIT_REPORTED = 4  # frames queued for calibration/pose before diagnostics say what they wait for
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


def _checked_pose(position, orientation, topic: str, where: str) -> np.ndarray:
    """The 4x4 pose of a Point/Vector3 and Quaternion; ValueError naming ``topic`` and field when unusable."""
    p = np.array([position.x, position.y, position.z], dtype=np.float64)
    q = np.array([orientation.x, orientation.y, orientation.z, orientation.w], dtype=np.float64)
    if not np.isfinite(p).all():
        raise ValueError(f"{topic}: {where} position is not finite ({', '.join(f'{v:g}' for v in p)})")
    norm = float(np.linalg.norm(q)) if np.isfinite(q).all() else float("nan")
    if not norm > 1e-6:
        raise ValueError(f"{topic}: {where} orientation is not a rotation (quaternion {q.tolist()})")
    return pose_matrix(position, orientation)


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
    max_pending: int = 128
    publish_clouds: bool = True
    mono: bool = False
    require_pose: bool = True

    name = "features"
    inputs = (*LEFT, *RIGHT, T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO, T.ODOM, T.TF_STATIC)
    outputs = (T.FEATURES,)
    optional_outputs = (T.DISPARITY, T.POINTS)

    def __post_init__(self) -> None:
        super().__init__()
        self.infos: dict[str, object] = {}
        self.mounts: dict[str, np.ndarray] = {}
        self.poses = PoseHistory()
        self.lefts: list[_Side] = []
        self.rights: list[_Side] = []
        self.done = SeenSequences()
        self.unpaired = 0

    def handle(self, env: Envelope) -> Iterable[Envelope]:
        """Take one input; bad ones raise ``SchemaError``/``ValueError`` naming topic and field, and are not kept."""
        topic = env.topic
        if topic in (T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO):
            msg = env.decode()
            camera_from_info(msg, topic=topic)  # refuses a calibration the pipeline cannot use, before keeping it
            self.infos[topic] = msg
        elif topic == T.TF_STATIC:
            mounts = {}
            for i, tf in enumerate(env.decode().transforms):
                where = f"transforms[{i}] ({tf.child_frame_id!r})"
                mounts[tf.child_frame_id] = _checked_pose(tf.transform.translation, tf.transform.rotation, topic, where)
            self.mounts.update(mounts)
        elif topic == T.ODOM:
            msg = env.decode()
            pose = _checked_pose(msg.pose.pose.position, msg.pose.pose.orientation, topic, "pose.pose")
            self.poses.add(codec.stamp_ns(msg.header), pose)
        else:
            msg = env.decode()
            image = decode_image(env)
            info_topic = T.LEFT_CAMERA_INFO if topic in LEFT else T.RIGHT_CAMERA_INFO
            info = self.infos.get(info_topic)
            if info is not None and info.width and info.height and image.shape[:2] != (info.height, info.width):
                raise ValueError(
                    f"{topic}: image is {image.shape[1]}x{image.shape[0]} but {info_topic} says "
                    f"{info.width}x{info.height} (fields width, height)"
                )
            side = _Side(codec.stamp_ns(msg.header), env.sequence, env.source_time, image)
            (self.lefts if topic in LEFT else self.rights).append(side)
        # zenoh keeps order per key, not across keys: a frame waits until its calibration and pose are in
        return list(self._pair())

    def _bad_frame(self, sequence: int, reason: str) -> None:
        """Count a frame refused for bad input (its other outputs and the frames around it go on)."""
        self.stats.bad += 1
        self.stats.last_error = f"features: frame {sequence}: {reason}"
        log.warning("%s", self.stats.last_error)

    def _waiting_for(self, left: _Side) -> str:
        """What a frame that is not ready waits for."""
        missing = [t for t in (T.LEFT_CAMERA_INFO, T.RIGHT_CAMERA_INFO) if t not in self.infos]
        if self.mono and T.RIGHT_CAMERA_INFO in missing:
            missing.remove(T.RIGHT_CAMERA_INFO)
        if self.require_pose and not (self.poses.stamps and self.poses.stamps[-1] >= left.stamp_ns):
            missing.append(T.ODOM)
        info = self.infos.get(T.LEFT_CAMERA_INFO)
        if self.require_pose and info is not None and info.header.frame_id not in self.mounts:
            missing.append(f"{T.TF_STATIC} ({info.header.frame_id!r})")
        return ", ".join(missing)

    def _ready(self, left: _Side) -> bool:
        """Calibration (and, unless ``require_pose`` is off, odometry up to the frame's stamp and the camera mount)."""
        info = self.infos.get(T.LEFT_CAMERA_INFO)
        if info is None or (not self.mono and T.RIGHT_CAMERA_INFO not in self.infos):
            return False
        if not self.require_pose:
            return True
        return (
            bool(self.poses.stamps) and self.poses.stamps[-1] >= left.stamp_ns and info.header.frame_id in self.mounts
        )

    def _pair(self) -> Iterable[Envelope]:
        while self.lefts:
            left = self.lefts[0]
            if not self._ready(left):
                # its calibration or pose is still queued behind it (zenoh orders per key, and under a backlog the
                # keys drift apart by seconds): wait, while fewer than max_pending frames are queued behind it
                if len(self.lefts) <= self.max_pending:
                    if len(self.lefts) >= WAIT_REPORTED:  # beyond the usual cross-key skew: say what is missing
                        note = f"{len(self.lefts)} frames wait for {self._waiting_for(left)}"
                        if note != self.stats.last_error:
                            self.stats.last_error = note
                            log.warning("features: %s", note)
                    return
                self.lefts.pop(0)  # calibration or pose never came for it: count it, go on
                self.unpaired += 1
                self.stats.dropped += 1
                self.stats.last_error = f"frame {left.sequence}: no {self._waiting_for(left)} for it"
                log.warning("features: %s", self.stats.last_error)
                continue
            if self.mono:
                self.lefts.pop(0)
                try:
                    outputs = list(self._frame(left, None))
                except (SchemaError, ValueError) as exc:
                    self._bad_frame(left.sequence, str(exc))
                    continue
                yield from outputs
                continue
            match = next((r for r in self.rights if abs(r.stamp_ns - left.stamp_ns) <= self.tolerance_ns), None)
            if match is None:
                later = any(r.stamp_ns > left.stamp_ns + self.tolerance_ns for r in self.rights)
                if len(self.lefts) > self.max_pending or later:
                    self.lefts.pop(0)  # its partner will not come: count it, go on
                    self.unpaired += 1
                    self.stats.dropped += 1
                    self.stats.last_error = (
                        f"frame {left.sequence}: left image at {left.stamp_ns} ns never paired with a right image "
                        f"within {self.tolerance_ns / 1e6:g} ms"
                    )
                    log.warning("features: %s", self.stats.last_error)
                    continue
                return
            self.lefts.pop(0)
            self.unpaired += sum(1 for r in self.rights if r.stamp_ns < match.stamp_ns)
            self.rights = [r for r in self.rights if r.stamp_ns > match.stamp_ns]
            if match.image.shape != left.image.shape:
                self._bad_frame(
                    left.sequence,
                    f"left {left.image.shape[1]}x{left.image.shape[0]} and right "
                    f"{match.image.shape[1]}x{match.image.shape[0]} images differ in size",
                )
                continue
            try:  # one bad frame must not take the outputs of the others made in this call with it
                outputs = list(self._frame(left, match))
            except (SchemaError, ValueError) as exc:
                self._bad_frame(left.sequence, str(exc))
                continue
            yield from outputs
        # right images older than every waiting left image can never pair: count and forget them
        if len(self.rights) > self.max_pending:  # keep what a waiting left may need, else the newest max_pending
            oldest = self.lefts[0].stamp_ns - self.tolerance_ns if self.lefts else None
            keep = (
                [r for r in self.rights if r.stamp_ns >= oldest]
                if oldest is not None
                else self.rights[-self.max_pending :]
            )
            self.unpaired += len(self.rights) - len(keep)
            self.rights = keep

    def _frame(self, left: _Side, right: _Side | None) -> Iterable[Envelope]:
        if not self.done.add(left.sequence):
            self.stats.duplicates += 1
            return
        info_l = self.infos[T.LEFT_CAMERA_INFO]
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
        if not (self.publish_clouds and f.has_range):
            return
        if self.listened(T.DISPARITY):
            frame_id = info_l.header.frame_id
            yield out(
                T.DISPARITY,
                disparity_msg(f.extras["disparity"], camera, baseline, left.stamp_ns, frame_id),
                left.sequence,
                t,
            )
        if self.listened(T.POINTS):
            pts = f.extras["points"][::CLOUD_STEP, ::CLOUD_STEP].reshape(-1, 3)
            pts = np.ascontiguousarray(pts[np.isfinite(pts).all(axis=1)])
            yield out(T.POINTS, pointcloud_msg(pts, stamp_ns=left.stamp_ns, frame_id="odom"), left.sequence, t)
