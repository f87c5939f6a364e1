"""Tests of pipeline.classify.confidence: the calibrated P(y_t) of Eq. 34 (mid-rank, product of uniform ranks)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import kstest

from pipeline.classify.confidence import density_confidence, product_confidence


def test_density_confidence_is_the_mid_rank():
    ref = np.array([3.0, 0.0, 2.0, 1.0])
    got = density_confidence(np.array([1.5, 1.0, -5.0, 10.0, np.nan]), ref)
    np.testing.assert_allclose(got, [0.5, 3 / 8, 0.0, 1.0, np.nan])
    with pytest.raises(ValueError, match="reference"):
        density_confidence(np.zeros(2), np.array([np.nan]))


def test_product_confidence_is_calibrated():
    u = np.array([[0.3, np.nan, np.nan], [0.5, 0.2, np.nan], [np.nan, np.nan, np.nan], [0.0, 0.5, 0.5]])
    got = product_confidence(u)
    p = 0.1
    np.testing.assert_allclose(got[:2], [0.3, p * (1 - np.log(p))])
    assert np.isnan(got[2]) and got[3] == 0.0
    # uniform on independent uniform ranks, for 3 modalities
    rng = np.random.default_rng(0)
    assert kstest(product_confidence(rng.random((5000, 3))), "uniform").pvalue > 0.01


def _mid_rank(values: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The mid-rank written out: per value the counts of reference values below and at most it."""
    ref = reference[np.isfinite(reference)]
    out = np.array([((ref < v).sum() + (ref <= v).sum()) / (2.0 * ref.size) for v in values])
    out[np.isnan(values)] = np.nan
    return out


@pytest.mark.parametrize("ties", [False, True])
def test_a_sorted_reference_rates_as_density_confidence_and_the_counts_written_out(ties):
    """DensityReference (sorted once; one search when the reference has no ties) gives the counts written out,
    values equal to references, outside them, infinite and NaN included; with or without ties."""
    from pipeline.classify.confidence import DensityReference

    rng = np.random.default_rng(3)
    reference = rng.normal(0.0, 3.0, 2000)
    if ties:
        reference[:300] = np.round(reference[:300], 1)
    reference = np.r_[reference, np.nan, np.inf]
    values = np.r_[
        rng.normal(0.0, 4.0, 500), reference[:50], -np.inf, np.inf, np.nan, reference[np.isfinite(reference)].max()
    ]
    ranks = DensityReference(reference)
    assert ranks._distinct == (not ties)
    want = _mid_rank(values, reference)
    np.testing.assert_array_equal(ranks.confidence(values), want)
    np.testing.assert_array_equal(density_confidence(values, reference), want)
    np.testing.assert_array_equal(density_confidence(values, ranks), want)
    with pytest.raises(ValueError, match=r"\(n,\)"):
        ranks.confidence(np.zeros((2, 2)))


def _product_confidence_written_out(u: np.ndarray) -> np.ndarray:
    """The product-of-uniforms distribution function of product_confidence, row by row."""
    out = np.full(len(u), np.nan)
    for r, row in enumerate(u):
        present = row[~np.isnan(row)]
        if present.size:
            p = np.prod(present)
            out[r] = (
                0.0
                if p == 0
                else min(1.0, p * sum((-np.log(p)) ** j / np.prod(np.arange(1, j + 1)) for j in range(present.size)))
            )
    return out


def test_product_confidence_equals_the_series_written_out():
    rng = np.random.default_rng(4)
    u = rng.random((3000, 3))
    u[rng.random(u.shape) < 0.25] = np.nan
    u[:5, 0] = 0.0
    u[5:10] = 1.0
    got = product_confidence(u)
    np.testing.assert_allclose(got, _product_confidence_written_out(u), rtol=1e-12, atol=1e-15)
    assert np.array_equal(np.isnan(got), np.isnan(u).all(axis=1))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        product_confidence(np.array([[0.5, 1.5]]))
