"""Scalar-generic helpers of the robot models: the same code for float, AutoDiffXd and Expression.

AutoDiffXd and symbolic Expression values travel as numpy object arrays; these helpers tell them
apart from float arrays, silence numpy's floating-point checks on them (see docs/CONVENTIONS.md)
and solve linear systems where ``np.linalg.solve`` cannot (object arrays).
"""

import functools

import numpy as np

__all__ = ["IsGeneric", "ObjectMath", "AsVector", "Frozen", "Solve", "Solve2"]


def IsGeneric(*arrays) -> bool:
    """Whether any argument is an object (AutoDiffXd / Expression) array."""
    return any(np.asarray(a).dtype == object for a in arrays)


def ObjectMath(fn):
    """Run ``fn`` under ``np.errstate(all="ignore")`` when an argument is an object array.

    numpy reports the floating-point status after object-dtype loops; pydrake's symbolic
    arithmetic can leave the IEEE "invalid" flag set, which numpy turns into a spurious
    RuntimeWarning.  Object arithmetic does no IEEE math of numpy's own, so the check is
    meaningless there; the float path is unaffected.
    """

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if any(isinstance(x, np.ndarray | list | tuple) and IsGeneric(x)
               for x in (*args, *kwargs.values())):
            with np.errstate(all="ignore"):
                return fn(*args, **kwargs)
        return fn(*args, **kwargs)

    return wrapper


def AsVector(x, n, name):
    """``x`` as an ``(n,)`` array (float unless object), or ValueError naming ``name``."""
    x = np.asarray(x)
    if x.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {x.shape}")
    if x.dtype != object:
        x = x.astype(float, copy=False)
    return x


def Frozen(a):
    """A read-only float copy of ``a``."""
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def Solve(A, b):
    """``A x = b`` (``A`` symmetric positive definite); object arrays by Gaussian elimination
    without pivoting, floats by ``np.linalg.solve``."""
    if A.dtype != object and np.asarray(b).dtype != object:
        return np.linalg.solve(A, b)
    A = np.array(A, dtype=object)
    x = np.array(b, dtype=object)
    n = A.shape[0]
    for k in range(n - 1):
        f = A[k + 1:, k] / A[k, k]
        A[k + 1:, k + 1:] -= np.outer(f, A[k, k + 1:])
        if x.ndim > 1:
            x[k + 1:] -= np.outer(f, x[k])
        else:
            x[k + 1:] -= f * x[k]
    for k in range(n - 1, -1, -1):
        x[k] = (x[k] - A[k, k + 1:] @ x[k + 1:]) / A[k, k]
    return x


def Solve2(A, b):
    """``A x = b`` for a ``(2, 2)`` ``A`` by Cramer's rule (any scalar type)."""
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return np.array([(A[1, 1] * b[0] - A[0, 1] * b[1]) / det,
                     (A[0, 0] * b[1] - A[1, 0] * b[0]) / det])
