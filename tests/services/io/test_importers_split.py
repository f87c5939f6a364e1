"""``terrain import --split/--ids/--scale``: one side of the documented split, so the other stays unseen."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from pipeline.classes import MARS
from schemas import topics as T
from services.io import datasets
from services.io.frames import FrameStats, read_stereo_frames
from services.io.importers import IMPORT_METADATA, SPLITS, choose_images, run, split_ids

SOL = datasets.MARSSCAPES_SOL_SPLIT


def _image(pid: str, w: int = 64, h: int = 32) -> datasets.LabelledImage:
    rng = np.random.default_rng(len(pid))
    labels = np.zeros((h, w), np.uint8)
    labels[:, w // 2:] = 1
    return datasets.LabelledImage(pid, rng.integers(0, 256, (h, w, 3), dtype=np.uint8), labels, MARS)


def test_marsscapes_sides_are_the_split_by_sol():
    every = sorted(SOL["train"] + SOL["test"])
    assert SPLITS == ("all", "train", "test")
    assert split_ids("marsscapes", every, "train") == list(SOL["train"])
    assert split_ids("marsscapes", every, "test") == list(SOL["test"])
    assert split_ids("marsscapes", every, "all") == every
    assert split_ids("marsscapes", ["147_1", "125_1", "340_1"], "test") == ["147_1", "340_1"]  # those present
    with pytest.raises(ValueError, match="neither side"):
        split_ids("marsscapes", ["999_1"], "train")


def test_ai4mars_sides_are_the_split_by_site():
    ids = ["NLA_409036068EDR_F0051606NCAM00201M1", "NLA_409036000EDR_F0051606NCAM00201M1",
           "NLB_450000000EDR_F0600000NCAM00201M1", "NLB_460000000EDR_F0700000NCAM00201M1"]
    train, test = datasets.ai4mars_split(ids)
    assert split_ids("ai4mars", ids, "train") == train and split_ids("ai4mars", ids, "test") == test
    assert not set(train) & set(test)


def test_ids_and_scale_choose_and_shrink_the_images():
    images = [_image(p) for p in ("125_1", "147_1", "340_1")]
    out = choose_images(images, "marsscapes", split="test", ids="340_1", scale=0.5)
    assert [im.id for im in out] == ["340_1"]
    assert out[0].image.shape == (16, 32, 3) and out[0].labels.shape == (16, 32)
    assert set(np.unique(out[0].labels)) == {0, 1}  # labels resized nearest: no new ids
    with pytest.raises(ValueError, match="125_1: not among the 2 test images"):
        choose_images(images, "marsscapes", split="test", ids="125_1")
    with pytest.raises(ValueError, match="scale"):
        choose_images(images, "marsscapes", scale=1.5)


def test_the_import_of_one_side_writes_only_its_images(tmp_path):
    root = tmp_path / "marsscapes"
    (root / "image").mkdir(parents=True)
    (root / "semantic").mkdir()
    import cv2

    for pid in ("125_1", "147_1", "340_1"):
        im = _image(pid)
        label_rgb = np.zeros((*im.labels.shape, 3), np.uint8)
        label_rgb[im.labels == 0] = (0, 255, 0)  # bedrock = rock
        label_rgb[im.labels == 1] = (255, 0, 255)  # sand
        cv2.imwrite(str(root / "image" / f"{pid}.png"), im.image[..., ::-1])
        cv2.imwrite(str(root / "semantic" / f"{pid}_color.png"), label_rgb[..., ::-1])
    out = tmp_path / "test.mcap"
    args = argparse.Namespace(dataset="marsscapes", dir=root, out=out, classes=None, namespace=T.DEFAULT_NAMESPACE,
                              split="test", ids=None, scale=1.0)
    assert run(args) == 0
    stats = FrameStats()
    frames = list(read_stereo_frames(out, stats=stats))
    meta = stats.metadata[IMPORT_METADATA]
    assert json.loads(meta["ids"]) == ["147_1", "340_1"] and meta["split"] == "test"
    assert len(frames) == 2 and all(set(np.unique(f.labels)) == {0, 1} for f in frames)
