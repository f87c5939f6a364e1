"""Pose messages from 4x4 transforms: nav_msgs/Odometry, geometry_msgs/TransformStamped, tf2_msgs/TFMessage."""

from __future__ import annotations

from typing import Any

import numpy as np

from schemas.codec import header, msg_class
from schemas.codec import stamp_ns as header_stamp_ns


def quaternion_from_matrix(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (x, y, z, w) of a 3x3 rotation matrix (Shepperd's method, w >= 0)."""
    m = np.asarray(rotation, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        v = np.empty(3)
        v[i] = 0.25 * s
        v[j] = (m[j, i] + m[i, j]) / s
        v[k] = (m[k, i] + m[i, k]) / s
        q = (*v, (m[k, j] - m[j, k]) / s)
    x, y, z, w = (float(c) for c in q)
    return (x, y, z, w) if w >= 0 else (-x, -y, -z, -w)


def _pose(transform: np.ndarray) -> Any:
    x, y, z, w = quaternion_from_matrix(transform[:3, :3])
    point = msg_class("geometry_msgs/msg/Point")(*map(float, transform[:3, 3]))
    return msg_class("geometry_msgs/msg/Pose")(point, msg_class("geometry_msgs/msg/Quaternion")(x, y, z, w))


def pose_covariance(covariance: Any) -> np.ndarray:
    """A pose covariance as the 36 row-major float64 values a ``PoseWithCovariance`` carries.

    Parameters
    ----------
    covariance : array_like
        6x6 (or its 36 values, row-major), or the 6 variances of its diagonal, over x, y, z (m²) and the rotations
        about x, y, z (roll, pitch, yaw; rad²).

    Raises
    ------
    ValueError
        Naming ``covariance`` when it has another shape, is not finite or has a negative variance.
    """
    c = np.asarray(covariance, dtype=np.float64)
    if c.shape == (6,):
        c = np.diag(c)
    if c.shape not in ((6, 6), (36,)):
        raise ValueError(f"covariance must be 6x6, 36 values or 6 variances, got shape {c.shape}")
    c = c.reshape(36)
    if not np.all(np.isfinite(c)) or np.any(c[::7] < 0):
        raise ValueError("covariance must be finite with non-negative variances on its diagonal")
    return c.copy()


def odometry_msg(
    transform: np.ndarray,
    *,
    stamp_ns: int,
    frame_id: str = "odom",
    child_frame_id: str = "base_link",
    covariance: Any = None,
) -> Any:
    """``nav_msgs/msg/Odometry`` with the pose of ``child_frame_id`` in ``frame_id``; twist zero.

    Parameters
    ----------
    transform : ndarray, shape (4, 4)
        Pose of ``child_frame_id`` in ``frame_id``.
    stamp_ns : int
        Header stamp, ns.
    frame_id, child_frame_id : str
        Parent and child frames (REP 105: ``odom`` → ``base_link``).
    covariance : array_like, optional
        Pose covariance (see :func:`pose_covariance`). None: all zeros, which ROS tools read as "not known".
    """
    cov = np.zeros(36) if covariance is None else pose_covariance(covariance)
    pose = msg_class("geometry_msgs/msg/PoseWithCovariance")(_pose(np.asarray(transform)), cov)
    vec = msg_class("geometry_msgs/msg/Vector3")
    twist = msg_class("geometry_msgs/msg/Twist")(vec(0.0, 0.0, 0.0), vec(0.0, 0.0, 0.0))
    twist_cov = msg_class("geometry_msgs/msg/TwistWithCovariance")(twist, np.zeros(36))
    return msg_class("nav_msgs/msg/Odometry")(header(stamp_ns, frame_id), child_frame_id, pose, twist_cov)


def transform_stamped(transform: np.ndarray, *, stamp_ns: int, frame_id: str, child_frame_id: str) -> Any:
    """``geometry_msgs/msg/TransformStamped`` of ``child_frame_id`` in ``frame_id``."""
    t = np.asarray(transform, dtype=np.float64)
    x, y, z, w = quaternion_from_matrix(t[:3, :3])
    tf = msg_class("geometry_msgs/msg/Transform")(
        msg_class("geometry_msgs/msg/Vector3")(*map(float, t[:3, 3])),
        msg_class("geometry_msgs/msg/Quaternion")(x, y, z, w),
    )
    return msg_class("geometry_msgs/msg/TransformStamped")(header(stamp_ns, frame_id), child_frame_id, tf)


def odometry_transform(odometry: Any) -> Any:
    """The ``geometry_msgs/msg/TransformStamped`` an odometry message states, as an odometry node broadcasts it on
    ``/tf``: ``child_frame_id`` in the header's frame, at the header stamp, translation and rotation = the pose."""
    p, q = odometry.pose.pose.position, odometry.pose.pose.orientation
    tf = msg_class("geometry_msgs/msg/Transform")(
        msg_class("geometry_msgs/msg/Vector3")(float(p.x), float(p.y), float(p.z)),
        msg_class("geometry_msgs/msg/Quaternion")(float(q.x), float(q.y), float(q.z), float(q.w)),
    )
    head = header(header_stamp_ns(odometry.header), odometry.header.frame_id)
    return msg_class("geometry_msgs/msg/TransformStamped")(head, odometry.child_frame_id, tf)


def tf_message(transforms: list[Any]) -> Any:
    """``tf2_msgs/msg/TFMessage`` of TransformStamped messages."""
    return msg_class("tf2_msgs/msg/TFMessage")(transforms)
