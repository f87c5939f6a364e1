"""Pose messages from 4x4 transforms: nav_msgs/Odometry, geometry_msgs/TransformStamped, tf2_msgs/TFMessage."""

from __future__ import annotations

from typing import Any

import numpy as np

from schemas.codec import header, msg_class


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


def odometry_msg(
    transform: np.ndarray, *, stamp_ns: int, frame_id: str = "odom", child_frame_id: str = "base_link"
) -> Any:
    """``nav_msgs/msg/Odometry`` with the pose of ``child_frame_id`` in ``frame_id`` (covariance and twist zero)."""
    pose = msg_class("geometry_msgs/msg/PoseWithCovariance")(_pose(np.asarray(transform)), np.zeros(36))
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


def tf_message(transforms: list[Any]) -> Any:
    """``tf2_msgs/msg/TFMessage`` of TransformStamped messages."""
    return msg_class("tf2_msgs/msg/TFMessage")(transforms)
