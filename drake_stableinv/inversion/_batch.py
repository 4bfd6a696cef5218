"""Batched linear algebra on stacks of small matrices, for the reference dynamics.

Samples are on the last axis of ``(a, K)`` and ``(a, b, K)`` arrays and on the first axis of
stacks ``(K, a, b)``; the products sum explicitly over the small dimensions (no BLAS call per
sample), the inverses and solves never produce NaN for singular matrices (the callers monitor the
decoupling matrix and raise).
"""

import numpy as np


def _BatchSigma(S):
    """Smallest singular values and determinant signs of a stack of square matrices
    ``(K, k, k)`` (closed forms for ``k <= 2``)."""
    K, k, _ = S.shape
    if k == 0:
        return np.ones(K), np.ones(K)
    if k == 1:
        a = S[:, 0, 0]
        return np.abs(a), np.sign(a)
    if k == 2:
        det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
        fro = np.sum(S * S, axis=(1, 2))
        disc = np.sqrt(np.maximum(fro * fro - 4.0 * det * det, 0.0))
        big = np.sqrt(0.5 * (fro + disc))
        with np.errstate(divide="ignore", invalid="ignore"):
            small = np.where(big > 0, np.abs(det) / np.where(big > 0, big, 1.0), 0.0)
        return small, np.sign(det)
    sv = np.linalg.svd(S, compute_uv=False)
    sign, _ = np.linalg.slogdet(S)
    return sv[:, -1], sign


def _SafeSolve(S, rhs, bad=None):
    """``S^-1 rhs`` for a stack ``(K, k, k)``; the matrices flagged in ``bad`` (and exactly
    singular ones) are replaced by the identity so that no NaN is produced (the caller monitors the
    decoupling matrix and raises)."""
    if bad is not None and np.any(bad):
        S = S.copy()
        S[bad] = np.eye(S.shape[1])
    if S.shape[1] == 1:  # scalar: no LAPACK call per sample
        s = S[:, 0, 0]
        ok = np.isfinite(s) & (np.abs(s) > 1e-300)
        return rhs / np.where(ok, s, 1.0)[:, None, None]
    try:
        return np.linalg.solve(S, rhs)
    except np.linalg.LinAlgError:
        S = S.copy()
        sing = np.abs(np.linalg.det(S)) <= 1e-300
        S[sing | ~np.all(np.isfinite(S), axis=(1, 2))] = np.eye(S.shape[1])
        return np.linalg.solve(S, rhs)


def _Lin(C, X):
    """``C X`` summed over the small first axis of ``X``: ``C (a, b)`` constant, ``X (b, ...)``
    (samples last), without BLAS; zero columns of ``C`` are skipped."""
    out = None
    shape = (-1,) + (1,) * (X.ndim - 1)
    for j in np.flatnonzero(np.any(C, axis=0)):
        term = C[:, j].reshape(shape) * X[j][None]
        if out is None:
            out = term
        else:
            out += term
    return np.zeros((C.shape[0],) + X.shape[1:]) if out is None else out


def _KFirst(A):
    """The view ``(K, a, b)`` of a stack ``A (a, b, K)``."""
    return A.transpose(2, 0, 1)


def _MatConst(A, C):
    """``A C`` per sample: ``A (a, b, K)``, constant ``C (b, c)``; returns ``(a, c, K)``."""
    out = None
    for j in np.flatnonzero(np.any(C, axis=1)):
        term = A[:, j, None, :] * C[j][None, :, None]
        if out is None:
            out = term
        else:
            out += term
    return np.zeros((A.shape[0], C.shape[1], A.shape[2])) if out is None else out


def _MatMat(A, B):
    """``A B`` per sample: ``A (a, b, K)``, ``B (b, c, K)``; returns ``(a, c, K)``."""
    if A.shape[1] == 0:
        return np.zeros((A.shape[0], B.shape[1], B.shape[2]))
    out = A[:, 0, None, :] * B[None, 0]
    for j in range(1, A.shape[1]):
        out += A[:, j, None, :] * B[None, j]
    return out


def _MatVec(A, x):
    """``A x`` per sample: ``A (a, b, K)``, ``x (b, K)``; returns ``(a, K)``."""
    if A.shape[1] == 0:
        return np.zeros((A.shape[0], x.shape[1]))
    out = A[:, 0] * x[0]
    for j in range(1, A.shape[1]):
        out += A[:, j] * x[j]
    return out


