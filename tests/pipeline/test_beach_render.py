"""Tests of the beach renderer (pipeline.beach.render): stereo consistency, shadows, classifier cues."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.beach import BeachConfig, BeachScene, BeachTraverse, shadow_map, sun_direction
from pipeline.beach.scene import GRASS, ROCK, SAND
from pipeline.classes import UNKNOWN
from pipeline.features.color import intensity
from pipeline.features.texture import texture_features
from pipeline.sensors.stereo import StereoConfig, compute_disparity, reproject, to_frame

BASE = {"frame_count": 11, "world_ahead": 12.0, "seed": 3}


@pytest.fixture(scope="module")
def half():
    """A 320x240 stereo pair of frame 0 (and its traverse)."""
    trav = BeachTraverse(BeachConfig.from_dict({**BASE, "render_scale": 0.5}))
    return trav, trav.frame(0)


def test_outputs_are_consistent(half):
    _, f = half
    assert f.left.shape == (240, 320, 3) and f.left.dtype == np.uint8
    assert f.labels.shape == (240, 320) and f.labels.dtype == np.uint8
    assert f.depth.dtype == np.float32
    assert np.array_equal(np.isnan(f.depth), f.labels == UNKNOWN)
    assert set(np.unique(f.labels)) <= {ROCK, SAND, GRASS, UNKNOWN}
    # bottom-centre pixel: ray 20.5 deg below the axis, 20.26 + 20.5 deg below the horizontal, from 0.63 m
    below_axis = np.arctan(119.5 / 320.0)
    slant = 0.63 / np.sin(np.radians(20.26) + below_axis)
    assert f.depth[-1, 160] == pytest.approx(slant * np.cos(below_axis), rel=0.25)  # ~0.9 m, terrain not flat
    # nothing but sky/haze in at most a sliver at the top
    assert np.mean(f.labels == UNKNOWN) < 0.15


def test_sgbm_recovers_ground_truth_depth(half):
    trav, f = half
    cfg = StereoConfig(num_disparities=96, block_size=5)
    disp = compute_disparity(f.left, f.right, config=cfg)
    cam = f.camera
    with np.errstate(divide="ignore"):
        depth = cam.fx * trav.config.baseline / disp
    truth = f.depth
    valid = np.isfinite(depth) & np.isfinite(truth) & (truth < 10.0) & (disp > 0)
    eligible = np.isfinite(truth) & (truth < 10.0)
    coverage = valid.sum() / eligible.sum()
    rel = np.abs(depth[valid] - truth[valid]) / truth[valid]
    assert coverage > 0.5
    assert np.median(rel) < 0.05
    # the rig's reprojection agrees too (Q from the ideal parallel rig)
    pts = reproject(disp, trav.rig.rectify_maps().Q)
    assert np.nanmedian(np.abs(pts[..., 2][valid] - truth[valid]) / truth[valid]) < 0.05


def test_rendering_is_deterministic():
    trav = BeachTraverse(BeachConfig.from_dict({**BASE, "render_scale": 0.25}))
    a, b = trav.frame(3), BeachTraverse(trav.config, scene=trav.scene).frame(3)
    assert a.left.tobytes() == b.left.tobytes() and a.right.tobytes() == b.right.tobytes()
    assert a.depth.tobytes() == b.depth.tobytes()
    assert a.left.tobytes() != trav.frame(4).left.tobytes()


def test_shadows_are_cast_and_follow_the_sun():
    scene = BeachScene(BeachConfig.from_dict({**BASE, "render_scale": 0.25}))
    high = shadow_map(scene, sun_direction(2.0, np.radians(60)), softness=0.02)
    low = shadow_map(scene, sun_direction(2.0, np.radians(20)), softness=0.02)
    assert 0.0 <= low.min() and high.max() <= 1.0
    shadowed_low, shadowed_high = np.mean(low < 0.5), np.mean(high < 0.5)
    assert shadowed_low > shadowed_high > 0.0
    other = shadow_map(scene, sun_direction(-1.0, np.radians(20)), softness=0.02)
    assert np.mean(np.abs(other - low)) > 0.01
    # right behind a tall outcrop (away from the sun) it is dark
    iy, ix = np.unravel_index(np.argmax(scene.height - scene.ground), scene.shape)
    assert low[iy, ix] > 0.5  # the top is lit


def _world_points(trav, f):
    pose = f.true_pose.matrix() @ f.base_to_left
    ys, xs = np.nonzero(np.isfinite(f.depth))
    cam = f.camera
    z = f.depth[ys, xs]
    opt = np.stack(((xs - cam.cx) / cam.fx * z, (ys - cam.cy) / cam.fy * z, z), axis=1)
    return to_frame(opt, pose[:3, :3], pose[:3, 3]), ys, xs


def test_each_classifier_has_a_cue(half):
    trav, f = half
    lab = f.labels
    # colour: grass greener than sand; some rocks are sand-coloured (colour overlaps partly)
    rgb = f.left.astype(np.float64)
    chroma = rgb[..., 1] - 0.5 * (rgb[..., 0] + rgb[..., 2])
    assert chroma[lab == GRASS].mean() > chroma[lab == SAND].mean() + 5
    sand_mean = rgb[lab == SAND].mean(axis=0)
    rock_px = rgb[lab == ROCK]
    assert rock_px.shape[0] > 200
    assert np.mean(np.linalg.norm(rock_px - sand_mean, axis=1) < 25) > 0.05
    # texture: grass rougher than sand (HDV)
    hdv = texture_features(intensity(f.left)).sum(axis=2)
    near = np.isfinite(f.depth) & (f.depth < 4.0)
    assert hdv[(lab == GRASS) & near].mean() > 1.3 * hdv[(lab == SAND) & near].mean()
    # range: rock surface stands above the local sand ground, sand does not
    pts, ys, xs = _world_points(trav, f)
    rise = pts[:, 2] - trav.scene.ground_at(pts[:, 0], pts[:, 1])
    cls = lab[ys, xs]
    assert np.median(rise[cls == ROCK]) > 0.03
    assert abs(np.median(rise[cls == SAND])) < 0.005
    assert np.mean(rise[cls == ROCK] < 0.02) > 0.02  # some low, buried rock: range misses it
