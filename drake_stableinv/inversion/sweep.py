"""The linear two-point boundary-value problem of each iteration of Appendix A, and its solve.

Each Newton iteration of the ``"sweep"`` method (:mod:`drake_stableinv.inversion.nonlinear`)
linearizes the collocated reference dynamics (2.29) along the current iterate, which gives the
discrete form of the linear time-varying problem (A.1)

    Dm_k dz_k + Dp_k dz_(k+1) = -D_k,        k = 0 .. N-2,

with the split boundary conditions (A.2) written as the equalities (A.6)-(A.9),

    C_s (z_0 - z_eq,a) = 0,        C_u (z_(N-1) - z_eq,b) = 0,

relative to the equilibria of the zero dynamics at the start and at the end of the move (which
differ when ``y0 != yf``).  ``ker C_s`` is the unstable invariant subspace of the zero dynamics
linearized at the start equilibrium and ``ker C_u`` the stable one at the end equilibrium; both come
from an ordered real Schur decomposition (:func:`SplitBoundaryRows`), so complex and repeated
eigenvalues need no (generalized) eigenvectors.  (A.7) and (A.9) use left eigenvectors ``Y_s A``;
any matrix with the same kernel gives the same condition, and the orthonormal complement of the
Schur basis is the best conditioned one.

The thesis solves the linear problem by the Riccati sweep (A.10)-(A.18).  Here the discretized
problem is solved directly: ordered as ``[C_s rows; D_0; ...; D_(N-2); C_u rows]`` against the
unknowns ``[dz_0, ..., dz_(N-1)]`` the matrix is banded (lower bandwidth ``n_s + d - 1``, upper
``2 d - 1 - n_s``), and its LU factorization with partial pivoting (LAPACK ``gbtrf``) costs
``O(N d^3)``.  This is "an equally stable method": the exponential dichotomy that makes the sweep
work (stable modes fixed at ``t_a``, unstable ones at ``t_b``) is exactly what makes this
almost-block-diagonal system well conditioned, and it cannot suffer the finite escape of the
Riccati solution ``S(t)`` of (A.16).
"""

import numpy as np
import scipy.linalg
from scipy.linalg.lapack import dgbtrf, dgbtrs

__all__ = ["SplitBoundaryRows"]


def SplitBoundaryRows(A_zd: np.ndarray, subspace: str) -> np.ndarray:
    """Rows ``C`` whose kernel is an invariant subspace of ``A_zd`` ((A.6)-(A.9)).

    Parameters
    ----------
    A_zd : (d, d) ndarray
        Linearized zero dynamics at an equilibrium (hyperbolic).
    subspace : {"unstable", "stable"}
        ``"unstable"``: ``ker C = E^u`` (``C = C_s`` of (A.7), the condition at ``t_a``);
        ``"stable"``: ``ker C = E^s`` (``C = C_u`` of (A.9), at ``t_b``).

    Returns
    -------
    (d - dim E, d) ndarray
        Orthonormal rows.
    """
    d = A_zd.shape[0]
    if d == 0:
        return np.zeros((0, 0))
    sort = {"unstable": "rhp", "stable": "lhp"}[subspace]
    _, Q, k = scipy.linalg.schur(A_zd, output="real", sort=sort)
    return Q[:, k:].T.copy()


class _BandedMatrix:
    """A square matrix in LAPACK band storage ``ab[kl + ku + i - j, j] = A[i, j]`` (shape ``(2 kl +
    ku + 1, size)``, Fortran order, overwritten), LU-factorized once (``gbtrf``, partial pivoting;
    ``singular`` on an exactly zero pivot) and solved many times (``gbtrs``)."""

    def __init__(self, ab, kl, ku):
        self.size = ab.shape[1]
        self.kl, self.ku = int(kl), int(ku)
        lu, ipiv, info = dgbtrf(ab, self.kl, self.ku, overwrite_ab=1)
        if info < 0:  # pragma: no cover - argument error
            raise ValueError(f"dgbtrf: illegal argument {-info}")
        self.singular = info > 0
        self._lu, self._ipiv = lu, ipiv

    def Solve(self, rhs: np.ndarray, transpose: bool = False) -> np.ndarray:
        """``A^-1 rhs`` (or ``A^-T rhs``) for ``rhs (size,)`` or ``(size, k)``, in one LAPACK call."""
        x, info = dgbtrs(self._lu, self.kl, self.ku, np.asarray(rhs, dtype=float), self._ipiv,
                         trans=1 if transpose else 0)
        if info != 0:  # pragma: no cover
            raise ValueError(f"dgbtrs failed ({info})")
        return x


