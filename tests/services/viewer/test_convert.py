"""Display conversions: depth PNG round trip on centimetre steps, decimation, patch edges, compressed images; the
.rrd optimiser."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import rerun as rr

from schemas.codec import make
from services.viewer.convert import (
    EDGE,
    PATCH,
    decimate,
    depth_mm,
    depth_png,
    encoded_bytes,
    media_type,
    patch_edges,
    segmentation_image,
)


def test_depth_png_is_lossless_on_centimetre_steps_and_keeps_the_range() -> None:
    rng = np.random.default_rng(3)
    disparity = rng.uniform(0.5, 60.0, size=(48, 64)).astype(np.float32)
    disparity[:4] = np.nan
    mm = depth_mm(disparity, 500.0 * 0.19, 8.0)
    image = depth_png(mm, max_range_m=8.0)
    decoded = cv2.imdecode(
        np.frombuffer(image.blob.as_arrow_array()[0].values.to_numpy(), np.uint8), cv2.IMREAD_UNCHANGED
    )
    assert decoded.dtype == np.uint16 and decoded.shape == mm.shape
    np.testing.assert_array_equal(decoded, (np.rint(mm / 10) * 10).astype(np.uint16))
    assert (decoded[:4] == 0).all() and np.abs(decoded.astype(int) - mm).max() <= 5
    assert image.depth_range.as_arrow_array().to_pylist() == [[0.0, 8000.0]]


def test_decimate_keeps_at_most_n_rows_spread_over_the_cloud() -> None:
    points = np.arange(30_000 * 3, dtype=np.float32).reshape(-1, 3)
    kept = decimate(points, 4_000)
    assert len(kept) <= 4_000 and kept[0].tolist() == points[0].tolist()
    assert kept[-1, 0] >= points[-8, 0]  # a step of 8: the last row kept is among the cloud's last 8
    assert len(decimate(points[:10], 4_000)) == 10


def test_patch_edges_mark_borders_between_patches() -> None:
    ids = np.array([[0, 0, 1], [0, 0, 1], [-1, -1, 1]], np.int32)
    assert patch_edges(ids).tolist() == [[PATCH, EDGE, PATCH], [EDGE, EDGE, PATCH], [0, 0, PATCH]]


def test_compressed_images_pass_as_their_bytes_of_a_known_media_type() -> None:
    data = np.arange(3, dtype=np.uint8)
    msg = make("sensor_msgs/msg/CompressedImage", format="rgb8; jpeg compressed bgr8", data=data)
    assert (encoded_bytes("cam", msg), media_type("cam", msg)) == (b"\x00\x01\x02", "image/jpeg")
    assert media_type("cam", make("sensor_msgs/msg/CompressedImage", format="png")) == "image/png"
    with pytest.raises(ValueError, match="cam: empty compressed image"):
        encoded_bytes("cam", make("sensor_msgs/msg/CompressedImage", format="png"))
    with pytest.raises(ValueError, match="cam: unsupported compressed format 'tiff'"):
        media_type("cam", make("sensor_msgs/msg/CompressedImage", format="tiff"))


def test_optimize_rrd_merges_chunks_and_keeps_every_row(tmp_path) -> None:
    import rerun as rr
    from rerun.chunk import RrdReader

    from services.viewer.sinks import optimize_rrd

    path = tmp_path / "many.rrd"
    rec = rr.RecordingStream("terrain-fusion-test")
    rec.save(str(path))
    for i in range(50):  # a flush after every row: one chunk each, as a slow live stream gives
        rec.set_time("frame", sequence=i)
        rec.log("series", rr.Scalars(float(i)))
        rec.flush()
    rec.disconnect()
    chunks_before = len([c for c in RrdReader(path).stream().to_chunks() if c.entity_path == "/series"])
    optimize_rrd(path)
    chunks = [c for c in RrdReader(path).stream().to_chunks() if c.entity_path == "/series"]
    assert chunks_before == 50 and len(chunks) < 5 and sum(c.num_rows for c in chunks) == 50


def _numpy_patch_edges(ids: np.ndarray) -> np.ndarray:
    """patch_edges as numpy's boolean masks say it (what OpenCV's comparisons replaced)."""
    out = np.where(ids >= 0, np.uint8(PATCH), np.uint8(0))
    border = np.zeros(ids.shape, dtype=bool)
    border[:, :-1] |= ids[:, :-1] != ids[:, 1:]
    border[:-1, :] |= ids[:-1, :] != ids[1:, :]
    out[border & (ids >= 0)] = EDGE
    return out


@pytest.mark.parametrize("shape", [(480, 640), (7, 9), (1, 5), (5, 1), (1, 1), (0, 3)])
def test_patch_edges_agree_with_numpy_masks(shape) -> None:
    rng = np.random.default_rng(sum(shape))
    noisy = rng.integers(-1, 4, shape).astype(np.int32)
    blocks = np.repeat(np.repeat(rng.integers(-1, 400, (60, 80)), 8, 0), 8, 1)[: shape[0], : shape[1]]
    for ids in (noisy, blocks.astype(np.int32), noisy.astype(np.int64), noisy.astype(np.int16)):
        np.testing.assert_array_equal(patch_edges(ids), _numpy_patch_edges(ids))


def test_a_segmentation_image_holds_the_arrays_rerun_makes() -> None:
    ids = np.random.default_rng(5).integers(0, 4, (48, 64)).astype(np.uint8)
    for image, opacity in ((ids, 0.85), (ids[::2, 1::3], None)):  # a strided view is copied
        got, want = segmentation_image(image, opacity=opacity), rr.SegmentationImage(image, opacity=opacity)
        for field in ("buffer", "format", "opacity"):
            ours, theirs = getattr(got, field), getattr(want, field)
            assert (ours is None) == (theirs is None), field
            if ours is not None:
                assert ours.pa_array.equals(theirs.pa_array), field
    with pytest.raises(ValueError, match="uint8"):
        segmentation_image(ids.astype(np.int32))