#: Largest ``m n k`` of one BLAS product in the ``*Blas`` functions below: under OpenBLAS's
#: threading threshold (``65536 * 4``), so a product never wakes its threads (on a loaded
#: machine they cost milliseconds where the product costs microseconds).
_GEMM_LIMIT = 1 << 17


def _LinBlas(C, X):
    """:func:`_Lin` by BLAS (``C (a, b)`` times ``X (b, ...)``, in column blocks under
    :data:`_GEMM_LIMIT`): the same product in another order of summation (rounding differs)."""
    a, b = C.shape
    if b == 0 or a == 0:
        return np.zeros((a,) + X.shape[1:])
    step = _GEMM_LIMIT // (a * b) or 1
    if X.ndim == 2 and X.shape[1] <= step:  # the common case: one product, no reshapes
        return C @ X
    rest = X.shape[1:]
    X2 = X.reshape(b, -1)
    n = X2.shape[1]
    if n <= step:
        return (C @ X2).reshape((a,) + rest)
    out = np.empty((a, n))
    for s in range(0, n, step):
        np.matmul(C, X2[:, s : s + step], out=out[:, s : s + step])
    return out.reshape((a,) + rest)


def _MatConstBlas(A, C):
    """:func:`_MatConst` by BLAS (``A (a, b, K)``, ``C (b, c)``; blocks of samples under
    :data:`_GEMM_LIMIT`)."""
    a, b, K = A.shape
    c = C.shape[1]
    if b == 0 or c == 0:
        return np.zeros((a, c, K))
    step = max(1, _GEMM_LIMIT // (b * c))
    if K <= step:
        return np.matmul(C.T, A)
    out = np.empty((a, c, K))
    for s in range(0, K, step):
        np.matmul(C.T, A[:, :, s : s + step], out=out[:, :, s : s + step])
    return out


def _MatMatStack(A, B):
    """:func:`_MatMat` as one stacked product of the ``K`` small matrices (a view ``(a, c, K)``
    of a ``(K, a, c)`` array)."""
    return np.matmul(A.transpose(2, 0, 1), B.transpose(2, 0, 1)).transpose(1, 2, 0)


def _MatVecStack(A, x):
    """:func:`_MatVec` as one stacked product (a view ``(a, K)``)."""
    return np.matmul(A.transpose(2, 0, 1), x.T[:, :, None])[:, :, 0].T


def _BatchSigmaOfInverse(G):
    """Smallest singular values and determinant signs of the inverses of a stack of square
    matrices ``G (K, k, k)`` (``1 / sigma_max(G)``; closed forms for ``k <= 3``)."""
    K, k, _ = G.shape
    if k == 0:
        return np.ones(K), np.ones(K)
    with np.errstate(divide="ignore", invalid="ignore"):
        if k == 1:
            a = G[:, 0, 0]
            return 1.0 / np.abs(a), np.sign(a)
        if k == 2:
            det = G[:, 0, 0] * G[:, 1, 1] - G[:, 0, 1] * G[:, 1, 0]
            fro = np.sum(G * G, axis=(1, 2))
            disc = np.sqrt(np.maximum(fro * fro - 4.0 * det * det, 0.0))
            return 1.0 / np.sqrt(0.5 * (fro + disc)), np.sign(det)
        finite = np.all(np.isfinite(G), axis=(1, 2))
        Gf = np.where(finite[:, None, None], G, 0.0)
        if k == 3:  # closed forms: sigma_max^2 is the largest eigenvalue of G^T G (well
            # conditioned), the determinant by Sarrus' rule
            sv = np.sqrt(_LargestEigenvalue3(np.swapaxes(Gf, 1, 2) @ Gf))
            sign = np.sign(_Det3(Gf))
        else:
            sv = np.linalg.svd(Gf, compute_uv=False)[:, 0]
            sign, _ = np.linalg.slogdet(Gf)
        sigma = np.where(finite, 1.0 / sv, np.nan)
        return sigma, np.where(finite, sign, np.nan)


def _Det3(G):
    """Determinants of a stack ``(K, 3, 3)``."""
    return (G[:, 0, 0] * (G[:, 1, 1] * G[:, 2, 2] - G[:, 1, 2] * G[:, 2, 1])
            - G[:, 0, 1] * (G[:, 1, 0] * G[:, 2, 2] - G[:, 1, 2] * G[:, 2, 0])
            + G[:, 0, 2] * (G[:, 1, 0] * G[:, 2, 1] - G[:, 1, 1] * G[:, 2, 0]))


def _LargestEigenvalue3(S):
    """Largest eigenvalues of a stack of symmetric ``(K, 3, 3)`` matrices (the trigonometric
    solution of the characteristic cubic, O. K. Smith 1961)."""
    q = (S[:, 0, 0] + S[:, 1, 1] + S[:, 2, 2]) / 3.0
    p1 = S[:, 0, 1] ** 2 + S[:, 0, 2] ** 2 + S[:, 1, 2] ** 2
    p2 = (S[:, 0, 0] - q) ** 2 + (S[:, 1, 1] - q) ** 2 + (S[:, 2, 2] - q) ** 2 + 2.0 * p1
    p = np.sqrt(p2 / 6.0)
    safe = np.where(p > 0, p, 1.0)
    B = (S - q[:, None, None] * np.eye(3)[None]) / safe[:, None, None]
    r = np.clip(_Det3(B) / 2.0, -1.0, 1.0)
    return np.where(p > 0, q + 2.0 * p * np.cos(np.arccos(r) / 3.0), q)


def _SafeInverse(S):
    """Inverses of a stack ``S (K, k, k)`` and the mask of the exactly singular (or non-finite)
    ones, which are replaced by the identity so that no NaN is produced (the caller monitors the
    decoupling matrix and raises)."""
    K, k, _ = S.shape
    if k == 0:
        return np.zeros((K, 0, 0)), np.zeros(K, dtype=bool)
    if k == 1:  # one division per sample, as LAPACK's (the same bits), without its call per
        # sample; a zero sends np.linalg.inv down the path below, which flags |s| <= 1e-300
        s = S[:, 0, 0]
        if np.any(s == 0):
            bad = ~np.isfinite(s) | (np.abs(s) <= 1e-300)
            s = np.where(bad, 1.0, s)
        else:
            bad = np.zeros(K, bool)
        with np.errstate(divide="ignore", over="ignore", under="ignore", invalid="ignore"):
            return (1.0 / s)[:, None, None], bad
    try:
        return np.linalg.inv(S), np.zeros(K, dtype=bool)
    except np.linalg.LinAlgError:
        S = S.copy()
        bad = ~np.all(np.isfinite(S), axis=(1, 2))
        S[bad] = np.eye(k)
        bad |= np.abs(np.linalg.det(S)) <= 1e-300
        S[bad] = np.eye(k)
        try:
            return np.linalg.inv(S), bad
        except np.linalg.LinAlgError:  # singular to working precision: element by element
            out = np.empty_like(S)
            for j in range(K):
                try:
                    out[j] = np.linalg.inv(S[j])
                except np.linalg.LinAlgError:
                    out[j] = np.eye(k)
                    bad[j] = True
            return out, bad


def _Singular(sigma, M):
    """Mask of the matrices of a stack whose smallest singular value is negligible."""
    scale = np.abs(M).max(axis=(1, 2)) if M.size else np.zeros(M.shape[0])
    return ~(sigma > 1e-14 * scale)


#: Samples per block of an evaluation: blocks keep the working set of the per-sample arrays in
#: the cache, so that the cost stays linear in the number of samples.
_BLOCK = 4096


def _InBlocks(fn, Y, z, jacobian, u_guess):
    """``fn(Y, z, jacobian, u_guess)`` (a dataclass of arrays) on blocks of at most ``_BLOCK``
    samples, joined."""
    K = z.shape[1]
    if K <= 1.5 * _BLOCK:
        return fn(Y, z, jacobian, u_guess)
    parts = []
    for a in range(0, K, _BLOCK):
        b = min(K, a + _BLOCK)
        parts.append(fn(Y[..., a:b], z[:, a:b], jacobian,
                        None if u_guess is None else u_guess[:, a:b]))
    out = {}
    for name, value in parts[0].__dict__.items():
        if value is None:
            out[name] = None
        else:  # samples last for (., K) arrays and (K,), first for stacks (K, a, b)
            axis = 0 if value.ndim != 2 else 1
            out[name] = np.concatenate([getattr(p, name) for p in parts], axis=axis)
    return type(parts[0])(**out)
