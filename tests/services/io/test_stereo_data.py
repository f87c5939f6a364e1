"""Stereo data loaders and the Middlebury report (committed Cones strip; full Cones when present)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.sensors.cahvor import CAHVORE
from services.io.stereo_data import load_middlebury, load_pds_product, middlebury_report


def test_load_middlebury_strip(test_data):
    left, right, gt, occluded = load_middlebury(test_data / "middlebury_cones_strip")
    assert left.shape == right.shape == gt.shape == occluded.shape == (150, 450)
    assert left.dtype == np.uint8 and gt.dtype == np.float32 and occluded.dtype == bool
    assert np.all((gt * 4) == np.round(gt * 4)) and 50 < gt.max() <= 60  # quarter-pixel steps
    assert 0.05 < occluded.mean() < 0.3


def test_report_on_strip(test_data):
    report = middlebury_report(test_data / "middlebury_cones_strip", repeats=1)
    assert report["image"]["width"] == 450
    assert report["sgbm"]["bad_nonocc"] < 0.11 and report["bm"]["bad_nonocc"] < 0.21
    assert report["sgbm"]["bad_nonocc"] < report["sgbm"]["bad_all"]
    assert report["bm"]["seconds"] > 0


def test_missing_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match="no Middlebury pair"):
        load_middlebury(tmp_path)


def test_load_pds_product(test_data):
    p = load_pds_product(test_data / "mer_hazcam_crop.IMG")
    assert isinstance(p.camera_model, CAHVORE) and p.image.shape == (64, 64)


@pytest.mark.data
def test_report_on_full_cones(real_data):
    """Full Cones 450x375: measured SGBM 0.142 all / 0.058 non-occluded, BM 0.202 / 0.106."""
    report = middlebury_report(real_data("middlebury_cones"), repeats=1)
    assert report["sgbm"]["bad_all"] < 0.16 and report["sgbm"]["bad_nonocc"] < 0.07
    assert report["bm"]["bad_all"] < 0.23 and report["bm"]["bad_nonocc"] < 0.12
