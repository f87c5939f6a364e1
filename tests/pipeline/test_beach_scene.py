"""Tests of the procedural beach scene and its configuration (pipeline.beach.config / scene)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.beach import BeachConfig, BeachScene
from pipeline.beach.scene import GRASS, ROCK, SAND
from pipeline.classes import UNKNOWN

SMALL = {"frame_count": 11, "world_ahead": 8.0, "render_scale": 0.25}


@pytest.fixture(scope="module")
def scene() -> BeachScene:
    return BeachScene(BeachConfig.from_dict(SMALL))


def test_from_dict_refuses_unknown_key_naming_it():
    with pytest.raises(ValueError, match="dune_hieght"):
        BeachConfig.from_dict({"dune_hieght": 0.3})


def test_dict_round_trip_and_lists_become_tuples():
    cfg = BeachConfig.from_dict({"sand_color": [0.5, 0.5, 0.45], "rock_radius": [0.05, 0.2]})
    assert cfg.sand_color == (0.5, 0.5, 0.45)
    assert BeachConfig.from_dict(cfg.to_dict()) == cfg


def test_bad_values_are_refused():
    with pytest.raises(ValueError, match="cell_size"):
        BeachConfig(cell_size=0.0)
    with pytest.raises(ValueError, match="burial_fraction"):
        BeachConfig(burial_fraction=(0.2, 1.0))


def test_camera_geometry_of_appendix_d():
    cfg = BeachConfig()
    cam = cfg.camera()
    assert (cam.width, cam.height) == (640, 480)
    assert cam.fx == pytest.approx(640.0) and cam.fy == pytest.approx(640.0)
    assert 2 * math.degrees(math.atan(240 / 640)) == pytest.approx(41.11, abs=0.01)
    # default pitch puts the flat-ground 10 m line at 10 % of the height from the top
    assert math.degrees(cfg.camera_pitch) == pytest.approx(20.26, abs=0.01)
    row = cam.cy + cam.fy * math.tan(math.atan2(0.63, 10.0) - cfg.camera_pitch)
    assert row == pytest.approx(48.0, abs=0.6)
    assert BeachConfig(render_scale=0.25).camera().fx == pytest.approx(160.0)


def test_world_extent_covers_the_traverse(scene):
    cfg = scene.config
    x0, x1, y0, y1 = scene.extent
    assert x1 >= cfg.start_x + cfg.traverse_length + cfg.world_ahead - cfg.cell_size
    assert y1 - y0 == pytest.approx(cfg.world_width, abs=cfg.cell_size)


def test_scene_is_deterministic_and_seeded(scene):
    again = BeachScene(scene.config)
    assert again.height.tobytes() == scene.height.tobytes()
    assert again.albedo.tobytes() == scene.albedo.tobytes()
    assert again.labels.tobytes() == scene.labels.tobytes()
    other = BeachScene(BeachConfig.from_dict({**SMALL, "seed": 1}))
    assert other.height.tobytes() != scene.height.tobytes()


def test_sand_slopes_stay_below_the_angle_of_repose(scene):
    slope = scene.max_slope_deg()
    assert slope < 30.0 < scene.config.angle_of_repose_deg
    assert slope > 5.0  # there are dunes and ripples, not a plane
    assert scene.ground.max() - scene.ground.min() > 0.2


def test_too_steep_dunes_are_refused():
    with pytest.raises(ValueError, match="angle_of_repose"):
        BeachScene(BeachConfig.from_dict({**SMALL, "dune_amplitude": 1.5, "dune_wavelength": 4.0}))


def test_all_classes_present_and_rocks_stand_out(scene):
    frac = np.bincount(scene.labels.ravel(), minlength=3) / scene.labels.size
    assert frac[SAND] > 0.5 and frac[ROCK] > 0.01 and frac[GRASS] > 0.03
    rise = scene.height - scene.ground
    assert np.all(rise[scene.labels == SAND] == 0)
    assert np.median(rise[scene.labels == ROCK]) > 0.03
    assert rise.max() > 0.2  # outcrops
    assert np.median(rise[scene.labels == GRASS]) > 0.01


def test_grass_is_greener_than_sand_and_rocks_span_gray_to_brown(scene):
    a = scene.albedo
    chroma = a[..., 1] - 0.5 * (a[..., 0] + a[..., 2])
    assert chroma[scene.labels == GRASS].mean() > chroma[scene.labels == SAND].mean() + 0.05
    rock = a[scene.labels == ROCK]
    redness = rock[:, 0] - rock[:, 2]
    assert redness.min() < 0.03 and redness.max() > 0.15  # gray and brown rocks


def test_queries(scene):
    iy, ix = 100, 200
    x, y = scene.x_min + ix * scene.cell, scene.y_min + iy * scene.cell
    assert scene.height_at(np.array([x]), np.array([y]))[0] == pytest.approx(scene.height[iy, ix], abs=1e-6)
    assert scene.class_at(np.array([x]), np.array([y]))[0] == scene.labels[iy, ix]
    assert scene.class_at(np.array([-5.0]), np.array([0.0]))[0] == UNKNOWN
    assert np.isnan(scene.height_at(np.array([-5.0]), np.array([0.0]))[0])
    n = scene.normal_at(np.array([x, x + 0.013]), np.array([y, y]))
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5) and np.all(n[:, 2] > 0)
