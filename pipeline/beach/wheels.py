"""What the rover's wheels feel along a beach traverse: each wheel's terrain, vibration and sinkage at 100 Hz."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.beach.traverse import BeachTraverse, Pose2D
from pipeline.classes import BEACH, UNKNOWN
from pipeline.proprio.wheel_signals import IMU_RATE_HZ, wheel_sinkage, wheel_vibration

__all__ = ["ROVER_WHEELS", "WheelTrack", "wheel_point", "wheel_tracks"]

ROVER_WHEELS: dict[str, tuple[float, float]] = {
    "front_left": (0.3, 0.25),
    "front_right": (0.3, -0.25),
    "rear_left": (-0.3, 0.25),
    "rear_right": (-0.3, -0.25),
}
"""Wheel contact points in base_link (x forward, y left), metres: a rover 0.6 m long and 0.5 m wide."""


@dataclass(frozen=True)
class WheelTrack:
    """One wheel over the traverse, one entry per IMU sample (T,): time since the first frame (s), the true terrain
    class under it (BEACH ids), its speed (m/s), its leg's vertical vibration (m/s², gravity removed), its sinkage (m)
    and where the rover's odometry puts it, (T, 2) world metres."""

    time_s: np.ndarray
    classes: np.ndarray
    speed: np.ndarray
    vibration: np.ndarray
    sinkage: np.ndarray
    odom_xy: np.ndarray


def wheel_point(pose: Pose2D, wheel: tuple[float, float]) -> np.ndarray:
    """World (x, y) of a wheel at a pose of base_link."""
    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    return np.array([pose.x + c * wheel[0] - s * wheel[1], pose.y + s * wheel[0] + c * wheel[1]])


def _along(poses: list[Pose2D], wheel: tuple[float, float], frame_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(T, 2) positions of a wheel at times ``t``, interpolated between its positions at the frames."""
    at = np.array([wheel_point(p, wheel) for p in poses])
    return np.column_stack([np.interp(t, frame_t, at[:, k]) for k in (0, 1)])


def wheel_tracks(traverse: BeachTraverse, *, seed: int) -> dict[str, WheelTrack]:
    """Every wheel's :class:`WheelTrack` from the first frame to the last (deterministic in ``seed``): the true
    path gives the terrain (off the strip: sand), the odometry where the rover believes the wheel is."""
    c = traverse.config
    n = int((c.frame_count - 1) / c.frame_rate * IMU_RATE_HZ) + 1
    t = np.arange(n) / IMU_RATE_HZ
    frame_t = np.arange(c.frame_count) / c.frame_rate
    true = [traverse.true_pose(i) for i in range(c.frame_count)]
    odom = [traverse.odom_pose(i) for i in range(c.frame_count)]
    rng = np.random.default_rng(seed)
    tracks = {}
    for name, wheel in ROVER_WHEELS.items():
        world = _along(true, wheel, frame_t, t)
        classes = traverse.scene.class_at(world[:, 0], world[:, 1]).astype(np.int64)
        classes[classes == UNKNOWN] = BEACH.index("sand")
        speed = np.full(n, c.speed)
        vibration = wheel_vibration(classes, speed, names=BEACH.names, rng=rng)
        sinkage = wheel_sinkage(classes, names=BEACH.names, rng=rng)
        tracks[name] = WheelTrack(t, classes, speed, vibration, sinkage, _along(odom, wheel, frame_t, t))
    return tracks
