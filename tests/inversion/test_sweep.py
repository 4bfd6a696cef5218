"""The banded linear problem of each sweep iteration (Appendix A).
"""

import numpy as np


def test_sweep_matrix_band_storage_equals_dense_matrix():
    """The block-by-block band storage of the sweep matrix is the matrix [C_s; dD/dz; C_u]."""
    from drake_stableinv.inversion.sweep import _SweepMatrix

    rng = np.random.default_rng(11)
    for d, ns, K in [(4, 1, 6), (3, 3, 5), (2, 0, 4)]:
        Dm = rng.standard_normal((K, d, d))
        Dp = rng.standard_normal((K, d, d))
        C_s = rng.standard_normal((ns, d))
        C_u = rng.standard_normal((d - ns, d))
        N = K + 1
        A = np.zeros((N * d, N * d))
        A[:ns, :d] = C_s
        for k in range(K):
            r = ns + k * d
            A[r : r + d, k * d : (k + 1) * d] = Dm[k]
            A[r : r + d, (k + 1) * d : (k + 2) * d] = Dp[k]
        A[ns + K * d :, K * d :] = C_u
        mat = _SweepMatrix(Dm, Dp, C_s, C_u)
        b = rng.standard_normal((N * d, 3))
        np.testing.assert_allclose(mat.Solve(b), np.linalg.solve(A, b), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(mat.Solve(b[:, 0], transpose=True),
                                   np.linalg.solve(A.T, b[:, 0]), rtol=1e-9, atol=1e-9)
