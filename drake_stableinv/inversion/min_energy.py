"""The equality-constrained least-squares problem of each iteration of Sec. 3.2 (OCD), solved in
``O(N)`` by a banded factorization.

The thesis minimizes ``sum |u_k|^2`` subject to the linearized, discretized dynamics and
``y_k = y_d(t_k)`` (3.41)-(3.42) by the pseudo-inverse ``U* = M_alpha^+ (Y_d - M_beta)`` (3.45) of a
dense ``(n_1 m) x (n_0 m)`` matrix, i.e. ``O(N^3)`` work.  In the coordinates of
:mod:`drake_stableinv.inversion.reference_dynamics` (where ``y == y_d`` holds by construction and the
input is a function ``u_k = U(Y_k, z_k)`` of the internal state) one Gauss-Newton (SQP) iteration
solves the same problem::

    min  1/2 sum_k w_k |J_k dz_k + e_k|^2     s.t.   Dm_k dz_k + Dp_k dz_(k+1) = -D_k,

with ``e_k = nu_k - nu_ref,k`` the current input deviation and ``J_k`` its Jacobian.  It is solved
exactly by the null-space method, with the null space parameterized by the exponential dichotomy
of the zero dynamics: with the boundary rows ``C_s`` (kernel: the unstable subspace at the start,
(A.7)) and ``C_u`` (kernel: the stable subspace at the end, (A.9)) the square banded matrix
``S = [C_s; dD/dz; C_u]`` of the sweep (:mod:`drake_stableinv.inversion.sweep`) is factorized once,
and every solution of the constraints is::

    dz = dz_p + Z zeta,     S dz_p = [0; -D; 0],     S Z = [I; 0; 0] (first n_s columns), [0; 0; I],

i.e. a particular solution plus the ``d`` boundary layers: stable modes excited at ``t_a``, decaying
forward, and unstable modes excited at ``t_b``, decaying backward (a well-conditioned basis).  The
cost then is a ``d``-dimensional weighted least-squares problem in ``zeta``, with a tiny
Levenberg-Marquardt term ``eps |dz|^2`` for boundary layers that barely change the input (nearly
equal zero-dynamics modes, as the flexible joint's two slow pairs).  The multipliers of
the defects (for the merit function) follow from one solve with ``S^T``.  Work: one banded LU
(``O(N d^3)``), one banded solve with ``d + 1`` right-hand sides and one with ``S^T``, linear
in the number of samples.
"""

import numpy as np

from drake_stableinv.inversion.sweep import _SweepMatrix

__all__ = []


def _SolveMinEnergyStep(J, w, e, Dm, Dp, D, C_s, C_u, regularization=1e-12):
    """Gauss-Newton step ``(dz (d, N), lam (d, N-1))`` of the discretized minimum-energy problem
    (module docstring), ``(None, None)`` if singular: ``J (N, m, d)`` the Jacobians of the input
    deviations ``e (m, N)``, ``w (N,)`` the quadrature weights, ``Dm, Dp (N-1, d, d)`` and ``D (d,
    N-1)`` the defects, ``C_s``, ``C_u`` the boundary rows of the dichotomy; ``lam`` are the
    multipliers of the defects and ``regularization`` the relative Levenberg-Marquardt weight."""
    N, m, d = J.shape
    ns, nu = C_s.shape[0], C_u.shape[0]
    S = _SweepMatrix(Dm, Dp, C_s, C_u)
    if S.singular:
        return None, None
    size = N * d
    # the particular solution and the d boundary layers: one banded solve with d + 1 columns
    R = np.zeros((size, d + 1), order="F")
    R[ns : ns + (N - 1) * d, 0] = -D.T.ravel()
    R[np.arange(ns), 1 + np.arange(ns)] = 1.0
    R[size - nu + np.arange(nu), 1 + ns + np.arange(nu)] = 1.0
    X = S.Solve(R).reshape(N, d, d + 1)  # X[k, j, c] = column c at dz_(j, k)
    dz_p = X[:, :, 0].T  # (d, N)
    Zk = X[:, :, 1:]  # (N, d, d): Z_k
    sw = np.sqrt(w)
    # weighted residual r(zeta) = sqrt(w_k) (J_k (dz_p,k + Z_k zeta) + e_k), stacked over k
    JZ = (J @ Zk) * sw[:, None, None]  # (N, m, d)
    Jdz = (J @ dz_p.T[:, :, None])[:, :, 0].T  # (m, N)
    r0 = (Jdz + e) * sw[None, :]  # (m, N)
    # Levenberg-Marquardt term eps |dz|^2 (relative 1e-12): it fixes the step along boundary
    # layers that barely change u (nearly equal zero-dynamics modes) and not the fixed point.
    # Its scale max_k w_k max|J_k^T J_k| is on the diagonal (a PSD matrix): no (N, d, d) stack.
    H_scale = float(np.max(w[:, None] * np.sum(J * J, axis=1))) if J.size else 0.0
    root_eps = np.sqrt(regularization * max(H_scale, 1e-300))
    zeta = _StackedLstsq(JZ, -r0.T, root_eps * Zk, -root_eps * dz_p.T)
    dz = dz_p + (Zk @ zeta).T
    # multipliers: S^T [alpha; lam; beta] = -(grad of the cost at the new point); alpha = beta = 0
    res = ((J @ dz.T[:, :, None])[:, :, 0].T + e) * w[None, :]  # (m, N)
    grad = (np.swapaxes(J, 1, 2) @ res.T[:, :, None])[:, :, 0].T + root_eps**2 * dz
    y = S.Solve(-grad.T.ravel(), transpose=True)
    lam = y[ns : ns + (N - 1) * d].reshape(N - 1, d).T
    return dz, lam


#: Samples per block of the stacked least-squares problem.
_LSQ_BLOCK = 4096


def _StackedLstsq(A1, b1, A2, b2):
    """``argmin |A zeta - b|`` for ``A`` the rows of ``A1 (N, m, d)`` and ``A2 (N, d, d)``,
    ``b`` those of ``b1 (N, m)`` and ``b2 (N, d)``, without forming ``A``.

    Blocked QR (TSQR): each block ``[A_k | b_k]`` is reduced to its ``R`` factor, the stacked
    factors once more, and the ``d x d`` triangle is solved by SVD with numpy's default ``rcond``
    for the full ``A`` (``eps max(rows, d)``): the solution of ``np.linalg.lstsq(A, b)`` up to
    round-off, in O(N d^2) with temporaries of one block (the full ``A`` is tens of MB at
    10^4 - 10^5 samples, mapped afresh by the allocator on every call)."""
    N, m, d = A1.shape
    Rs = []
    for a in range(0, N, _LSQ_BLOCK):
        b = min(N, a + _LSQ_BLOCK)
        blk = np.vstack([
            np.column_stack([A1[a:b].reshape(-1, d), b1[a:b].reshape(-1)]),
            np.column_stack([A2[a:b].reshape(-1, d), b2[a:b].reshape(-1)]),
        ])
        Rs.append(np.linalg.qr(blk, mode="r"))
    R = np.linalg.qr(np.vstack(Rs), mode="r") if len(Rs) > 1 else Rs[0]
    R = np.vstack([R, np.zeros((max(0, d + 1 - R.shape[0]), d + 1))])
    rows = N * (m + d)
    rcond = np.finfo(float).eps * max(rows, d)
    return np.linalg.lstsq(R[:d, :d], R[:d, d], rcond=rcond)[0]
