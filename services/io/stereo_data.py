"""Stereo data from disk: the Middlebury Cones pair, MER PDS3 products, and the stereo-eval report.

File reading lives here; the algorithms are in ``pipeline.sensors.stereo`` / ``pipeline.sensors.pds``. The lead wires
:func:`middlebury_report` into the CLI as ``terrain stereo-eval``.
"""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import tifffile

from pipeline.sensors.pds import PDSProduct, read_pds3
from pipeline.sensors.stereo import StereoConfig, bad_pixel_rate, compute_disparity, stereo_coverage
from services.runtime.timing import timed

log = logging.getLogger(__name__)

#: Middlebury file names: full set (CNES/Pandora copy, TIFF) and the committed crop (PNG, gt x 4 in 16 bits).
_TIFF_NAMES = ("left.tif", "right.tif", "disp_left.tif", "mask_from_occlusion_left.tif")
_PNG_NAMES = ("left.png", "right.png", "disp_left_x4.png", "occlusion_left.png")
#: BM parameters tuned on Cones (9x9 window, no uniqueness or speckle filtering: both cost coverage there).
BM_CONFIG = StereoConfig(algorithm="bm", block_size=9, uniqueness_ratio=0, speckle_window_size=0)


def _read(path: Path, flags: int) -> np.ndarray:
    if not path.is_file():
        raise FileNotFoundError(f"stereo data file not found: {path}")
    if path.suffix.lower() in (".tif", ".tiff"):
        return _read_tiff(path)
    image = cv2.imread(str(path), flags)
    if image is None:
        raise ValueError(f"cannot decode image file {path}")
    return image


def _read_tiff(path: Path) -> np.ndarray:
    """tifffile, with its warning about the Pandora copies' GDAL_NODATA tag (-FLT_MAX) silenced."""
    tiff_log = logging.getLogger("tifffile")
    level = tiff_log.level
    tiff_log.setLevel(logging.ERROR)
    try:
        image = tifffile.imread(path)
    finally:
        tiff_log.setLevel(level)
    return image[..., 0] if image.ndim == 3 else image


def load_middlebury(folder: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Load a Middlebury pair with its left ground truth and occlusion mask.

    Reads either the full set's TIFFs (``left.tif``, ``right.tif``, ``disp_left.tif`` float32 pixels,
    ``mask_from_occlusion_left.tif`` 1 = occluded) or the committed crop's PNGs (``left.png``,
    ``right.png``, ``disp_left_x4.png`` uint16 disparity x 4, ``occlusion_left.png`` non-zero = occluded).

    Returns
    -------
    left, right : (H, W) uint8
    disparity : (H, W) float32
        Ground-truth left disparity in pixels, 0 = unknown.
    occluded : (H, W) bool
    """
    folder = Path(folder)
    if (folder / _TIFF_NAMES[0]).is_file():
        names, scale = _TIFF_NAMES, 1.0
    elif (folder / _PNG_NAMES[0]).is_file():
        names, scale = _PNG_NAMES, 0.25
    else:
        raise FileNotFoundError(f"no Middlebury pair in {folder} (want {_TIFF_NAMES[0]} or {_PNG_NAMES[0]})")
    left = _read(folder / names[0], cv2.IMREAD_GRAYSCALE)
    right = _read(folder / names[1], cv2.IMREAD_GRAYSCALE)
    disparity = _read(folder / names[2], cv2.IMREAD_UNCHANGED).astype(np.float32) * np.float32(scale)
    occluded = _read(folder / names[3], cv2.IMREAD_UNCHANGED) > 0
    if not left.shape == right.shape == disparity.shape == occluded.shape:
        raise ValueError(
            f"{folder}: image sizes differ: {left.shape}, {right.shape}, {disparity.shape}, {occluded.shape}"
        )
    return left, right, disparity, occluded


def load_pds_product(path: str | Path) -> PDSProduct:
    """Read a MER PDS3 ``.IMG`` file and parse it (:func:`pipeline.sensors.pds.read_pds3`; errors name the file)."""
    path = Path(path)
    return read_pds3(path.read_bytes(), source=str(path))


def middlebury_report(
    folder: str | Path,
    *,
    config: StereoConfig | None = None,
    bm_config: StereoConfig | None = None,
    repeats: int = 3,
) -> dict:
    """Bad-pixel rates (> 1 px, invalid counts as bad) and run times of SGBM and BM on a Middlebury pair.

    Parameters
    ----------
    folder : path
        A folder :func:`load_middlebury` reads.
    config : StereoConfig
        SGBM parameters (default ``StereoConfig()``; its algorithm field is forced to "sgbm").
    bm_config : StereoConfig
        BM parameters (default :data:`BM_CONFIG`; algorithm forced to "bm").
    repeats : int
        Timed runs per matcher (the median is reported).

    Returns
    -------
    dict
        ``{"image": {"width", "height", "known_pixels", "nonoccluded_pixels"}, "sgbm": {...}, "bm": {...}}``
        where each matcher entry holds ``bad_all``, ``bad_nonocc``, ``coverage`` (fractions) and
        ``seconds`` (median run time).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    configs = {
        "sgbm": replace(config or StereoConfig(), algorithm="sgbm"),
        "bm": replace(bm_config or BM_CONFIG, algorithm="bm"),
    }
    left, right, gt, occluded = load_middlebury(folder)
    report: dict = {
        "image": {
            "width": int(left.shape[1]),
            "height": int(left.shape[0]),
            "known_pixels": int(np.count_nonzero(gt > 0)),
            "nonoccluded_pixels": int(np.count_nonzero((gt > 0) & ~occluded)),
        }
    }
    for algorithm, cfg in configs.items():
        disparity, times = timed(lambda cfg=cfg: compute_disparity(left, right, config=cfg), repeats)
        seconds = float(np.median(times))
        report[algorithm] = {
            "bad_all": bad_pixel_rate(disparity, gt),
            "bad_nonocc": bad_pixel_rate(disparity, gt, mask=~occluded),
            "coverage": stereo_coverage(disparity),
            "seconds": seconds,
            "block_size": cfg.block_size,
        }
        log.info(
            "%s on %s: bad %.3f all, %.3f non-occluded, %.1f ms",
            algorithm,
            folder,
            report[algorithm]["bad_all"],
            report[algorithm]["bad_nonocc"],
            1e3 * seconds,
        )
    return report
