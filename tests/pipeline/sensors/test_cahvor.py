"""CAHV / CAHVOR / CAHVORE models: the thesis's App. C worked example, round trips, linearisation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.sensors.cahvor import CAHV, CAHVOR, CAHVORE, linearize_maps

# App. C's Pancam label (thesis p. 80), components 1-6
THESIS = dict(
    c=(0.321503, -0.0442795, -1.23716),
    a=(0.0232831, -0.964824, 0.261863),
    h=(3567.51, -422.512, 104.283),
    v=(23.4174, 451.151, 3563.0),
    o=(0.0247597, -0.96764, 0.251121),
    r=(0.022997, 0.024872, -0.407146),
)
# Opportunity front Hazcam, 1F483288473EFFCMUFP1214L0M1 (CAHVORE type 3, linearity 0.37)
HAZCAM = dict(
    c=(0.609331, -0.041064, -0.233849),
    a=(0.703447, -0.005161, 0.710729),
    h=(351.362, 452.204, 353.494),
    v=(35.8065, -1.75143, 682.705),
    o=(0.704402, -0.006062, 0.709775),
    r=(3e-06, -0.012015, -0.007525),
    e=(0.001442, 0.001522, 0.000483),
    mtype=3,
    mparm=0.37,
)


def test_thesis_internal_quantities_eq_c2_c6():
    m = CAHVOR(**THESIS)
    # Hc, Vs, Vc, theta agree to the printed precision. Hs is 3556.42656 in float64 (rounds to .4266); the
    # thesis's 3556.4265 is what float32 arithmetic gives, so allow one unit in the last printed digit.
    assert m.hs == pytest.approx(3556.4265, abs=1e-4)
    assert m.hc == pytest.approx(518.0203, abs=5e-5)
    assert m.vs == pytest.approx(3556.7915, abs=5e-5)
    assert m.vc == pytest.approx(498.2818, abs=5e-5)
    assert m.theta == pytest.approx(-1.5703, abs=5e-5)
    assert np.float32(np.linalg.norm(np.cross(np.float32(m.a), np.float32(m.h)))) == np.float32(3556.4265)


def test_point_on_axis_projects_near_centre():
    m = CAHVOR(**THESIS)
    uv = m.project((m.c + 10 * m.a)[None])[0]
    assert np.hypot(uv[0] - m.hc, uv[1] - m.vc) < 1.5  # O is 0.6 deg off A: a small radial shift


def _pinhole_cahv(rng: np.random.Generator) -> CAHV:
    """A CAHV model built from a random pose and pinhole intrinsics (orthogonal H', V')."""
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.linalg.det(q))
    x, y, a = q
    fx, fy, cx, cy = 800.0, 790.0, 330.0, 250.0
    return CAHV(c=rng.normal(size=3), a=a, h=fx * x + cx * a, v=fy * y + cy * a)


def test_cahv_projects_exactly_like_its_linearised_pinhole():
    rng = np.random.default_rng(1)
    m = _pinhole_cahv(rng)
    cam, rot = m.to_pinhole(640, 480)
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == pytest.approx((800.0, 790.0, 330.0, 250.0))
    assert m.theta == pytest.approx(-np.pi / 2, abs=1e-12)
    pts = m.c + (rng.normal(size=(200, 3)) + 6 * m.a) * rng.uniform(0.5, 20, (200, 1))
    expected = m.project(pts)
    got = cam.project((pts - m.c) @ rot.T)
    np.testing.assert_allclose(got, expected, atol=1e-9)


def test_points_behind_the_camera_are_nan():
    m = CAHVOR(**THESIS)
    assert np.all(np.isnan(m.project((m.c - 5 * m.a)[None])))


@settings(max_examples=30, deadline=None)
@given(u=st.floats(0, 1023), v=st.floats(0, 1023), dist=st.floats(0.3, 100))
def test_cahvor_round_trip(u, v, dist):
    m = CAHVOR(**THESIS)
    origin, direction = m.unproject(np.array([[u, v]]))
    np.testing.assert_allclose(np.linalg.norm(direction), 1.0)
    np.testing.assert_allclose(m.project(origin + dist * direction), [[u, v]], atol=1e-5)


def test_cahvore_type1_without_pupil_is_cahvor():
    rng = np.random.default_rng(2)
    m = CAHVOR(**THESIS)
    e = CAHVORE(**THESIS, e=(0, 0, 0), mtype=1, mparm=0.0)
    pts = m.c + (m.a * 5 + rng.normal(scale=0.3, size=(500, 3)))
    np.testing.assert_allclose(e.project(pts), m.project(pts), atol=1e-9)


def test_cahvore_hazcam_round_trip_with_moving_pupil():
    """Forward (Newton on theta with E) against the inverse (Newton on chi, ray origin shifted along O)."""
    m = CAHVORE(**HAZCAM)
    rng = np.random.default_rng(3)
    uv = rng.uniform(0, 1023, (2000, 2))
    origins, dirs = m.unproject(uv)
    shift = (origins - m.c) @ m.o
    assert shift.max() > 1e-3  # the entrance pupil really moves (mm) towards the image edge
    for dist in (0.2, 1.0, 30.0):
        # 2e-4 px: the label's O has |O| = 1 - 2.6e-7, which the JPL formulas use as given
        np.testing.assert_allclose(m.project(origins + dist * dirs), uv, atol=1e-3)
    np.testing.assert_allclose(m.project_directions(dirs), uv, atol=1e-3)


def test_cahvore_hazcam_field_of_view_matches_the_camera():
    """MER Hazcams have a 124 deg field of view (Maki et al. 2003) and 2.1 mrad/pixel at the centre."""
    m = CAHVORE(**HAZCAM)
    _, d = m.unproject(np.array([[-0.5, 511.5], [1023.5, 511.5], [511.5, -0.5], [511.5, 1023.5]]))
    hfov, vfov = np.degrees(np.arccos(d[0] @ d[1])), np.degrees(np.arccos(d[2] @ d[3]))
    assert 122 < hfov < 128 and 122 < vfov < 128
    assert 1e3 / m.hs == pytest.approx(2.1, abs=0.15)


def test_linearize_maps_identity_for_cahv_and_undistorts_cahvor():
    rng = np.random.default_rng(4)
    m = _pinhole_cahv(rng)
    mx, my = linearize_maps(m, 64, 48)
    u, v = np.meshgrid(np.arange(64), np.arange(48))
    np.testing.assert_allclose(mx, u, atol=1e-3)
    np.testing.assert_allclose(my, v, atol=1e-3)

    d = CAHVOR(**THESIS)
    mx, my = linearize_maps(d, 1024, 1024)
    assert mx.shape == (1024, 1024) and mx.dtype == np.float32
    # a point seen in the linearised image at (x, y) is seen by the real camera at map(x, y)
    cam, rot = d.to_pinhole(1024, 1024)
    pts = d.c + 10 * d.a + rng.normal(scale=0.4, size=(50, 3))
    lin = cam.project((pts - d.c) @ rot.T)
    inside = np.all((lin > 1) & (lin < 1022), axis=1)
    xy = lin[inside].astype(np.float32).reshape(-1, 1, 2)
    sampled_x = cv2.remap(mx, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR).ravel()
    sampled_y = cv2.remap(my, xy[..., 0], xy[..., 1], cv2.INTER_LINEAR).ravel()
    np.testing.assert_allclose(np.column_stack((sampled_x, sampled_y)), d.project(pts[inside]), atol=0.02)


def test_invalid_arguments_raise():
    with pytest.raises(ValueError, match="a must be a unit vector"):
        CAHV(c=(0, 0, 0), a=(0, 0, 2), h=(1, 0, 0), v=(0, 1, 0))
    with pytest.raises(ValueError, match="mtype"):
        CAHVORE(**{**HAZCAM, "mtype": 4})
    with pytest.raises(ValueError, match="points"):
        CAHVOR(**THESIS).project(np.zeros((3, 2)))
