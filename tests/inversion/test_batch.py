"""Batched small-matrix algebra (drake_stableinv.inversion._batch): the closed forms against
LAPACK."""

import numpy as np

from drake_stableinv.inversion._batch import _BatchSigmaOfInverse, _Det3, _LargestEigenvalue3


def test_three_by_three_closed_forms_against_lapack():
    rng = np.random.default_rng(3)
    G = rng.standard_normal((2000, 3, 3))
    G[:5] *= 1e-6  # scaled
    G[5] = np.diag([1.0, 1e-9, 1e3])  # ill conditioned
    G[6] = np.eye(3)  # repeated singular values
    G[7, :, 2] = G[7, :, 0] + G[7, :, 1]  # singular
    sigma, sign = _BatchSigmaOfInverse(G)
    sv = np.linalg.svd(G, compute_uv=False)
    np.testing.assert_allclose(sigma * sv[:, 0], 1.0, rtol=1e-12)
    det = np.linalg.det(G)
    np.testing.assert_allclose(_Det3(G), det, rtol=1e-10, atol=1e-14)
    ok = np.abs(det) > 1e-12 * np.prod(sv, axis=1).max()
    assert np.all(sign[ok] == np.sign(det[ok]))
    S = np.swapaxes(G, 1, 2) @ G
    np.testing.assert_allclose(_LargestEigenvalue3(S), np.linalg.eigvalsh(S)[:, -1], rtol=1e-12)
    bad = G.copy()
    bad[0, 0, 0] = np.nan
    s_bad, sign_bad = _BatchSigmaOfInverse(bad)
    assert np.isnan(s_bad[0]) and np.isnan(sign_bad[0]) and np.all(np.isfinite(s_bad[1:]))