def _SweepMatrix(Dm, Dp, C_s, C_u) -> "_BandedMatrix":
    """The factorized banded matrix ``[C_s; dD/dz; C_u]`` (rows ``[C_s; D_0 .. D_(N-2); C_u]``,
    columns ``[z_0 .. z_(N-1)]``) of ``Dm, Dp (N-1, d, d)``, ``C_s (n_s, d)``, ``C_u (n_u, d)``."""
    return _BandedMatrix(*_SweepBand(Dm, Dp, C_s, C_u))


def _SweepBand(Dm, Dp, C_s, C_u):
    """``(ab, kl, ku)``: the matrix of :func:`_SweepMatrix` in LAPACK band storage, unfactorized
    (``ab (2 kl + ku + 1, N d)``, Fortran order)."""
    K, d, _ = Dm.shape
    N = K + 1
    ns, nu = C_s.shape[0], C_u.shape[0]
    if ns + nu != d:
        raise ValueError(f"boundary conditions: {ns} + {nu} rows for d = {d}")
    # LAPACK band storage, filled block by block: ab[kl + ku + i - j, j] = A[i, j], with the
    # rows [C_s; D_0 .. D_(K-1); C_u] and the columns [z_0 .. z_K]
    kl, ku = ns + d - 1, max(2 * d - 1 - ns, d - 1)
    rows = 2 * kl + ku + 1
    # abT[k, j, r] = ab[r, k d + j]: C-ordered (N, d, rows) is the Fortran-ordered (rows, N d)
    abT = np.zeros((N, d, rows))
    # entry (i, j) of a block at rows R0 + i, columns k d + j is at r = off + R0 - k d + i - j,
    # i.e. at the flat position k (d rows) + i + j (rows - 1) + const of abT: each block type
    # is one strided view of abT, filled by one assignment (the same values as a loop over j);
    # the rows of Dm_k and Dp_k are ns + k d + i, the columns of Dp_k (k + 1) d + j
    off, s = kl + ku, abT.itemsize
    if K:  # (a view of no blocks past the buffer's end is refused)
        strides = (s * d * rows, s, s * (rows - 1))
        np.ndarray((K, d, d), float, abT, s * (off + ns), strides)[...] = Dm  # columns k d + j
        np.ndarray((K, d, d), float, abT, s * (d * rows + off + ns - d), strides)[...] = Dp
    np.ndarray((ns, d), float, abT, s * off, (s, s * (rows - 1)))[...] = C_s  # rows 0 .. ns - 1
    np.ndarray((nu, d), float, abT, s * (K * d * rows + off + ns), (s, s * (rows - 1)))[...] = C_u
    return abT.reshape(N * d, rows).T, kl, ku


def _SolveSweepStep(Dm, Dp, D, C_s, r_s, C_u, r_u):
    """Newton step ``(dz (d, N) or None if singular, factorization)`` of the collocated two-point
    problem (A.1), (A.6)-(A.9): ``[C_s; dD/dz; C_u] dz = -[r_s; vec(D^T); r_u]``, with the defects
    ``D (d, N-1)`` and the boundary residuals ``r_s = C_s (z_0 - z_eq,a)``, ``r_u = C_u (z_(N-1) -
    z_eq,b)``."""
    K, d, _ = Dm.shape
    N = K + 1
    mat = _SweepMatrix(Dm, Dp, C_s, C_u)
    rhs = -np.concatenate([r_s, D.T.ravel(), r_u])
    if mat.singular:
        return None, mat
    dz = mat.Solve(rhs)
    return dz.reshape(N, d).T, mat
