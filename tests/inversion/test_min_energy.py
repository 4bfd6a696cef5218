"""The least-squares step of the minimum-energy method (Sec. 3.2).
"""

import numpy as np


def test_stacked_least_squares_equals_lstsq():
    """The blocked QR least squares of the min_energy step against numpy's lstsq on the formed
    matrix (two blocks and a remainder; a badly scaled column as the boundary layers give)."""
    from drake_stableinv.inversion import min_energy

    rng = np.random.default_rng(11)
    N, m, d = 2 * min_energy._LSQ_BLOCK + 123, 2, 5
    A1 = rng.standard_normal((N, m, d))
    A1[:, :, 4] *= 1e-7
    A2 = 1e-6 * rng.standard_normal((N, d, d))
    b1, b2 = rng.standard_normal((N, m)), rng.standard_normal((N, d))
    A = np.vstack([A1.reshape(N * m, d), A2.reshape(N * d, d)])
    b = np.concatenate([b1.reshape(-1), b2.reshape(-1)])
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    got = min_energy._StackedLstsq(A1, b1, A2, b2)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=0)
