"""Random LTI test systems with prescribed zeros (for the linear stable-inverse tests)."""

import numpy as np
import scipy.linalg
import scipy.signal


def RandomSisoBlock(rng, order, rel_degree, num_unstable):
    """A stable SISO block ``k prod(s - z) / prod(s - p)`` as ``(A, B, C, zeros)``.

    Zeros: ``order - rel_degree`` of them, ``num_unstable`` in the right half plane, all with
    ``0.3 <= |Re| <= 3`` (real or in conjugate pairs).
    """
    nz = order - rel_degree
    zeros = []
    while len(zeros) < nz:
        sign = 1.0 if sum(z.real > 0 for z in zeros) < num_unstable else -1.0
        re = sign * rng.uniform(0.3, 3.0)
        if nz - len(zeros) >= 2 and rng.uniform() < 0.5:
            im = rng.uniform(0.5, 4.0)
            zeros += [complex(re, im), complex(re, -im)]
        else:
            zeros.append(complex(re, 0.0))
    poles = []
    while len(poles) < order:
        re = -rng.uniform(0.5, 4.0)
        if order - len(poles) >= 2 and rng.uniform() < 0.6:
            im = rng.uniform(0.5, 6.0)
            poles += [complex(re, im), complex(re, -im)]
        else:
            poles.append(complex(re, 0.0))
    num = np.real(np.poly(zeros)) if zeros else np.array([1.0])
    den = np.real(np.poly(poles))
    gain = rng.uniform(0.5, 2.0) * den[-1] / num[-1]
    A, B, C, D = scipy.signal.tf2ss(gain * num, den)
    # balance the companion form (its entries span orders of magnitude)
    _, (scale, perm) = scipy.linalg.matrix_balance(A, permute=False, separate=True)
    A = A * scale[None, :] / scale[:, None]
    return A, B / scale[:, None], C * scale[None, :], np.array(zeros)


def RandomLti(rng, m, rel_degrees, orders, num_unstable):
    """MIMO system from SISO blocks with a random input mixing and a random change of state
    coordinates (the zeros are the union of the blocks' zeros).

    Returns ``(A, B, C, zeros)`` with ``zeros`` the prescribed invariant zeros.
    """
    blocks = [
        RandomSisoBlock(rng, orders[i], rel_degrees[i], num_unstable[i]) for i in range(m)
    ]
    n = sum(orders)
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    C = np.zeros((m, n))
    zeros = []
    off = 0
    for i, (Ai, Bi, Ci, zi) in enumerate(blocks):
        k = Ai.shape[0]
        A[off : off + k, off : off + k] = Ai
        B[off : off + k, i] = Bi[:, 0]
        C[i, off : off + k] = Ci[0]
        zeros.extend(zi)
        off += k
    if m == 2:
        # mix the inputs (a coupling of the blocks' states could make the decoupling matrix
        # singular); the similarity transform below hides the block structure
        mix = np.eye(2) + 0.4 * rng.standard_normal((2, 2))
        while abs(np.linalg.det(mix)) < 0.3:
            mix = np.eye(2) + 0.4 * rng.standard_normal((2, 2))
        B = B @ mix
    # a well-conditioned random change of state coordinates
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    S = Q @ np.diag(rng.uniform(0.5, 2.0, n))
    Sinv = np.linalg.inv(S)
    return S @ A @ Sinv, S @ B, C @ Sinv, np.array(zeros)


def InvariantZeros(A, B, C):
    """Finite generalized eigenvalues of the Rosenbrock pencil (an independent zero computation)."""
    n, m = B.shape
    p = C.shape[0]
    S = np.block([[A, B], [C, np.zeros((p, m))]])
    E = np.block([[np.eye(n), np.zeros((n, m))], [np.zeros((p, n)), np.zeros((p, m))]])
    import scipy.linalg

    w = scipy.linalg.eig(S, E, right=False, homogeneous_eigvals=True)
    alpha, beta = w[0], w[1]
    finite = np.abs(beta) > 1e-9 * np.abs(alpha)
    return alpha[finite] / beta[finite]
