"""Tests of pipeline.classify.fusion: Bayesian (Eq. 18-19, 26-28), meta-classifier (Eq. 20-21) and data fusion (Eq.
22-24)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import expit
from scipy.stats import norm
from sklearn.exceptions import NotFittedError

from pipeline.classes import BEACH, COLOR_MARS, MARS, TEXTURE, UNKNOWN
from pipeline.classify.fusion import (
    BEACH_TABLE,
    MARS_TABLE,
    DataFusionClassifier,
    GroupingTable,
    MetaClassifier,
    bayes_fuse,
    check_posteriors,
    finite_rows,
    missing_modalities,
)

MARS_MODS = {"color": COLOR_MARS, "texture": TEXTURE, "range": COLOR_MARS}
BEACH_MODS = {"color": BEACH, "texture": TEXTURE, "range": COLOR_MARS}


def test_mars_table_is_eq_26_to_28():
    assert MARS_TABLE.classes == MARS.names
    assert MARS_TABLE.modalities == ("color", "texture", "range")
    assert MARS_TABLE.to_dict() == {
        "rock": [{"color": "rock", "texture": "smooth", "range": "rock"}],
        "sand": [{"color": "sand", "texture": "smooth", "range": "sand"}],
        "mixed": [
            {"color": "rock", "texture": "rough", "range": "rock"},
            {"color": "sand", "texture": "rough", "range": "sand"},
        ],
    }


def test_bayes_mars_hand_example_eq_26_28():
    # P(R|c)=.8, P(R|r)=.6, P(Sm|t)=.3
    post = {"color": np.array([[0.8, 0.2]]), "range": np.array([[0.6, 0.4]]), "texture": np.array([[0.3, 0.7]])}
    res = bayes_fuse(post, MARS_TABLE, MARS_MODS)
    rock, sand = 0.8 * 0.6 * 0.3, 0.2 * 0.4 * 0.3  # Eq. 26, 27
    mixed = 0.8 * 0.6 * 0.7 + 0.2 * 0.4 * 0.7  # Eq. 28
    total = rock + sand + mixed
    np.testing.assert_allclose(res.posteriors, [[rock / total, sand / total, mixed / total]])
    np.testing.assert_allclose(res.evidence, [0.56])
    assert res.labels.tolist() == [MARS.index("mixed")]
    assert res.missing.tolist() == [0]
    assert res.posteriors.dtype == np.float64 and res.labels.dtype == np.uint8 and res.missing.dtype == np.uint8


def test_bayes_missing_range_drops_out_and_is_marked():
    nan = np.nan
    post = {
        "color": np.array([[0.8, 0.2], [0.8, 0.2]]),
        "range": np.array([[0.6, 0.4], [nan, nan]]),
        "texture": np.array([[0.3, 0.7], [0.3, 0.7]]),
    }
    res = bayes_fuse(post, MARS_TABLE, MARS_MODS)
    # row 1 without range: rock = .8*.3, sand = .2*.3, mixed = .8*.7 + .2*.7 = .7 (factor 1, sum 1)
    np.testing.assert_allclose(res.posteriors[1], [0.24, 0.06, 0.7])
    assert res.missing.tolist() == [0, 0b100]  # bit 2 = range
    assert res.labels.tolist() == [2, 2]


def test_bayes_absent_modality_all_missing_and_zero_evidence():
    post = {
        "color": np.array([[1.0, 0.0], [np.nan, np.nan], [0.5, 0.5]]),
        "texture": None,
        "range": np.array([[0.0, 1.0], [np.nan, np.nan], [0.5, 0.5]]),
    }
    res = bayes_fuse(post, MARS_TABLE, MARS_MODS)
    assert res.missing.tolist() == [0b010, 0b111, 0b010]
    # row 0: color says rock for sure, range says sand for sure: no cell of the table holds mass
    assert res.labels.tolist()[:2] == [UNKNOWN, UNKNOWN]
    assert np.isnan(res.posteriors[:2]).all()
    assert res.evidence[0] == 0.0 and np.isnan(res.evidence[1])
    # row 2 without texture: rock = .25, sand = .25, mixed = .25 + .25
    np.testing.assert_allclose(res.posteriors[2], [0.25, 0.25, 0.5])
    with pytest.raises(ValueError, match="n_patches"):
        bayes_fuse({"color": None}, MARS_TABLE, MARS_MODS)
    everything_absent = bayes_fuse({}, MARS_TABLE, MARS_MODS, n_patches=2)
    assert everything_absent.labels.tolist() == [UNKNOWN, UNKNOWN]


def test_same_class_space_eq_18():
    table = GroupingTable.same_class_space(("a", "b"), ("color", "texture"))
    res = bayes_fuse(
        {"color": np.array([[0.9, 0.1]]), "texture": np.array([[0.2, 0.8]])},
        table,
        {"color": ("a", "b"), "texture": ("a", "b")},
    )
    np.testing.assert_allclose(res.posteriors, [[0.18 / 0.26, 0.08 / 0.26]])


def test_beach_table_hand_example():
    assert BEACH_TABLE.classes == BEACH.names
    post = {"color": np.array([[0.2, 0.1, 0.7]]), "texture": np.array([[0.4, 0.6]]), "range": np.array([[0.3, 0.7]])}
    res = bayes_fuse(post, BEACH_TABLE, BEACH_MODS)
    rock = 0.2 * 0.3 * (0.4 + 0.6)
    sand = 0.1 * 0.7 * 0.4
    grass = 0.7 * 0.6 * (0.7 + 0.3)
    total = rock + sand + grass
    np.testing.assert_allclose(res.posteriors, [[rock / total, sand / total, grass / total]])
    assert res.labels.tolist() == [BEACH.index("grass")]


def test_table_validation_names_the_bad_key():
    with pytest.raises(ValueError, match=r"groups\['rock'\]"):
        GroupingTable.from_dict({"rock": {"color": "rock"}})
    with pytest.raises(ValueError, match=r"groups\['sand'\]\[0\]"):
        GroupingTable.from_dict({"sand": [{}]})
    bad = GroupingTable.from_dict({"rock": [{"color": "rok"}], "sand": [{"colour": "sand"}]})
    with pytest.raises(ValueError, match=r"table\['rock'\]\[0\]\['color'\]: class 'rok'"):
        bad.check(MARS_MODS)
    with pytest.raises(ValueError, match="modality 'colour'"):
        GroupingTable.from_dict({"sand": [{"colour": "sand"}]}).check(MARS_MODS)
    with pytest.raises(ValueError, match=r"posteriors\['color'\]"):
        bayes_fuse({"color": np.array([[0.5, 0.6]])}, MARS_TABLE, MARS_MODS)
    with pytest.raises(ValueError, match="lidar"):
        bayes_fuse({"lidar": np.array([[0.5, 0.5]])}, MARS_TABLE, MARS_MODS)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 30))
def test_bayes_rows_sum_to_one_and_mask_matches_nans(seed, n):
    rng = np.random.default_rng(seed)
    post, drop = {}, {}
    for m, k in (("color", 2), ("texture", 2), ("range", 2)):
        P = rng.dirichlet(np.ones(k), size=n)
        drop[m] = rng.random(n) < 0.3
        P[drop[m]] = np.nan
        post[m] = P
    res = bayes_fuse(post, MARS_TABLE, MARS_MODS)
    expect = drop["color"] * 1 + drop["texture"] * 2 + drop["range"] * 4
    assert res.missing.tolist() == expect.tolist()
    ok = res.labels != UNKNOWN
    assert (ok == (expect != 7)).all()  # Dirichlet rows have no exact zeros: evidence > 0
    np.testing.assert_allclose(res.posteriors[ok].sum(axis=1), 1.0)
    assert (res.labels[ok] == np.argmax(res.posteriors[ok], axis=1)).all()


# ---- synthetic fusion gain: two independent 70 % classifiers


D70 = norm.ppf(0.70)  # class means at +-d with unit noise give Phi(d) = 70 % per classifier


def _two_views(n: int, seed: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 2, n)
    post = {}
    for m in ("color", "texture"):
        s = (2 * y - 1) * D70 + rng.standard_normal(n)
        p1 = expit(2 * D70 * s)  # the exact posterior of that view
        post[m] = np.column_stack([1 - p1, p1])
    return post, y


def test_fusion_beats_each_view_and_meta_learns_it():
    post, y = _two_views(4000, seed=1)
    acc = {m: (np.argmax(P, axis=1) == y).mean() for m, P in post.items()}
    assert 0.67 < acc["color"] < 0.73 and 0.67 < acc["texture"] < 0.73
    table = GroupingTable.same_class_space(("a", "b"), ("color", "texture"))
    res = bayes_fuse(post, table, {"color": ("a", "b"), "texture": ("a", "b")})
    bayes_acc = (res.labels == y).mean()
    # independent views: the product is the joint posterior, accuracy Phi(sqrt(2) d) = 77.0 %
    assert abs(bayes_acc - norm.cdf(np.sqrt(2) * D70)) < 0.02 and bayes_acc > max(acc.values()) + 0.04
    train, ytrain = _two_views(3000, seed=2)
    meta = MetaClassifier(n_components=2).fit(train, ytrain)
    meta_acc = (meta.predict(post) == y).mean()
    assert meta_acc > max(acc.values()) + 0.04
    assert abs(meta_acc - bayes_acc) < 0.02


# ---- meta-classifier: one model per modality subset


def _mars_patches(n: int, seed: int, p_missing_range: float = 0.3):
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, n)
    means = {
        "color": np.array([0.8, 0.3, 0.6]),
        "range": np.array([0.8, 0.3, 0.5]),
        "texture": np.array([0.3, 0.25, 0.8]),
    }  # P(first class) per fused class
    post = {}
    for m, mu in means.items():
        p = np.clip(mu[y] + 0.12 * rng.standard_normal(n), 0.01, 0.99)
        post[m] = np.column_stack([p, 1 - p])
    post["range"][rng.random(n) < p_missing_range] = np.nan
    return post, y


def test_meta_fusion_feature_and_subset_models():
    post, y = _mars_patches(3000, seed=3)
    meta = MetaClassifier(n_components=2).fit(post, y)
    assert meta.modalities_ == ("color", "texture", "range")
    assert set(meta.models_) == {
        ("color", "texture", "range"),
        ("color", "texture"),
        ("color", "range"),
        ("texture", "range"),
        ("color",),
        ("texture",),
        ("range",),
    }
    assert meta.models_[("color", "texture", "range")].n_features_in_ == 3  # k-1 per modality (Eq. 21)
    test, yt = _mars_patches(1000, seed=4)
    used = meta.model_subsets(test)
    no_range = np.isnan(test["range"]).any(axis=1)
    assert (used[no_range] == 0b011).all() and (used[~no_range] == 0b111).all()
    # a patch without range is classified by the (color, texture) model: same as calling it directly
    X = np.column_stack([test["color"][no_range, 0], test["texture"][no_range, 0]])
    np.testing.assert_allclose(meta.predict_proba(test)[no_range], meta.models_[("color", "texture")].predict_proba(X))
    P = meta.predict_proba(test)
    np.testing.assert_allclose(P.sum(axis=1), 1.0)
    assert (meta.predict(test) == yt).mean() > 0.8
    conf = meta.confidence(test)
    assert ((conf >= 0) & (conf <= 1)).all() and 0.3 < conf.mean() < 0.7
    assert np.isfinite(meta.log_density(test)).all()


def test_meta_observed_subsets_fall_back_to_largest_trained():
    post, y = _mars_patches(2000, seed=5)
    post["texture"][np.isnan(post["range"]).any(axis=1)] = np.nan  # patterns: all three, or color alone
    meta = MetaClassifier(n_components=2, subsets="observed").fit(post, y)
    assert set(meta.models_) == {("color", "texture", "range"), ("color",)}
    test, _ = _mars_patches(10, seed=6, p_missing_range=0.0)
    test["range"][:3] = np.nan  # (color, texture): no model of its own -> the (color,) model
    test["color"][3] = np.nan  # (texture, range): no trained model inside -> none
    used = meta.model_subsets(test)
    assert used.tolist() == [0b001] * 3 + [0] + [0b111] * 6
    np.testing.assert_allclose(
        meta.predict_proba(test)[:3], meta.models_[("color",)].predict_proba(test["color"][:3, :1])
    )
    labels = meta.predict(test)
    assert labels[3] == UNKNOWN and np.isnan(meta.predict_proba(test)[3]).all()
    assert (np.delete(labels, 3) != UNKNOWN).all()
    # the stream's one-pass call gives both, NaN rows included
    post_once, conf_once = meta.predict_proba_and_confidence(test)
    np.testing.assert_allclose(post_once, meta.predict_proba(test), rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(conf_once, meta.confidence(test))


def test_meta_errors():
    post, y = _mars_patches(200, seed=7)
    with pytest.raises(NotFittedError):
        MetaClassifier().predict(post)
    meta = MetaClassifier(n_components=1).fit(post, y)
    with pytest.raises(ValueError, match="lidar"):
        meta.predict({**post, "lidar": post["color"]})
    with pytest.raises(ValueError, match=r"posteriors\['color'\]"):
        meta.predict({**post, "color": np.ones((200, 3)) / 3})
    with pytest.raises(ValueError, match="subsets"):
        MetaClassifier(subsets="some").fit(post, y)
    # UNKNOWN patches are ignored in training
    y2 = y.copy()
    y2[:50] = UNKNOWN
    assert MetaClassifier(n_components=1).fit(post, y2).classes_.tolist() == [0, 1, 2]


# ---- data fusion


def test_data_fusion_eq_24_with_missing_range():
    rng = np.random.default_rng(8)
    n = 3000
    y = rng.integers(0, 3, n)
    centres = rng.normal(size=(3, 9))
    X = centres[y] + 0.8 * rng.standard_normal((n, 9))
    inputs = {"range": X[:, :3].copy(), "color": X[:, 3:6], "texture": X[:, 6:]}
    inputs["range"][:600] = np.nan
    clf = DataFusionClassifier(n_components=2).fit(inputs, y)
    assert clf.modalities_ == ("range", "color", "texture")  # [alpha beta z R G B H D V] (Eq. 24)
    full = clf.models_[("range", "color", "texture")]
    assert full.n_features_in_ == 9
    np.testing.assert_allclose(full.feature_mean_, X[600:].mean(axis=0))  # range first, then color, texture
    used = clf.model_subsets(inputs)
    assert (used[:600] == 0b110).all() and (used[600:] == 0b111).all()
    assert (clf.predict(inputs) == y).mean() > 0.9
    np.testing.assert_allclose(clf.predict_proba(inputs).sum(axis=1), 1.0)
    assert clf.log_density(inputs).shape == (n,)


def test_missing_modalities_is_the_bitmask_bayes_fusion_reports():
    post, _ = _mars_patches(50, seed=9)
    post["texture"][5] = np.nan
    for inputs in (post, {k: v for k, v in post.items() if k != "color"}):
        expected = bayes_fuse(inputs, MARS_TABLE, MARS_MODS).missing
        assert expected.any()
        np.testing.assert_array_equal(missing_modalities(inputs, MARS_TABLE.modalities, 50), expected)


# ---- validated once: the checks, the Bayesian product and the subset routing against straightforward versions


def _check_written_out(P: np.ndarray) -> tuple[bool, np.ndarray]:
    """(valid, available) as the validation reads: rows all finite are data, and must be >= 0 and sum to 1."""
    ok = np.isfinite(P).all(axis=1)
    rows = P[ok]
    return bool(not (rows < 0).any() and not (np.abs(rows.sum(axis=1) - 1.0) > 1e-6).any()), ok


def test_finite_rows_and_the_posterior_check_equal_the_element_wise_versions():
    rng = np.random.default_rng(12)
    P = rng.dirichlet(np.ones(3), 400)
    specials = [np.nan, np.inf, -np.inf, 1e308]
    for i in range(60):  # a few rows with non-finite or huge entries, alone or together
        P[i, rng.integers(0, 3, rng.integers(1, 3))] = specials[i % 4]
    P[60] = [1e308, 1e308, -1e308]  # finite, its sum overflows
    np.testing.assert_array_equal(finite_rows(P), np.isfinite(P).all(axis=1))
    assert finite_rows(P)[60] and finite_rows(np.zeros((3, 0))).all()
    good = P.copy()
    good[np.isfinite(good).all(axis=1)] = [0.2, 0.3, 0.5]
    valid, ok = _check_written_out(good)
    assert valid
    checked = check_posteriors("color", good, 3)
    np.testing.assert_array_equal(checked.available, ok)
    np.testing.assert_array_equal(checked.values, good)
    for bad in ([0.5, 0.6, -0.1 + 1e-9], [0.2, 0.3, 0.5 + 2e-6], [1e308, 1e308, -1e308]):
        rows = good.copy()
        rows[100] = bad
        assert not _check_written_out(rows)[0]
        with pytest.raises(ValueError, match=r"posteriors\['color'\]: rows must be non-negative"):
            check_posteriors("color", rows)
    # once checked, only the shape is looked at
    assert check_posteriors("color", checked, 3) is checked
    with pytest.raises(ValueError, match=r"posteriors\['color'\] must be \(n, 2\)"):
        check_posteriors("color", checked, 2)


def _bayes_written_out(posts, table, names) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 18-19 row by row: each fused class the sum over its terms of the product of the present modalities'
    posteriors; (normalised posteriors, NaN where no modality or no evidence; evidence)."""
    n = len(next(iter(posts.values())))
    out, evidence = np.full((n, len(table.classes)), np.nan), np.full(n, np.nan)
    for r in range(n):
        here = {m: P[r] for m, P in posts.items() if np.isfinite(P[r]).all()}
        if not here:
            continue
        fused = np.array(
            [sum(np.prod([here[m][names[m].index(c)] for m, c in t if m in here]) for t in g) for g in table.terms]
        )
        evidence[r] = fused.sum()
        if evidence[r] > 0:
            out[r] = fused / evidence[r]
    return out, evidence


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 60))
def test_bayes_fuse_equals_the_products_written_out_and_takes_checked_posteriors(seed, n):
    rng = np.random.default_rng(seed)
    posts = {m: rng.dirichlet(np.ones(k), n) for m, k in (("color", 3), ("texture", 2), ("range", 2))}
    for P in posts.values():
        P[rng.random(n) < 0.3] = np.nan
    posts["color"][rng.random(n) < 0.2] = [0.0, 0.0, 1.0]  # grass for sure: no evidence where range or texture deny
    want, evidence = _bayes_written_out(posts, BEACH_TABLE, BEACH_MODS)
    given = {m: P.copy() for m, P in posts.items()}
    res = bayes_fuse(posts, BEACH_TABLE, BEACH_MODS)
    for m, P in posts.items():  # the inputs are left as they were
        np.testing.assert_array_equal(P, given[m])
    np.testing.assert_allclose(res.posteriors, want, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(res.evidence, evidence, rtol=1e-12, atol=1e-15)
    assert res.posteriors.flags.c_contiguous
    ok = ~np.isnan(want).any(axis=1)
    assert (res.labels[~ok] == UNKNOWN).all() and (res.labels[ok] == np.argmax(want[ok], axis=1)).all()
    checked = {m: check_posteriors(m, P) for m, P in posts.items()}
    again = bayes_fuse(checked, BEACH_TABLE, BEACH_MODS)
    for field in ("posteriors", "labels", "missing", "evidence"):
        np.testing.assert_array_equal(getattr(again, field), getattr(res, field))
    np.testing.assert_array_equal(missing_modalities(checked, BEACH_TABLE.modalities, n), res.missing)


def test_subset_routing_and_features_equal_each_model_called_on_its_patches():
    """predict_proba_and_confidence (features made once, each model's rows taken, routing and sorted references made
    once per fit) equals, patch by patch, the model model_subsets names, called on the features built directly,
    with confidence the rank among its training densities; fallbacks and patches without a model included."""
    post, y = _mars_patches(2000, seed=5)
    post["texture"][np.isnan(post["range"]).any(axis=1)] = np.nan
    meta = MetaClassifier(n_components=2, subsets="observed").fit(post, y)
    test, _ = _mars_patches(300, seed=6, p_missing_range=0.3)
    test["texture"][:20] = np.nan  # (color, range) and (color,): the (color,) model
    test["color"][20:30] = np.nan  # (texture, range), (texture,): none
    used = meta.model_subsets(test)
    assert {0, 0b001, 0b111} <= set(used.tolist())
    got_post, got_conf = meta.predict_proba_and_confidence({m: check_posteriors(m, P) for m, P in test.items()})
    for code in np.unique(used):
        rows = used == code
        if code == 0:
            assert np.isnan(got_post[rows]).all() and np.isnan(got_conf[rows]).all()
            continue
        subset = tuple(m for j, m in enumerate(meta.modalities_) if code >> j & 1)
        clf = meta.models_[subset]
        X = np.column_stack([test[m][rows, :-1] for m in subset])
        np.testing.assert_allclose(got_post[rows], clf.predict_proba(X), rtol=0, atol=1e-10)
        ref = np.sort(meta.reference_log_density_[subset])
        ld = clf.log_density(X)
        # the mid-rank of ln f(y) within 1e-9 (it ties references where patches repeat training features)
        low = np.searchsorted(ref, ld - 1e-9, "left") / ref.size
        high = np.searchsorted(ref, ld + 1e-9, "right") / ref.size
        assert ((low <= got_conf[rows]) & (got_conf[rows] <= high)).all()
        want = (np.searchsorted(ref, ld, "left") + np.searchsorted(ref, ld, "right")) / (2.0 * ref.size)
        np.testing.assert_array_equal(got_conf[rows][low == high], want[low == high])
        assert (low == high).mean() > 0.9
    # refitting drops what was made for the previous models
    meta.fit(post, y)
    assert "_prepared_cache" not in meta.__dict__ and "_routing_cache" not in meta.__dict__
    np.testing.assert_allclose(meta.predict_proba_and_confidence(test)[0], meta.predict_proba(test), atol=1e-12)
