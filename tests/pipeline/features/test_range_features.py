"""Tests of pipeline.features.range_features: plane fits (Eq. 7-12), range features (Eq. 13), Vandapel-Hebert (Eq.
14-16)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.features.patches import ground_patches, patch_points
from pipeline.features.range_features import (
    RANGE_FEATURE_NAMES,
    VH_FEATURE_NAMES,
    fit_planes_lsq,
    fit_planes_svd,
    ground_rotation,
    patch_moments,
    range_features,
    vandapel_hebert_features,
)

CAMERA = np.array([0.0, 0.0, 1.5])  # a mast camera 1.5 m above the rover-frame origin


def _grid_xy(x0: float, y0: float, k: int = 8, size: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """A k x k grid of (x, y) inside the cell [x0, x0 + size) x [y0, y0 + size)."""
    s = (np.arange(k) + 0.5) * size / k
    x, y = np.meshgrid(x0 + s, y0 + s, indexing="ij")
    return x.ravel(), y.ravel()


def _plane_patch(a: float, b: float, c: float, x0: float = 2.0, y0: float = 0.4, k: int = 8) -> np.ndarray:
    """Points of the plane z = a x + b y + c over one 20 cm cell: normal (-a, -b, 1) / norm."""
    x, y = _grid_xy(x0, y0, k)
    return np.stack([x, y, a * x + b * y + c], axis=1)


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.arccos(np.clip(np.abs(np.sum(u * v, axis=-1)), 0, 1))


# ---------------------------------------------------------------- Eq. 13 on known planes


@pytest.mark.parametrize("method", ["svd", "lsq"])
def test_tilted_plane_features_are_analytic(method):
    a, b = 0.3, -0.4  # z = 0.3 x - 0.4 y + 0.1: normal (-0.3, 0.4, 1)/sqrt(1.25)
    pts = _plane_patch(a, b, 0.1)
    rf = range_features(pts, np.zeros(len(pts), int), 1, method=method, origin=CAMERA)
    assert rf.names == RANGE_FEATURE_NAMES and rf.valid[0]
    np.testing.assert_allclose(rf.normals[0], np.array([-a, -b, 1.0]) / np.sqrt(1.25), atol=1e-9)
    az, inc, step = rf.features[0]
    # Eq. 13: alpha = atan2(A1, A2), beta = atan(A3 / sqrt(A1^2 + A2^2)), step = |z_max - z_min|
    assert az == pytest.approx(np.arctan2(-a, -b), abs=1e-6)  # atan2(-0.3, 0.4) = -0.6435 rad
    assert az == pytest.approx(-0.643501, abs=1e-6)
    assert inc == pytest.approx(np.arctan(1.0 / 0.5), abs=1e-6)  # 1.107149 rad (63.43 deg)
    zs = pts[:, 2]
    assert step == pytest.approx(zs.max() - zs.min(), abs=1e-6)
    assert rf.features.dtype == np.float32


def test_level_noiseless_plane_has_inclination_half_pi_and_no_step():
    pts = _plane_patch(0.0, 0.0, -0.05)
    for method in ("svd", "lsq"):
        rf = range_features(pts, np.zeros(len(pts), int), 1, method=method, origin=CAMERA)
        assert rf.features[0, 1] == pytest.approx(np.pi / 2, abs=1e-7)
        assert rf.features[0, 2] == 0.0
        np.testing.assert_allclose(rf.normals[0], [0, 0, 1], atol=1e-12)


def test_normals_point_up_whatever_the_fit_returns():
    pts = _plane_patch(-2.0, 1.0, 0.0)  # steep: 65.9 deg slope
    for fit in (fit_planes_svd, fit_planes_lsq):
        kw = {"origin": CAMERA} if fit is fit_planes_lsq else {}
        n, ok = fit(pts, np.zeros(len(pts), int), 1, **kw)
        assert ok[0] and n[0, 2] > 0
        n_down, _ = fit(pts, np.zeros(len(pts), int), 1, up=(0, 0, -1), **kw)
        np.testing.assert_allclose(n_down, -n, atol=1e-12)


def test_box_on_plane_gives_step_height_of_the_patch_with_the_edge():
    h = 0.17
    x, y = _grid_xy(0.0, 0.0, k=40, size=0.6)  # 3 x 3 cells, 13 x 13 points each (area 0.6 m)
    z = np.where((x > 0.3) & (y > 0.3), h, 0.0)  # a box whose edges run through the centre cell
    pts = np.stack([x, y, z], axis=1).astype(np.float32)
    g = ground_patches(pts.reshape(40, 40, 3))
    p, ids = patch_points(pts.reshape(40, 40, 3), g)
    rf = range_features(p, ids, g.n_patches)
    step = dict(zip(map(tuple, g.cells.tolist()), rf.features[:, 2].tolist(), strict=True))
    assert step[(1, 1)] == pytest.approx(h, abs=1e-6)  # contains the box corner
    assert step[(1, 2)] == pytest.approx(h, abs=1e-6) and step[(2, 1)] == pytest.approx(h, abs=1e-6)
    assert step[(0, 0)] == 0.0 and step[(2, 2)] == 0.0  # all ground / all box top
    assert rf.valid.all()


# ---------------------------------------------------------------- LSQ (Eq. 8-12) versus SVD


@settings(max_examples=60, deadline=None)
@given(
    tilt=st.floats(0.0, np.radians(70)),
    heading=st.floats(-np.pi, np.pi),
    x0=st.floats(1.0, 10.0),
    y0=st.floats(-5.0, 5.0),
    z0=st.floats(-0.5, 0.5),
    seed=st.integers(0, 2**31 - 1),
)
def test_lsq_and_svd_recover_any_plane(tilt, heading, x0, y0, z0, seed):
    normal = np.array([np.sin(tilt) * np.cos(heading), np.sin(tilt) * np.sin(heading), np.cos(tilt)])
    rng = np.random.default_rng(seed)
    # random points of the plane through (x0, y0, z0) with that normal, in about a 20 cm patch
    e1 = np.cross(normal, [0.0, 0.0, 1.0] if tilt > 1e-3 else [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    uv = rng.uniform(-0.1, 0.1, size=(30, 2))
    pts = np.array([x0, y0, z0]) + uv[:, :1] * e1 + uv[:, 1:] * e2
    ids = np.zeros(30, int)
    n_svd, ok_svd = fit_planes_svd(pts, ids, 1)
    n_lsq, ok_lsq = fit_planes_lsq(pts, ids, 1, origin=CAMERA)
    offset = abs(normal @ (pts[0] - CAMERA))
    assert ok_svd[0]
    assert ok_lsq[0] == (offset >= 0.1)
    np.testing.assert_allclose(n_svd[0], normal, atol=1e-9)
    if ok_lsq[0]:
        np.testing.assert_allclose(n_lsq[0], normal, atol=1e-8)


def test_lsq_in_camera_frame_equals_lsq_about_camera_position():
    """The documented frame design: Eq. 12 in the camera frame, rotated to the rover frame, is the fit about origin."""
    rng = np.random.default_rng(7)
    pts = np.concatenate([_plane_patch(0.2, 0.1, 0.0, x0=3.0 + i * 0.2) for i in range(4)])
    pts += rng.normal(0, 0.01, pts.shape)  # noisy: the algebraic fit differs from TLS, so this is not trivial
    ids = np.repeat(np.arange(4), 64)
    ang = 0.4  # camera pitched down 0.4 rad and yawed 0.3 rad
    ry = np.array([[np.cos(ang), 0, np.sin(ang)], [0, 1, 0], [-np.sin(ang), 0, np.cos(ang)]])
    rz = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])
    r_cam = rz @ ry  # camera axes in the rover frame; rover -> camera: p_c = r_cam^T (p - CAMERA)
    pts_cam = (pts - CAMERA) @ r_cam
    n_cam, ok_cam = fit_planes_lsq(pts_cam, ids, 4, up=r_cam.T @ [0, 0, 1])
    n_rov, ok_rov = fit_planes_lsq(pts, ids, 4, origin=CAMERA)
    assert ok_cam.all() and ok_rov.all()
    np.testing.assert_allclose(n_cam @ r_cam.T, n_rov, atol=1e-10)
    n_svd, _ = fit_planes_svd(pts, ids, 4)
    assert (_angle(n_rov, n_svd) > 1e-6).any()  # and LSQ really is a different estimator under noise


def test_lsq_flags_a_plane_through_the_origin_instead_of_returning_it_wrong():
    """A4 = 0 (Eq. 7-8): the ground through the rover-frame origin."""
    rng = np.random.default_rng(1)
    pts = _plane_patch(0.0, 0.0, 0.0)
    pts[:, 2] += rng.normal(0, 0.002, len(pts))
    ids = np.zeros(len(pts), int)
    n, ok = fit_planes_lsq(pts, ids, 1)  # origin (0, 0, 0) lies on the plane
    assert not ok[0] and np.isnan(n).all()
    n_forced, ok_forced = fit_planes_lsq(pts, ids, 1, min_offset=0.0)
    # without the check Eq. 12 "succeeds" with a noise-dominated normal (14.6 deg off for this seed), while
    # the centred fit of the same points is within a degree
    up = np.array([0, 0, 1.0])
    assert ok_forced[0] and _angle(n_forced[0], up) > np.radians(10)
    assert _angle(fit_planes_svd(pts, ids, 1)[0][0], up) < np.radians(1)
    # noiseless: Psi^T Psi is singular; flagged, never a LinAlgError
    n0, ok0 = fit_planes_lsq(_plane_patch(0.0, 0.0, 0.0), ids, 1, min_offset=0.0)
    assert not ok0[0]
    rf = range_features(pts, ids, 1, method="lsq")
    assert not rf.valid[0] and np.isnan(rf.features[0]).all()


def test_degenerate_patches_are_invalid_not_crashing():
    line = np.stack([np.linspace(0, 0.2, 12), np.full(12, 0.1), np.zeros(12)], axis=1)
    same = np.tile([[0.1, 0.1, 0.0]], (12, 1))
    pts = np.concatenate([line, same, _plane_patch(0.1, 0, 0)])
    ids = np.repeat([0, 1, 2], [12, 12, 64])
    for method in ("svd", "lsq"):
        rf = range_features(pts, ids, 4, method=method, origin=CAMERA)  # patch 3 has no points
        np.testing.assert_array_equal(rf.valid, [False, False, True, False])
        assert np.isnan(rf.features[[0, 1, 3]]).all() and np.isfinite(rf.features[2]).all()


# ---------------------------------------------------------------- validity, frames, inputs


def test_min_points_threshold():
    pts = np.concatenate([_plane_patch(0, 0, 0, k=3), _plane_patch(0, 0, 0, k=4)[:10]])  # 9 and 10 points
    ids = np.repeat([0, 1], [9, 10])
    rf = range_features(pts, ids, 2, min_points=10)
    np.testing.assert_array_equal(rf.valid, [False, True])
    np.testing.assert_array_equal(rf.counts, [9, 10])
    assert np.isnan(rf.features[0]).all() and np.isnan(rf.normals[0]).all()
    assert range_features(pts, ids, 2, min_points=3).valid.all()


def test_empty_input():
    empty = np.zeros((0, 3), np.float32)
    rf = range_features(empty, np.zeros(0, int), 0)
    assert rf.features.shape == (0, 3) and rf.valid.shape == (0,)
    rf = range_features(empty, np.zeros(0, int), 3, method="lsq")
    assert rf.features.shape == (3, 3) and not rf.valid.any() and np.isnan(rf.features).all()
    vh = vandapel_hebert_features(empty, np.zeros(0, int), 2)
    assert vh.features.shape == (2, 3) and not vh.valid.any()
    m = patch_moments(empty, np.zeros(0, int), 2)
    np.testing.assert_array_equal(m.count, [0, 0])
    assert np.isnan(m.z_min).all()


def test_negative_ids_and_nan_points_are_ignored():
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(200, 3))
    ids = rng.integers(0, 5, 200)
    clean = range_features(pts, ids, 5, min_points=3)
    dirty_pts = np.concatenate([pts, np.full((7, 3), np.nan), rng.normal(size=(5, 3)) * 100])
    dirty_ids = np.concatenate([ids, rng.integers(0, 5, 7), np.full(5, -1)])
    dirty = range_features(dirty_pts, dirty_ids, 5, min_points=3)
    np.testing.assert_array_equal(clean.features, dirty.features)
    np.testing.assert_array_equal(clean.counts, dirty.counts)


def test_up_vector_gives_the_same_features_as_the_rotated_frame():
    """Points in a frame whose up is u: features with up=u equal those of the z-up points."""
    pts = np.concatenate([_plane_patch(0.3, -0.2, 0.0), _plane_patch(0.0, 0.5, 0.1, x0=2.2)])
    pts[:5, 2] += 0.05  # a step
    ids = np.repeat([0, 1], 64)
    ref = range_features(pts, ids, 2)
    rot = ground_rotation((0.2, -0.5, 0.8))  # rows: ground axes in the tilted frame
    tilted = pts @ rot  # the same points expressed in the tilted frame: p_t = rot^T p
    got = range_features(tilted, ids, 2, up=(0.2, -0.5, 0.8))
    # patch 1 slopes along y only: its normal's x is 0 up to rounding, so its azimuth is +-pi, the same angle
    turn = np.angle(np.exp(1j * (got.features[:, 0].astype(np.float64) - ref.features[:, 0])))
    np.testing.assert_allclose(turn, 0.0, atol=1e-6)
    np.testing.assert_allclose(got.features[:, 1:], ref.features[:, 1:], atol=1e-6)
    np.testing.assert_allclose(got.normals, ref.normals @ rot, atol=1e-12)


def test_ground_rotation_is_proper():
    np.testing.assert_array_equal(ground_rotation((0, 0, 1)), np.eye(3))
    for up in [(0.1, 0.2, 0.9), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0)]:
        r = ground_rotation(up)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        np.testing.assert_allclose(r @ (np.array(up) / np.linalg.norm(up)), [0, 0, 1], atol=1e-12)


def test_argument_errors():
    pts, ids = np.zeros((4, 3)), np.zeros(4, int)
    with pytest.raises(ValueError, match="points"):
        range_features(np.zeros((4, 2)), ids, 1)
    with pytest.raises(ValueError, match="patch_ids"):
        range_features(pts, np.zeros(3, int), 1)
    with pytest.raises(ValueError, match="n_patches"):
        range_features(pts, np.array([0, 0, 1, 2]), 2)
    with pytest.raises(ValueError, match="method"):
        range_features(pts, ids, 1, method="ransac")
    with pytest.raises(ValueError, match="min_points"):
        range_features(pts, ids, 1, min_points=2)
    with pytest.raises(ValueError, match="up"):
        range_features(pts, ids, 1, up=(0, 0, 0))
    with pytest.raises(ValueError, match="origin"):
        fit_planes_lsq(pts, ids, 1, origin=(0, 0))


# ---------------------------------------------------------------- moments (Eq. 14-15)


def test_patch_moments_match_numpy_per_patch_and_keep_precision_far_away():
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(500, 3)) * [0.05, 0.05, 0.01] + [1e6, -2e6, 30.0]  # 1000 km from the origin
    ids = rng.integers(0, 6, 500)
    m = patch_moments(pts, ids, 7)
    for k in range(6):
        q = pts[ids == k]
        assert m.count[k] == len(q)
        np.testing.assert_allclose(m.mean[k], q.mean(axis=0), rtol=1e-14)
        np.testing.assert_allclose(m.cov[k], np.cov(q.T, bias=True), rtol=1e-6, atol=1e-12)  # Eq. 14: 1/N
        assert (m.z_min[k], m.z_max[k]) == (q[:, 2].min(), q[:, 2].max())
    assert m.count[6] == 0 and np.isnan(m.cov[6]).all()


# ---------------------------------------------------------------- Vandapel-Hebert (Eq. 14-16)


def test_vandapel_hebert_on_a_plane_and_a_line_are_analytic():
    k, s = 8, 0.025  # 8 x 8 grid, spacing 2.5 cm: per-axis variance s^2 (k^2 - 1) / 12 (Eq. 14, 1/N)
    var = s**2 * (k**2 - 1) / 12
    plane = _plane_patch(0.0, 0.0, 0.0, k=k)
    line = np.stack([np.arange(10) * 0.02, np.zeros(10), np.zeros(10)], axis=1)
    pts = np.concatenate([plane, line])
    vh = vandapel_hebert_features(pts, np.repeat([0, 1], [64, 10]), 2)
    assert vh.names == VH_FEATURE_NAMES and vh.valid.all()
    point, curve, surface = vh.features[0]
    assert point == pytest.approx(0.0, abs=1e-12)  # lambda_2 of a plane
    assert curve == pytest.approx(0.0, abs=1e-10)  # lambda_0 = lambda_1 for a square
    assert surface == pytest.approx(var, rel=1e-5)
    np.testing.assert_allclose(vh.normals[0], [0, 0, 1], atol=1e-9)
    line_var = 0.02**2 * (10**2 - 1) / 12
    np.testing.assert_allclose(vh.features[1], [0.0, line_var, 0.0], atol=1e-9)
    assert np.isnan(vh.normals[1]).all()  # no plane through a line


def test_vandapel_hebert_isotropic_scatter_has_equal_eigenvalues():
    rng = np.random.default_rng(11)
    pts = rng.normal(0, 0.05, size=(20000, 3))
    vh = vandapel_hebert_features(pts, np.zeros(len(pts), int), 1)
    point, curve, surface = vh.features[0]
    lam2, lam0 = point, point + surface + curve
    assert lam0 / lam2 < 1.1  # all three within 10 % (sampling error ~ 2 %)
    assert point == pytest.approx(0.05**2, rel=0.05)
    assert curve < 0.1 * point and surface < 0.1 * point


def test_vandapel_hebert_min_points():
    pts = _plane_patch(0, 0, 0, k=3)
    vh = vandapel_hebert_features(pts, np.zeros(9, int), 1, min_points=10)
    assert not vh.valid[0] and np.isnan(vh.features[0]).all()


def test_local_minimum_over_the_cell_window():
    from pipeline.features.range_features import local_minimum

    cells = np.array([[0, 0], [0, 1], [0, 5], [3, 3], [10, 10]])
    values = np.array([1.0, 0.5, 2.0, np.nan, 4.0])
    np.testing.assert_array_equal(local_minimum(cells, values, radius=2), [0.5, 0.5, 2.0, np.nan, 4.0])
    np.testing.assert_array_equal(local_minimum(cells, values, radius=3), [0.5, 0.5, 2.0, 0.5, 4.0])
    assert local_minimum(np.empty((0, 2), int), np.empty(0), radius=2).shape == (0,)


def test_extended_features_see_roughness_curvature_and_height_above_the_ground():
    from pipeline.features.range_features import EXTENDED_RANGE_NAMES, extended_range_features

    h = 0.17
    x, y = _grid_xy(0.0, 0.0, k=40, size=0.6)  # 3 x 3 cells of 0.2 m
    z = np.where((x > 0.4) & (y > 0.4), h, 0.0)  # a box filling the corner cell (2, 2) exactly
    pts = np.stack([x, y, z], axis=1).astype(np.float32)
    g = ground_patches(pts.reshape(40, 40, 3))
    p, ids = patch_points(pts.reshape(40, 40, 3), g)
    rf = extended_range_features(p, ids, g.cells)
    assert rf.names == EXTENDED_RANGE_NAMES and rf.features.shape == (9, 6)
    by_cell = {tuple(c): row for c, row in zip(g.cells.tolist(), rf.features, strict=True)}
    flat, top = by_cell[(0, 0)], by_cell[(2, 2)]
    assert flat[3] == pytest.approx(0.0, abs=1e-6) and flat[4] == pytest.approx(0.0, abs=1e-6)  # a plane
    assert flat[5] == pytest.approx(0.0, abs=1e-6) and top[5] == pytest.approx(h, abs=1e-6)  # above its neighbours
    np.testing.assert_allclose(rf.features[:, :3], range_features(p, ids, 9).features, atol=1e-7)
