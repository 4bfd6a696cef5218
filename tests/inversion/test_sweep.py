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


def test_sweep_band_equals_plain_loop_construction_bit_for_bit():
    """The band storage filled block by block (strided views) is, entry by entry, the band
    storage ``ab[kl + ku + i - j, j] = A[i, j]`` of the dense matrix [C_s; dD/dz; C_u] filled by
    plain loops (exact equality, the explicit zeros included)."""
    from drake_stableinv.inversion.sweep import _SweepBand

    rng = np.random.default_rng(5)
    for d, ns, K in [(4, 1, 6), (3, 3, 5), (2, 0, 4), (5, 2, 1), (1, 1, 3), (6, 4, 7), (3, 1, 0),
                     (2, 2, 0), (7, 0, 2)]:
        Dm = rng.standard_normal((K, d, d))
        Dp = rng.standard_normal((K, d, d))
        C_s = rng.standard_normal((ns, d))
        C_u = rng.standard_normal((d - ns, d))
        N = K + 1
        A = np.zeros((N * d, N * d))
        for i in range(ns):
            for j in range(d):
                A[i, j] = C_s[i, j]
        for k in range(K):
            for i in range(d):
                for j in range(d):
                    A[ns + k * d + i, k * d + j] = Dm[k, i, j]
                    A[ns + k * d + i, (k + 1) * d + j] = Dp[k, i, j]
        for i in range(d - ns):
            for j in range(d):
                A[ns + K * d + i, K * d + j] = C_u[i, j]
        ab, kl, ku = _SweepBand(Dm, Dp, C_s, C_u)
        assert (kl, ku) == (ns + d - 1, max(2 * d - 1 - ns, d - 1))
        expected = np.zeros((2 * kl + ku + 1, N * d))
        for i in range(N * d):
            for j in range(max(0, i - kl), min(N * d, i + ku + 1)):
                expected[kl + ku + i - j, j] = A[i, j]
        # nothing of A lies outside the band
        assert np.count_nonzero(A) == np.count_nonzero(expected) == (
            ns * d + 2 * K * d * d + (d - ns) * d)
        assert ab.shape == expected.shape and ab.flags.f_contiguous
        assert np.array_equal(ab, expected)
