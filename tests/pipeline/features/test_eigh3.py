"""The compiled 3x3 Jacobi eigen-solver agrees with np.linalg.eigh."""

import numpy as np
import pytest

from pipeline.features.eigh3 import eigh_3x3


def _plane_covariances(rng: np.random.Generator, n: int) -> np.ndarray:
    """Covariances of 20 cm patches of noisy, tilted planes: two eigenvalues ~3e-3 m^2, one 1e-4-1e-9 of them."""
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    spread = np.stack([rng.uniform(2e-3, 4e-3, n), rng.uniform(1e-3, 3e-3, n), 3e-3 * 10 ** rng.uniform(-9, -4, n)])
    return q @ (spread.T[:, :, None] * np.swapaxes(q, 1, 2))


def test_eigh_3x3_matches_numpy_eigh():
    rng = np.random.default_rng(12)
    a = np.concatenate([_plane_covariances(rng, 2000), rng.normal(size=(500, 3, 3))])
    a = (a + np.swapaxes(a, 1, 2)) / 2
    w, v = eigh_3x3(a)
    w_ref, v_ref = np.linalg.eigh(a)
    eps = np.finfo(np.float64).eps
    scale = np.abs(w_ref).max(axis=1)
    assert (np.abs(w - w_ref) <= 16 * eps * scale[:, None]).all()  # a few ulps of the largest, as LAPACK's
    # each eigenvector, up to sign, within rounding over its eigenvalue's gap (~2 ulps here, 4 at most)
    for k in range(3):
        gap = np.abs(w_ref[:, k, None] - np.delete(w_ref, k, axis=1)).min(axis=1)
        sine = np.linalg.norm(np.cross(v[:, :, k], v_ref[:, :, k]), axis=1)
        assert (sine <= 8 * eps * scale / gap).all()
    normals = v[:, :, 0]  # what the plane fits take: the eigenvector of the smallest eigenvalue
    assert np.linalg.norm(np.cross(normals[:2000], v_ref[:2000, :, 0]), axis=1).max() < 1e-13
    np.testing.assert_allclose(np.einsum("nij,nik->njk", v, v), np.broadcast_to(np.eye(3), a.shape), atol=1e-14)


def test_eigh_3x3_degenerate_matrices():
    """Zero, rank-one, repeated and diagonal matrices, and an empty stack: eigenvalues as eigh's, an orthonormal
    basis whatever the multiplicity."""
    e = np.array([1.0, 2.0, 3.0]) / np.sqrt(14)
    a = np.stack([np.zeros((3, 3)), np.outer(e, e), np.eye(3) * 2.5, np.diag([3.0, 1.0, 2.0]), np.diag([1e-30, 1, 1])])
    w, v = eigh_3x3(a)
    np.testing.assert_allclose(w, np.linalg.eigh(a)[0], atol=1e-15)
    np.testing.assert_allclose(np.einsum("nij,nik->njk", v, v), np.broadcast_to(np.eye(3), a.shape), atol=1e-15)
    np.testing.assert_allclose(np.einsum("nij,njk->nik", a, v), v * w[:, None, :], atol=1e-15)
    assert eigh_3x3(np.zeros((0, 3, 3)))[0].shape == (0, 3)
    with pytest.raises(ValueError, match="3, 3"):
        eigh_3x3(np.zeros((2, 2, 2)))
