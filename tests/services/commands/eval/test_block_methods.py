"""Tests of the named block-method catalogue, the CV groups and the block-feature cache."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.evaluation.experiment import LabelledFrame
from pipeline.features.blocks import BlockFeatureConfig
from services.commands.eval.block_methods import CATALOGUE, DEFAULT, cv_groups, select_methods
from services.io.block_cache import cached_features
from services.io.datasets import MARSSCAPES_SOL_SPLIT, ai4mars_site, ai4mars_split


def test_select_methods():
    assert [m.name for m in select_methods(None)] == list(DEFAULT)
    assert select_methods("none") == []
    assert len(select_methods("all")) == len(CATALOGUE)
    assert [m.name for m in select_methods("mlp_ctx, lr_block")] == ["mlp_ctx", "lr_block"]
    with pytest.raises(ValueError, match="unknown block methods"):
        select_methods("mlp_ctx,svm")
    # an average brings its members, once, before it
    assert [m.name for m in select_methods("mlp_cnn_avg,cnn")] == ["mlp_ctx_ens", "cnn", "mlp_cnn_avg"]


def test_ai4mars_split_keeps_every_site_on_one_side():
    sites = [5, 5, 5, 8, 8, 10, 10, 10, 10, 15, 21, 21]  # in spacecraft-clock order
    ids = [f"NLA_4{k:08d}EDR_F{s:03d}0000NCAM00001M1" for k, s in enumerate(sites)]
    train, test = ai4mars_split(ids[::-1])  # the order given does not matter
    assert train == ids[:5] and test == ids[5:]  # 5 of 12 (cut after site 8) is nearer half than 9 of 12
    assert not {ai4mars_site(i) for i in train} & {ai4mars_site(i) for i in test}


def test_ai4mars_sites_and_groups():
    assert ai4mars_site("NLA_409036068EDR_F0051606NCAM00348M1") == "005"
    assert ai4mars_site("plain") == "plain"
    ids = [f"NLA_4{k:08d}EDR_F{site:03d}0000NCAM00001M1" for k, site in enumerate([1, 1, 2, 3, 3, 4, 5, 6])]
    groups = cv_groups("ai4mars", ids, n_folds=3)
    folds = [groups(i) for i in ids]
    assert folds == ["sites0"] * 3 + ["sites1"] * 3 + ["sites2"] * 2  # 6 sites, 2 per fold, never split
    # MarsScapes: leave one sol out for a few sols (the legacy split), else 4 folds of whole sols
    assert cv_groups("marsscapes", ["125_1"])("125_1") == "125"
    train = MARSSCAPES_SOL_SPLIT["train"]
    groups = cv_groups("marsscapes", train)
    assert groups("438_1") == groups("438_3") == "fold2" and groups("125_1") == "fold0"
    assert {groups(i) for i in train} == {"fold0", "fold1", "fold2", "fold3"}


def test_block_feature_cache_hits(tmp_path):
    rng = np.random.default_rng(0)
    frame = LabelledFrame("x", rng.integers(0, 256, (32, 48, 3), dtype=np.uint8), np.zeros((32, 48), np.uint8))
    features_of = cached_features(BlockFeatureConfig(families=("rgb", "lbp")), folder=tmp_path)
    a, names = features_of(frame)
    files = list(tmp_path.glob("*.npz"))
    assert len(files) == 1
    b, names_b = features_of(frame)
    np.testing.assert_array_equal(a, b)
    assert names == names_b and a.shape == (2, 3, len(names))
    other = cached_features(BlockFeatureConfig(families=("rgb",)), folder=tmp_path)(frame)[0]
    assert other.shape[2] == 6 and len(list(tmp_path.glob("*.npz"))) == 2
