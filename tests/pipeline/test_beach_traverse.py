"""Tests of the straight beach traverse (pipeline.beach.traverse): stamps, poses, odometry drift, transforms."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.beach import BeachConfig, BeachTraverse, base_to_optical
from pipeline.sensors.stereo import OPTICAL_TO_BODY

CFG = {"frame_count": 10, "world_ahead": 8.0, "render_scale": 0.25, "speed": 0.2, "frame_rate": 2.0}


@pytest.fixture(scope="module")
def trav() -> BeachTraverse:
    return BeachTraverse(BeachConfig.from_dict(CFG))


@pytest.fixture(scope="module")
def frames(trav):
    return [trav.frame(0), trav.frame(9)]


def test_frames_and_stamps(trav, frames):
    first, last = frames
    assert len(trav) == 10
    assert (first.sequence, first.stamp_ns) == (0, 0)
    assert (last.sequence, last.stamp_ns) == (9, 4_500_000_000)
    assert first.left.shape == (120, 160, 3) and first.right.shape == (120, 160, 3)
    assert first.camera.fx == pytest.approx(160.0)
    with pytest.raises(ValueError, match="sequence"):
        trav.frame(10)


def test_straight_line_at_constant_speed(trav, frames):
    first, last = frames
    assert last.true_pose.x - first.true_pose.x == pytest.approx(0.2 * 4.5)
    assert last.true_pose.y == first.true_pose.y == 0.0
    z = trav.scene.ground_at(np.array([last.true_pose.x]), np.array([0.0]))[0]
    assert last.true_pose.z == pytest.approx(float(z))


def test_odometry_drifts_deterministically(trav, frames):
    first, last = frames
    assert first.odom_pose.x == first.true_pose.x and first.odom_pose.yaw == first.true_pose.yaw
    s = 0.9 * 1.01
    assert last.odom_pose.yaw == pytest.approx(0.002 * s)
    assert last.odom_pose.x == pytest.approx(1.0 + math.sin(0.002 * s) / 0.002, abs=1e-9)
    assert last.odom_pose.y == pytest.approx((1 - math.cos(0.002 * s)) / 0.002, abs=1e-9)
    assert last.odom_pose.x - last.true_pose.x == pytest.approx(0.009, abs=1e-4)  # 1 % scale error
    assert BeachTraverse(trav.config, scene=trav.scene).odom_pose(9) == last.odom_pose


def test_training_frames_and_sun_motion(trav, frames):
    first, last = frames
    assert list(trav.training_frames) == [0, 1, 2]
    assert first.training and not last.training
    assert first.sun_azimuth == pytest.approx(math.radians(110))
    assert last.sun_azimuth == pytest.approx(math.radians(140))
    assert last.sun_elevation < first.sun_elevation


def test_static_camera_transform(frames):
    cfg = BeachConfig()
    left, right = base_to_optical(cfg), base_to_optical(cfg, camera="right")
    assert np.allclose(left[:3, 3], (0.0, 0.095, 0.63)) and np.allclose(right[:3, 3], (0.0, -0.095, 0.63))
    rot = left[:3, :3]
    assert np.allclose(rot @ rot.T, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
    axis = rot @ np.array([0.0, 0.0, 1.0])  # optical z in base_link: forward and down by the pitch
    assert math.degrees(math.atan2(-axis[2], axis[0])) == pytest.approx(20.26, abs=0.01)
    assert np.allclose(rot @ np.array([1.0, 0.0, 0.0]), OPTICAL_TO_BODY[:, 0])  # optical x = body right
    # the right camera sits +baseline along the left camera's optical x
    offset = np.linalg.inv(left) @ np.append(right[:3, 3], 1.0)
    assert np.allclose(offset[:3], (0.19, 0.0, 0.0))
    assert np.allclose(frames[0].base_to_left, left)
