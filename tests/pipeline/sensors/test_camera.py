"""Pinhole cameras and stereo rigs: projection, CameraInfo, rectification maps and Q."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.sensors.camera import PinholeCamera, StereoRig

CAM = PinholeCamera(width=640, height=480, fx=500.0, fy=500.0, cx=319.5, cy=239.5)


def test_project_pinhole_and_behind_camera():
    uv = CAM.project(np.array([[0.0, 0.0, 2.0], [1.0, -0.5, 2.0], [0.0, 0.0, -1.0]]))
    np.testing.assert_allclose(uv[:2], [[319.5, 239.5], [569.5, 114.5]])
    assert np.all(np.isnan(uv[2]))
    np.testing.assert_allclose(CAM.K, [[500, 0, 319.5], [0, 500, 239.5], [0, 0, 1]])


def test_distorted_projection_round_trips_through_rays():
    cam = PinholeCamera(width=640, height=480, fx=500, fy=505, cx=320, cy=240, distortion=(-0.2, 0.05, 1e-3, -1e-3, 0))
    rng = np.random.default_rng(0)
    pts = np.column_stack((rng.uniform(-0.5, 0.5, (100, 2)), np.ones(100))) * rng.uniform(1, 5, (100, 1))
    uv = cam.project(pts)
    rays = cam.rays(uv)
    np.testing.assert_allclose(rays, pts / np.linalg.norm(pts, axis=1, keepdims=True), atol=1e-6)


def test_from_camera_info_dict_and_skew_refused():
    info = {"width": 640, "height": 480, "k": CAM.K.ravel().tolist(), "d": [0.0] * 5}
    assert PinholeCamera.from_camera_info(info) == CAM
    info["k"] = [500, 3, 319.5, 0, 500, 239.5, 0, 0, 1]
    with pytest.raises(ValueError, match="skew"):
        PinholeCamera.from_camera_info(info)


def test_parallel_rig_rectification_is_identity_and_q_gives_depth():
    rig = StereoRig.parallel(CAM, 0.19)  # the Videre head's 19 cm baseline (Table D-5)
    rect = rig.rectify_maps()
    assert rig.rectify_maps() is rect  # cached
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    np.testing.assert_allclose(rect.left_map[0], u, atol=1e-3)
    np.testing.assert_allclose(rect.right_map[1], v, atol=1e-3)
    assert rect.baseline == pytest.approx(0.19)
    # a disparity of d px at the principal point is depth f b / d
    x, y, z, w = rect.Q @ np.array([319.5, 239.5, 20.0, 1.0])
    assert z / w == pytest.approx(500 * 0.19 / 20)
    assert abs(x / w) < 1e-9 and abs(y / w) < 1e-9


def test_general_rig_rectifies_rows_and_recovers_points():
    rng = np.random.default_rng(5)
    left = PinholeCamera(width=640, height=480, fx=510, fy=508, cx=322, cy=236, distortion=(-0.1, 0.02, 0, 0, 0))
    right = PinholeCamera(width=640, height=480, fx=505, fy=503, cx=318, cy=242, distortion=(-0.08, 0.01, 0, 0, 0))
    rvec = np.array([0.01, -0.02, 0.005])
    rotation, _ = cv2.Rodrigues(rvec)
    translation = np.array([-0.12, 0.002, 0.001])
    rig = StereoRig(left, right, rotation, translation)
    rect = rig.rectify_maps()
    pts_l = np.column_stack((rng.uniform(-1, 1, (50, 2)), rng.uniform(3, 8, 50)))
    pts_r = pts_l @ rotation.T + translation
    ul = cv2.undistortPoints(left.project(pts_l).reshape(-1, 1, 2), left.K, left.D, R=rect.R1, P=rect.P1)
    ur = cv2.undistortPoints(right.project(pts_r).reshape(-1, 1, 2), right.K, right.D, R=rect.R2, P=rect.P2)
    ul, ur = ul.reshape(-1, 2), ur.reshape(-1, 2)
    np.testing.assert_allclose(ul[:, 1], ur[:, 1], atol=1e-6)  # same row after rectification
    disparity = ul[:, 0] - ur[:, 0]
    hom = np.column_stack((ul, disparity, np.ones(50))) @ rect.Q.T
    rebuilt = hom[:, :3] / hom[:, 3:]
    np.testing.assert_allclose(rebuilt, pts_l @ rect.R1.T, atol=1e-6)


def test_from_camera_info_pair_matches_the_motion():
    rect_rot, _ = cv2.Rodrigues(np.array([0.0, 0.03, 0.0]))
    p_left = np.hstack((CAM.K, np.zeros((3, 1))))
    p_right = p_left.copy()
    p_right[0, 3] = -500 * 0.2
    li = dict(width=640, height=480, k=CAM.K.ravel(), d=np.zeros(5), r=rect_rot.ravel(), p=p_left.ravel())
    ri = dict(width=640, height=480, k=CAM.K.ravel(), d=np.zeros(5), r=np.eye(3).ravel(), p=p_right.ravel())
    rig = StereoRig.from_camera_info(li, ri)
    assert rig.baseline == pytest.approx(0.2)
    np.testing.assert_allclose(rig.rotation, rect_rot)
    np.testing.assert_allclose(rig.translation, [-0.2, 0, 0])


def test_invalid_arguments_raise():
    with pytest.raises(ValueError, match="fx"):
        PinholeCamera(width=10, height=10, fx=0, fy=1, cx=0, cy=0)
    with pytest.raises(ValueError, match="baseline"):
        StereoRig.parallel(CAM, -1.0)
    with pytest.raises(ValueError, match="rotation"):
        StereoRig(CAM, CAM, np.eye(3) * 2, np.array([-1.0, 0, 0]))
