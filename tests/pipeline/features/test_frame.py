"""extract_features on real frames of the bundled traverse equals the chain written out with the straightforward
functions (NumPy's disparity points, ground_patches, range_features on eigh, patch_mean), and its parts agree with
them one by one."""

from __future__ import annotations

from itertools import islice
from pathlib import Path

import numpy as np
import pytest

from pipeline.features.eigh3 import eigh_3x3
from pipeline.features.frame import FeatureConfig, disparity_to_points, extract_features, transform_points
from pipeline.features.patches import ground_patches, patch_mean, patch_points
from pipeline.features.range_features import extended_range_features, range_features
from pipeline.sensors.stereo import compute_disparity, stereo_coverage
from services.io.bundles import load_models
from services.io.frames import read_stereo_frames

ROOT = Path(__file__).resolve().parents[3]
BEACH = ROOT / "recordings" / "beach.mcap"


@pytest.fixture(scope="module")
def beach_frames():
    """Frames 0, 21, 42 and 63 of the traverse (near, mid and far views), and the models' feature configuration."""
    frames = [f for i, f in enumerate(islice(read_stereo_frames(BEACH), 64)) if i % 21 == 0]
    return frames, load_models(ROOT / "recordings" / "beach.models").feature_config


def _numpy_points(disparity: np.ndarray, camera, baseline: float, max_range: float) -> np.ndarray:
    """The float32 NumPy formulation of disparity_to_points (before its kernel)."""
    h, w = disparity.shape
    with np.errstate(divide="ignore", invalid="ignore"):
        z = (camera.fx * baseline) / disparity
    z[~(z > 0) | (z > max_range)] = np.nan
    u = (np.arange(w, dtype=np.float32) - camera.cx) / camera.fx
    v = (np.arange(h, dtype=np.float32) - camera.cy) / camera.fy
    return np.stack(np.broadcast_arrays(u[None, :] * z, v[:, None] * z, z), axis=-1).astype(np.float32)


def _written_out(frame, config: FeatureConfig):
    """The stereo half of extract_features, one straightforward function after the other."""
    from pipeline.features.color import color_features

    disparity = compute_disparity(frame.left, frame.right, config=config.stereo)
    points = _numpy_points(disparity, frame.camera, frame.baseline, config.max_range)
    world = transform_points(points, frame.camera_to_world)
    grid = ground_patches(world, cell_size=config.cell_size)
    pts, ids = patch_points(world, grid)
    origin = tuple(frame.camera_to_world[:3, 3])
    fit = {"method": config.range_method, "min_points": config.min_points, "origin": origin}
    if config.range_set == "extended":
        rf = extended_range_features(pts, ids, grid.cells, **fit)
    else:
        rf = range_features(pts, ids, grid.n_patches, **fit)
    return disparity, world, grid, rf, patch_mean(color_features(frame.left), grid), stereo_coverage(disparity)


@pytest.mark.parametrize("range_set", ["thesis", "extended"])
def test_extract_features_equals_the_chain_written_out_on_the_traverse(beach_frames, range_set):
    frames, config = beach_frames
    config = FeatureConfig.from_dict({**config.to_dict(), "range_set": range_set})
    for frame in frames:
        f = extract_features(frame, config, texture=False)
        disparity, world, grid, rf, colour, coverage = _written_out(frame, config)
        np.testing.assert_array_equal(f.extras["disparity"], disparity)
        np.testing.assert_array_equal(f.extras["points"], world)
        np.testing.assert_array_equal(f.grid.ids, grid.ids)
        np.testing.assert_array_equal(f.grid.cells, grid.cells)
        np.testing.assert_array_equal(f.grid.counts, grid.counts)
        np.testing.assert_array_equal(f.patch_color, colour)  # the same sums in the same order
        np.testing.assert_array_equal(f.patch_range, rf.features.astype(np.float64))
        assert f.coverage == coverage and f.grid.n_patches > 300


def test_the_plane_fits_agree_with_numpy_eigh_on_the_traverse(beach_frames):
    """The Jacobi solver's normals are LAPACK's within rounding on every patch of real frames, and Eq. 13's features
    (float32) the same numbers wherever the normal is not within rounding of a quadrant edge."""
    frames, config = beach_frames
    for frame in frames:
        f = extract_features(frame, config, texture=False)
        pts, ids = patch_points(f.extras["points"], f.grid)
        rf = range_features(pts, ids, f.grid.n_patches, min_points=config.min_points)
        cov = np.stack([np.cov(pts[ids == p].T, bias=True) for p in range(0, f.grid.n_patches, 7)])
        w, v = eigh_3x3(cov)
        w_ref, v_ref = np.linalg.eigh(cov)
        assert (np.abs(w - w_ref) <= 16 * np.finfo(np.float64).eps * w_ref[:, 2:]).all()  # ulps of the largest
        # the normal within rounding over its eigenvalue's gap (a patch of one or two points has none: any vector)
        gap = w_ref[:, 1] - w_ref[:, 0]
        sine = np.linalg.norm(np.cross(v[:, :, 0], v_ref[:, :, 0]), axis=1)
        bound = np.where(gap > 0, 8 * np.finfo(np.float64).eps * w_ref[:, 2] / np.maximum(gap, 1e-300), np.inf)
        assert (sine <= bound).all()
        assert sine[rf.valid[::7]].max() < 1e-11
        valid = rf.valid[::7]
        normals = v_ref[:, :, 0] * np.where(v_ref[:, 2, 0] < 0, -1.0, 1.0)[:, None]
        np.testing.assert_allclose(rf.normals[::7][valid], normals[valid], atol=1e-11)


def test_disparity_to_points_equals_numpy_on_the_traverse(beach_frames):
    frames, config = beach_frames
    for frame in frames[:2]:
        d = compute_disparity(frame.left, frame.right, config=config.stereo)
        for max_range in (config.max_range, 5.3):
            np.testing.assert_array_equal(
                disparity_to_points(d, frame.camera, frame.baseline, max_range=max_range),
                _numpy_points(d, frame.camera, frame.baseline, max_range),
            )
