"""Tests of the block features on synthetic images with known answers and on a committed real MarsScapes crop."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.features.blocks import (
    ALL_FAMILIES,
    BlockFeatureConfig,
    ContextConfig,
    block_features,
    block_mean,
    context_features,
    image_standardized,
    lbp_codes,
    row_normalized,
    row_standardized,
    select_families,
)
from pipeline.features.patches import block_patches, patch_mean

CROP = "marsscapes_527_1_y160_x1312"


def test_block_mean_equals_patch_mean_on_partial_blocks():
    rng = np.random.default_rng(0)
    values = rng.random((37, 50, 2)).astype(np.float32)
    grid = block_patches((37, 50), block=16)
    ours = block_mean(values, 16)
    assert ours.shape == (3, 4, 2)
    np.testing.assert_allclose(ours[grid.cells[:, 0], grid.cells[:, 1]], patch_mean(values, grid), rtol=1e-5)


def test_feature_shapes_names_and_finiteness():
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (40, 70, 3), dtype=np.uint8)
    feats, names = block_features(image)
    assert feats.shape[:2] == (3, 5) and feats.shape[2] == len(names) == len(set(names))
    assert feats.dtype == np.float32 and np.isfinite(feats).all()
    for fam in ALL_FAMILIES:
        assert any(n.startswith(fam if fam != "local_std" else "lstd") or n.startswith(fam[:3]) for n in names), fam
    gray, gnames = block_features(image[..., 0])  # grayscale input: equal channels
    assert gray.shape == feats.shape and gnames == names


def test_chroma_is_illumination_invariant_and_rgb_is_not():
    rng = np.random.default_rng(2)
    image = rng.integers(40, 120, (32, 32, 3), dtype=np.uint8)
    cfg = BlockFeatureConfig(families=("rgb", "chroma"))
    a, names = block_features(image, cfg)
    b, _ = block_features((image.astype(np.float32) * 2).astype(np.uint8), cfg)
    chroma = [i for i, n in enumerate(names) if n.startswith("chroma_mean")]
    rgb = [i for i, n in enumerate(names) if n.startswith("rgb_mean")]
    np.testing.assert_allclose(a[..., chroma], b[..., chroma], atol=1e-3)
    np.testing.assert_allclose(b[..., rgb], 2 * a[..., rgb], rtol=1e-5)


def test_wavelet_energy_of_a_checkerboard_is_at_its_scale():
    yy, xx = np.mgrid[0:64, 0:64]
    board = (((yy // 2) + (xx // 2)) % 2 * 200 + 20).astype(np.uint8)  # 2 px squares: period 4 px
    feats, names = block_features(board, BlockFeatureConfig(families=("wavelet",), wavelet_levels=4))
    share = {n: feats[..., i].mean() for i, n in enumerate(names) if n.startswith("wav_share")}
    assert max(share, key=share.get) == "wav_share2"
    assert share["wav_share2"] > 0.95


def test_lbp_codes_flat_edge_and_noise():
    flat = np.full((8, 8), 0.5, np.float32)
    assert (lbp_codes(flat, 1) == 8).all()  # every neighbour >= centre
    step = np.zeros((8, 8), np.float32)
    step[:, 4:] = 1.0
    codes = lbp_codes(step, 1)
    assert codes[4, 3] == 8  # dark side: every neighbour >= the centre
    assert codes[4, 4] == 5  # bright side: the two vertical and three right-hand neighbours
    noise = np.random.default_rng(3).random((64, 64)).astype(np.float32)
    assert (lbp_codes(noise, 1) == 9).mean() > 0.3  # non-uniform patterns dominate in noise


def test_texture_separates_rough_from_smooth():
    rng = np.random.default_rng(4)
    smooth = cv2.GaussianBlur(rng.random((64, 64)).astype(np.float32), (0, 0), 4) * 0.2 + 0.4
    rough = rng.random((64, 64)).astype(np.float32) * 0.6 + 0.2
    cfg = BlockFeatureConfig(families=("local_std", "gradient"))
    fs, names = block_features(smooth, cfg)
    fr, _ = block_features(rough, cfg)
    i = names.index("lstd7")
    assert fr[..., i].min() > 5 * fs[..., i].max()


def test_context_means_of_a_constant_map_are_constant():
    feats = np.random.default_rng(5).random((6, 9, 4)).astype(np.float32)
    ctx, names = context_features(feats, list("abcd"), ContextConfig((3, 5), (3,)))
    assert ctx.shape == (6, 9, 16) and names[4] == "a@m3" and names[8] == "a@s3" and names[12] == "a@m5"
    np.testing.assert_allclose(ctx[2, 4, 4:8], feats[1:4, 3:6].mean(axis=(0, 1)), rtol=1e-5)
    const, _ = context_features(np.ones((5, 5, 2), np.float32), ["x", "y"], ContextConfig((5,), (5,)))
    np.testing.assert_allclose(const[..., 2:4], 1.0)
    np.testing.assert_allclose(const[..., 4:6], 0.0, atol=1e-3)


def test_row_normalisation_and_selection():
    feats = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    np.testing.assert_allclose(row_normalized(feats)[:, 1], 0.0)
    sub, names = select_families(feats, ["rgb_a", "wav1_b", "lbp1_0", "rgb_c"], ("rgb",))
    assert names == ["rgb_a", "rgb_c"] and sub.shape == (2, 3, 2)
    with pytest.raises(ValueError, match="no feature"):
        select_families(feats, ["a", "b", "c", "d"], ("zz",))


def test_row_and_image_standardisation_are_robust_z_scores():
    rng = np.random.default_rng(3)
    # every block row has its own level and spread (a range-dependent texture energy)
    level = np.arange(4, dtype=np.float32)[:, None, None] * 10.0
    spread = 1.0 + np.arange(4, dtype=np.float32)[:, None, None]
    feats = (level + spread * rng.normal(size=(4, 50, 2))).astype(np.float32)
    rowz = row_standardized(feats)
    assert rowz.shape == feats.shape and rowz.dtype == np.float32
    np.testing.assert_allclose(np.median(rowz, axis=1), 0.0, atol=1e-5)
    q1, q3 = np.percentile(rowz, [25, 75], axis=1)
    np.testing.assert_allclose((q3 - q1) / 1.349, 1.0, atol=1e-4)  # each row's spread divided out
    imz = image_standardized(feats)
    np.testing.assert_allclose(np.median(imz, axis=(0, 1)), 0.0, atol=1e-5)
    assert np.abs(np.median(imz, axis=1)).max() > 0.5  # the rows' levels are kept
    const = image_standardized(np.full((3, 3, 1), 7.0, np.float32))
    np.testing.assert_array_equal(const, 0.0)  # a constant feature gives 0, not NaN
    # an image 2x brighter and 3x more contrasted standardises to the same values
    np.testing.assert_allclose(image_standardized(3 * feats + 2), imz, atol=1e-4)


def test_bad_configurations_are_refused():
    with pytest.raises(ValueError, match="unknown feature families"):
        BlockFeatureConfig(families=("gabor",))
    with pytest.raises(ValueError, match="power of two"):
        BlockFeatureConfig(block=12)
    with pytest.raises(ValueError, match="odd"):
        ContextConfig((4,))


def test_real_crop_rock_sand_gravel_differ(test_data):
    from services.io.datasets import marsscapes_labels, read_rgb

    image = read_rgb(test_data / f"{CROP}.png")
    labels = marsscapes_labels(read_rgb(test_data / f"{CROP}_color.png"))
    feats, names = block_features(image)
    grid = block_patches(labels.shape, block=16)
    from pipeline.features.patches import majority_patch_truth, patch_label_counts

    truth = majority_patch_truth(patch_label_counts(labels, grid, n_classes=4))
    rows = feats[grid.cells[:, 0], grid.cells[:, 1]]
    i = names.index("lstd7")
    by_class = {c: rows[truth == c, i].mean() for c in (0, 1, 2) if (truth == c).any()}
    assert len(by_class) == 3
    assert by_class[1] < by_class[2]  # sand is smoother than gravel in this crop
