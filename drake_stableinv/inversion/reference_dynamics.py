"""Reference (internal) dynamics along a reference output, for the nonlinear inverses.

Along ``y == y_d`` a control-affine system ``xdot = f(x) + g(x) u``, ``y = h(x)`` with vector
relative degree ``r`` has the state ``x = X(Y_d, z)``, where ``Y_d`` stacks the reference and its
derivatives and ``z`` (``d = n - sum(r)`` components) is the internal state, and the input is fixed
by ``y^(r) = y_d^(r)`` (2.24).  ``z`` obeys the *reference dynamics* (2.25), (2.27)

    zdot = Phi(Y_d(t), z),        u = U(Y_d(t), z),

which becomes the zero dynamics (2.28) where ``y_d`` is at rest.  The stable inverse is the solution
of (2.29) with the boundary conditions (2.30); :mod:`drake_stableinv.inversion.nonlinear` solves it.
This module provides ``Phi``, ``U`` and their Jacobians, batched over samples, through one small
protocol, :class:`ReferenceDynamics`, with two generic constructions:

- :class:`MechanicalReferenceDynamics`, for a model ``M(q) qdd + c(q, v) = B u``, ``y = C q`` with
  constant ``B`` and ``C`` (the :class:`~drake_stableinv.inversion.mechanical.MechanicalModel`
  protocol).  With ``N`` an orthonormal basis of ``ker C``, ``C^+`` the pseudo-inverse of ``C`` and
  ``B_perp`` an orthonormal basis of ``ker B^T``, ``q = C^+ y + N eta``, ``z = [eta, etadot]`` and

      eta_dd = -(B_perp^T M N)^-1 B_perp^T (M C^+ y_dd + c(q, v)),
      u      = B^+ (M (C^+ y_dd + N eta_dd) + c(q, v)),

  i.e. the rows of ``M qdd + c = B u`` that ``B`` does not reach give the internal dynamics and the
  others the inverse torque.  ``B_perp^T M N`` is singular exactly when the decoupling matrix
  ``C M^-1 B`` (2.13) is, whose smallest singular value monitors the relative degree.
- :class:`SystemReferenceDynamics`, for any Drake system that converts to AutoDiffXd, whose outputs
  and their first ``r_i - 1`` derivatives are *linear* in the state (``xi = Xi x``: every
  mechanical system with ``y = C q``, a cart-pole with ``y = x + L theta``, every LTI system).  With
  ``Xi``, ``P = Xi^+`` and ``N = ker Xi`` of the linear normal form at the start equilibrium
  ``x0``, ``x = x0 + P (xi_d - xi0) + N z`` and, with ``R`` the rows ``C_i A^(r_i - 1)`` of ``Xi``,

      u = (R g(x))^-1 (y_d^(r) - R f(x)),        zdot = N^T (f(x) + g(x) u).

  Only ``f``, ``g`` and the Jacobian ``df/dx`` are needed (no Lie derivatives of higher order).
  Whether ``xi`` really is linear is checked at every evaluation (``consistency``).

Evaluation at many samples (``fast_path``)
-------------------------------------------
Per-sample evaluation through a Drake context costs ~50-100 us in Python (AutoDiff for the
Jacobians), per-sample AutoDiff of a large model's ``M(q)`` milliseconds.  In this order
(``fast_path="auto"``):

1. ``"hooks"``: vectorized float methods of the model, with central differences for the Jacobians
   (all samples at once):

   ``CalcTimeDerivativesBatch(x, u) -> xdot``
       ``x`` ``(n, K)``, ``u`` ``(m, K)`` float arrays, ``xdot`` ``(n, K)``: the same function as
       ``DoCalcTimeDerivatives`` for the inversion input ``u`` (other input ports at the values of
       the context passed to :func:`drake_stableinv.ComputeStableInverse`).  Used by
       :class:`SystemReferenceDynamics`.
   ``CalcOutputBatch(x) -> y``
       ``x`` ``(n, K)``, ``y`` ``(m, K)``: the inversion output.  Optional; used for the final
       output check (else a subsample is checked through the output port).
   ``MassMatrixBatch(q) -> M`` and ``BiasTermBatch(q, v) -> c``
       ``q``, ``v`` ``(n_q, K)``; ``M`` ``(n_q, n_q, K)``, ``c`` ``(n_q, K)``.  Used by
       :class:`MechanicalReferenceDynamics`.

2. ``"symbolic"``: the model's own equations (``MassMatrix``/``BiasTerm``, or the system's
   ``DoCalcTimeDerivatives`` through ``ToSymbolic()``) evaluated once with symbolic arguments,
   differentiated symbolically, and compiled by :func:`CompileExpressions` into one vectorized
   numpy function with shared subexpressions.  Every plant of this project converts to
   ``Expression``, so the robots need no hooks; a model that does not (or uses if-then-else) falls
   back to the next path.  The compiled functions are cached per model object.  For
   :class:`SystemReferenceDynamics` of a system that provides the MechanicalModel methods, only
   ``M(q)`` and ``c(q, v)`` are compiled and ``xdot = [v; M^-1 (B u - c)]`` and its Jacobians
   come from one batched numeric solve with ``M`` per sample (the symbolic ``xdot`` of such a
   model holds the symbolic inverse of ``M``: for the 12-state two-link arm millions of nodes,
   which Drake cannot differentiate in reasonable time).  The generated code stores each output
   as soon as it is computed and deletes every temporary after its last use, which keeps the
   working set small.
3. ``"none"``: per sample, AutoDiffXd through ``MassMatrix``/``BiasTerm`` or through one
   AutoDiffXd context of ``system.ToAutoDiffXd()``.

A fast path is checked against the per-sample evaluation at two states when the reference
dynamics is built; a mismatch of a hook is a ``ValueError``.

All arrays follow one layout: samples on the last axis (``(n, K)``), stacks of matrices on the first
(``(K, a, b)``).  ``Y`` is the reference-derivative stack ``(p + 1, m, K)``, ``Y[k, i] =
y_i^(k)``, ``p = max(r)``; Jacobians with respect to ``Y`` use the flat index ``k m + i``.
"""

import math
import re
import weakref
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.symbolic import Expression, ExpressionKind, Jacobian, MakeVectorVariable

from drake_stableinv.exceptions import RelativeDegreeError
from drake_stableinv.inversion.mechanical import IsMechanicalModel

__all__ = [
    "ReferenceDynamics",
    "ReferenceEvaluation",
    "MechanicalReferenceDynamics",
    "SystemReferenceDynamics",
    "MakeReferenceDynamics",
    "DrakeEvaluator",
    "CompileExpressions",
    "FAST_PATHS",
]

#: Values of the ``fast_path`` option: ``"auto"`` (batch hooks, else the symbolic fast path,
#: else per-sample AutoDiff), ``"hooks"``, ``"symbolic"``, ``"none"`` (per-sample AutoDiff).
FAST_PATHS = ("auto", "hooks", "symbolic", "none")

_FD_STEP = 6e-6  # central differences: truncation ~ step^2, round-off ~ eps / step


@dataclass
class ReferenceEvaluation:
    """``Phi``, ``U`` (and optionally their Jacobians) at ``K`` points ``(Y, z)``.

    Attributes
    ----------
    zdot : (d, K) ndarray
        ``Phi(Y, z)``.
    u : (m, K) ndarray
        ``U(Y, z)``, the full input (not a deviation).
    x : (n, K) ndarray
        The state ``X(Y, z)``.
    sigma : (K,) ndarray
        Smallest singular value of the decoupling matrix ``beta`` (2.13) at each point.
    det_sign : (K,) ndarray
        Sign of its determinant (a change of sign along a trajectory is a loss of relative degree).
    zdot_z, u_z : (K, d, d), (K, m, d) ndarray or None
        Jacobians with respect to ``z``.
    zdot_Y, u_Y : (K, d, (p+1) m), (K, m, (p+1) m) ndarray or None
        Jacobians with respect to the flattened ``Y`` (index ``k m + i``).
    consistency : (K,) ndarray
        Residual of the assumptions of the construction at each point (0 when exact), e.g. for
        :class:`SystemReferenceDynamics` ``|Xi_k (f + g u) - xi_d^(k+1)|`` of the non-top rows.
    """

    zdot: np.ndarray
    u: np.ndarray
    x: np.ndarray
    sigma: np.ndarray
    det_sign: np.ndarray
    zdot_z: np.ndarray | None = None
    u_z: np.ndarray | None = None
    zdot_Y: np.ndarray | None = None
    u_Y: np.ndarray | None = None
    consistency: np.ndarray | None = None

    def Take(self, idx) -> "ReferenceEvaluation":
        """The evaluation at the points ``idx`` (an index array).

        Parameters
        ----------
        idx : int ndarray or slice
            Indices of the points to keep, along the sample axis (the last axis of ``zdot``,
            ``u``, ``x``, the first of ``sigma``, ``det_sign``, ``consistency`` and of the
            Jacobian stacks); a slice gives views of this evaluation's arrays.

        Returns
        -------
        ReferenceEvaluation
            The ``len(idx)`` points in the order of ``idx``; fields that are None stay None.
        """

        def cols(a):
            return None if a is None else a[..., idx]

        def mats(a):
            return None if a is None else a[idx]

        return ReferenceEvaluation(
            zdot=cols(self.zdot),
            u=cols(self.u),
            x=cols(self.x),
            sigma=self.sigma[idx],
            det_sign=self.det_sign[idx],
            zdot_z=mats(self.zdot_z),
            u_z=mats(self.u_z),
            zdot_Y=mats(self.zdot_Y),
            u_Y=mats(self.u_Y),
            consistency=None if self.consistency is None else self.consistency[idx],
        )

    def Replace(self, idx, other: "ReferenceEvaluation") -> "ReferenceEvaluation":
        """A copy with the points ``idx`` replaced by ``other`` (same fields present).

        Parameters
        ----------
        idx : int ndarray
            Indices of the points to replace, along the sample axis.
        other : ReferenceEvaluation
            The evaluation at ``len(idx)`` points, in the order of ``idx``; it must have every
            Jacobian (and ``consistency``) that this evaluation has.

        Returns
        -------
        ReferenceEvaluation
            A new evaluation (every array copied; this one is unchanged).
        """
        out = ReferenceEvaluation(**{k: None if v is None else v.copy()
                                     for k, v in self.__dict__.items()})
        for name in ("zdot", "u", "x"):
            getattr(out, name)[..., idx] = getattr(other, name)
        for name in ("sigma", "det_sign"):
            getattr(out, name)[idx] = getattr(other, name)
        for name in ("zdot_z", "u_z", "zdot_Y", "u_Y"):
            if getattr(out, name) is not None:
                getattr(out, name)[idx] = getattr(other, name)
        if out.consistency is not None:
            out.consistency[idx] = other.consistency
        return out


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


def _BatchSigmaOfInverse(G):
    """Smallest singular values and determinant signs of the inverses of a stack of square
    matrices ``G (K, k, k)`` (``1 / sigma_max(G)``; closed forms for ``k <= 2``)."""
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
        sv = np.linalg.svd(Gf, compute_uv=False)[:, 0]
        sign, _ = np.linalg.slogdet(Gf)
        sigma = np.where(finite, 1.0 / sv, np.nan)
        return sigma, np.where(finite, sign, np.nan)


def _SafeInverse(S):
    """Inverses of a stack ``S (K, k, k)`` and the mask of the exactly singular (or non-finite)
    ones, which are replaced by the identity so that no NaN is produced (the caller monitors the
    decoupling matrix and raises)."""
    K, k, _ = S.shape
    if k == 0:
        return np.zeros((K, 0, 0)), np.zeros(K, dtype=bool)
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
    """``fn(Y, z, jacobian, u_guess)`` on blocks of at most :data:`_BLOCK` samples, joined."""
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
    return ReferenceEvaluation(**out)


class ReferenceDynamics:
    """Protocol of a reference dynamics ``zdot = Phi(Y, z)``, ``u = U(Y, z)``, ``x = X(Y, z)``.

    A model can implement it by hand (pass it as the ``reference_dynamics`` option of
    :func:`drake_stableinv.ComputeStableInverse`); :class:`MechanicalReferenceDynamics` and
    :class:`SystemReferenceDynamics` are the generic constructions.  ``X`` must be affine in
    ``(Y, z)`` with a constant ``z`` part: ``x = X(Y, 0) + X_z z``.

    Parameters
    ----------
    num_states : int
        ``d``, the size of ``z`` (``n - sum(r)``).
    num_inputs : int
        ``m``, the number of inputs (and of outputs).
    state_size : int
        ``n``, the size of ``x``.
    relative_degree : sequence of int
        Vector relative degree ``r``, ``m`` entries.

    Attributes
    ----------
    num_states : int
        ``d``, the size of ``z``.
    num_inputs : int
        ``m``.
    state_size : int
        ``n``, the size of ``x``.
    relative_degree : tuple of int
        Vector relative degree ``r`` (``Y`` holds the orders ``0..max(r)``).
    name : str
        Short name recorded in the result (``"mechanical"``, ``"system"``).
    fast_path : str
        How many samples are evaluated: ``"hooks"``, ``"symbolic"`` or ``"none"`` (per sample).
    jacobian_uses_u_guess : bool
        Whether the Jacobians of :meth:`Evaluate` depend on ``u_guess`` (default True: the
        caller then evaluates them again at the converged input).
    """

    name = "custom"
    fast_path = "none"
    #: Whether the Jacobians of :meth:`Evaluate` depend on ``u_guess`` (then the caller
    #: re-evaluates them at the converged input).
    jacobian_uses_u_guess = True

    def __init__(self, num_states, num_inputs, state_size, relative_degree):
        self.num_states = int(num_states)
        self.num_inputs = int(num_inputs)
        self.state_size = int(state_size)
        self.relative_degree = tuple(int(k) for k in relative_degree)

    @property
    def max_order(self) -> int:
        """``p = max(r)``."""
        return max(self.relative_degree)

    def State(self, Y, z) -> np.ndarray:
        """``x = X(Y, z)``, ``(n, K)``.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack, ``Y[k, i] = y_i^(k)`` [unit of ``y_i`` / s^k].
        z : (d, K) ndarray
            Internal states.

        Returns
        -------
        (n, K) ndarray
        """
        raise NotImplementedError

    def StateRate(self, Ydot, zdot) -> np.ndarray:
        """``xdot = dX/dY Ydot + X_z zdot`` for the derivative stack ``Ydot`` (orders ``1..p+1``
        in slots ``0..p``) and ``zdot``; ``(n, K)``.

        Parameters
        ----------
        Ydot : (p+1, m, K) ndarray
            Time derivative of the stack ``Y``: ``Ydot[k, i] = y_i^(k+1)``.
        zdot : (d, K) ndarray
            Time derivative of ``z``.

        Returns
        -------
        (n, K) ndarray
            ``xdot`` along ``x = X(Y, z)``.
        """
        raise NotImplementedError

    def Coordinates(self, x) -> np.ndarray:
        """``z`` of states ``x (n, K)`` (exact on states of the form ``X(Y, z)``).

        Parameters
        ----------
        x : (n, K) ndarray
            States.

        Returns
        -------
        (d, K) ndarray
        """
        raise NotImplementedError

    def StateJacobian(self) -> np.ndarray:
        """``X_z = dX/dz``, ``(n, d)`` (constant)."""
        raise NotImplementedError

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None) -> ReferenceEvaluation:
        """``Phi``, ``U`` (with Jacobians if ``jacobian``) at ``Y (p+1, m, K)``, ``z (d, K)``.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack at the ``K`` points, ``Y[k, i] = y_i^(k)``.
        z : (d, K) ndarray
            Internal states at the ``K`` points.
        jacobian : bool
            Also compute ``zdot_z``, ``u_z``, ``zdot_Y`` and ``u_Y``.
        u_guess : (m, K) ndarray or None
            An estimate of ``U(Y, z)`` (e.g. from the previous iterate) that a construction may
            use to save evaluations of the Jacobians (only the Jacobians, never the values, may
            depend on it; see :attr:`jacobian_uses_u_guess`).

        Returns
        -------
        ReferenceEvaluation
        """
        raise NotImplementedError


# --------------------------------------------------------------------------------------------
# Symbolic fast path: Expression -> vectorized numpy
# --------------------------------------------------------------------------------------------

_UNARY = {
    ExpressionKind.Sin: "np.sin", ExpressionKind.Cos: "np.cos", ExpressionKind.Tan: "np.tan",
    ExpressionKind.Asin: "np.arcsin", ExpressionKind.Acos: "np.arccos",
    ExpressionKind.Atan: "np.arctan", ExpressionKind.Exp: "np.exp", ExpressionKind.Log: "np.log",
    ExpressionKind.Sqrt: "np.sqrt", ExpressionKind.Abs: "np.abs", ExpressionKind.Sinh: "np.sinh",
    ExpressionKind.Cosh: "np.cosh", ExpressionKind.Tanh: "np.tanh",
    ExpressionKind.Ceil: "np.ceil", ExpressionKind.Floor: "np.floor",
}
_BINARY = {
    ExpressionKind.Atan2: "np.arctan2", ExpressionKind.Min: "np.minimum",
    ExpressionKind.Max: "np.maximum",
}
_MAX_LINES = 200_000


def CompileExpressions(expressions, variables):
    """Compile symbolic expressions into one vectorized numpy function.

    Common subexpressions are computed once (structurally: two nodes with the same operation on
    the same operands share one temporary).

    Parameters
    ----------
    expressions : sequence of pydrake.symbolic.Expression or float
    variables : sequence of pydrake.symbolic.Variable
        The arguments, in order.

    Returns
    -------
    callable
        ``f(X)`` with ``X (len(variables), K)`` float, returning ``(len(expressions), K)``.

    Raises
    ------
    ValueError
        An operation without a numpy equivalent (if-then-else, uninterpreted functions), a free
        variable not in ``variables``, or an expression too large to compile.
    """
    index = {v.get_id(): i for i, v in enumerate(variables)}
    lines = []
    memo = {}
    stack_limit = 200

    def emit(e, depth):
        if not isinstance(e, Expression):
            return repr(float(e))
        kind = e.get_kind()
        if kind == ExpressionKind.Constant:
            return repr(float(e.Evaluate()))
        if kind == ExpressionKind.Var:
            var = e.Unapply()[1][0]
            if var.get_id() not in index:
                raise ValueError(f"free variable {var} in a symbolic expression")
            return f"X[{index[var.get_id()]}]"
        if depth > stack_limit:
            raise ValueError("symbolic expression too deep to compile")
        _, args = e.Unapply()
        if kind == ExpressionKind.Add:
            terms = [emit(a, depth + 1) for a in args]
            terms = [t for t in terms if t != "0.0"] or ["0.0"]  # Drake's constant term
            if len(terms) == 1:
                return terms[0]
            code = "(" + " + ".join(terms) + ")"
        elif kind == ExpressionKind.Mul:
            factors = [emit(a, depth + 1) for a in args]
            sign = ""
            if len(factors) > 1 and factors[0] in ("1.0", "-1.0"):
                sign = "-" if factors[0] == "-1.0" else ""
                factors = factors[1:]
            if len(factors) == 1 and not sign:
                return factors[0]
            code = sign + "(" + " * ".join(factors) + ")"
        elif kind == ExpressionKind.Div:
            code = f"({emit(args[0], depth + 1)} / {emit(args[1], depth + 1)})"
        elif kind == ExpressionKind.Pow:
            base = emit(args[0], depth + 1)
            ex = args[1]
            if not isinstance(ex, Expression) or ex.get_kind() == ExpressionKind.Constant:
                p = float(ex if not isinstance(ex, Expression) else ex.Evaluate())
                code = f"({base} * {base})" if p == 2.0 else f"({base} ** {p!r})"
            else:
                code = f"np.power({base}, {emit(ex, depth + 1)})"
        elif kind in _UNARY:
            code = f"{_UNARY[kind]}({emit(args[0], depth + 1)})"
        elif kind in _BINARY:
            code = f"{_BINARY[kind]}({emit(args[0], depth + 1)}, {emit(args[1], depth + 1)})"
        else:
            raise ValueError(f"no vectorized form for the symbolic operation {kind}")
        if code in memo:
            return memo[code]
        if len(lines) > _MAX_LINES:
            raise ValueError("symbolic expressions too large to compile")
        name = f"t{len(lines)}"
        lines.append((name, code))
        memo[code] = name
        return name

    outs = [emit(e, 0) for e in expressions]
    # Each output is stored as soon as it is computed and every temporary is deleted after its
    # last use: the working set stays small (the arrays are reused by numpy's allocator) instead
    # of keeping every intermediate array of length K alive until the end.
    token = re.compile(r"\bt\d+\b")
    last = {}
    for j, (_, code) in enumerate(lines):
        for ref in token.findall(code):
            last[ref] = j
    stores = {}
    late = []
    for i, o in enumerate(outs):
        if o.startswith("t") and o[1:].isdigit():
            stores.setdefault(o, []).append(i)
        else:
            late.append((i, o))
    body = ["    K = X.shape[1]", f"    out = np.empty(({len(outs)}, K))"]
    for j, (name, code) in enumerate(lines):
        body.append(f"    {name} = {code}")
        body.extend(f"    out[{i}] = {name}" for i in stores.get(name, ()))
        dead = [ref for ref in sorted(set(token.findall(code))) if last[ref] == j]
        if name not in last:
            dead.append(name)
        if dead:
            body.append("    del " + ", ".join(dead))
    body.extend(f"    out[{i}] = {o}" for i, o in late)
    src = "def _f(X):\n" + "\n".join(body) + "\n    return out\n"
    # The same program on Python floats for one sample (equilibria, start points): a numpy
    # operation on a length-1 array costs ~1 us, a float operation ~30 ns.
    scalar = ["    X = X[:, 0].tolist()", f"    out = [0.0] * {len(outs)}"] + body[2:]
    src_1 = "def _f1(X):\n" + "\n".join(_ToScalar(line) for line in scalar) + "\n    return out\n"
    namespace = {"np": np, "math": math, "_fmin": _FMin, "_fmax": _FMax}
    exec(compile(src, "<drake_stableinv symbolic>", "exec"), namespace)  # noqa: S102
    exec(compile(src_1, "<drake_stableinv symbolic, one sample>", "exec"), namespace)  # noqa: S102
    vectorized, one = namespace["_f"], namespace["_f1"]

    def f(X):
        if X.shape[1] == 1:
            # math raises where numpy returns inf / nan (log(0), 1/0, sqrt(-1), overflow), and
            # a negative float to a fractional power is complex: numpy's semantics then
            try:
                return np.array(one(X), dtype=float)[:, None]
            except (ArithmeticError, ValueError, TypeError):
                pass
        return vectorized(X)

    return f


_SCALAR_NAMES = {
    "np.sin": "math.sin", "np.cos": "math.cos", "np.tan": "math.tan", "np.arcsin": "math.asin",
    "np.arccos": "math.acos", "np.arctan": "math.atan", "np.exp": "math.exp", "np.log": "math.log",
    "np.sqrt": "math.sqrt", "np.abs": "abs", "np.sinh": "math.sinh", "np.cosh": "math.cosh",
    "np.tanh": "math.tanh", "np.ceil": "math.ceil", "np.floor": "math.floor",
    "np.arctan2": "math.atan2", "np.minimum": "_fmin", "np.maximum": "_fmax",
    "np.power": "math.pow",
}
_SCALAR_RE = re.compile(r"\bnp\.[a-z0-9]+\b")


def _ToScalar(line):
    return _SCALAR_RE.sub(lambda mt: _SCALAR_NAMES[mt.group(0)], line)


def _FMin(a, b):
    # np.minimum propagates NaN from either argument; Python's min does not
    return a if (a <= b or a != a) else b


def _FMax(a, b):
    return a if (a >= b or a != a) else b


def _AsExpressions(values):
    """A flat object array of ``Expression`` (floats and variables converted)."""
    out = []
    for e in np.asarray(values, dtype=object).ravel():
        out.append(e if isinstance(e, Expression) else Expression(e))
    return np.array(out, dtype=object)


def _ContextKey(system, context):
    """What the compiled dynamics of ``system`` depends on besides ``(x, u)``: the values of the
    fixed input ports and the numeric parameters of ``context`` (as bytes)."""
    parts = []
    for i in range(system.num_input_ports()):
        port = system.get_input_port(i)
        if port.HasValue(context):
            try:
                parts.append(np.asarray(port.Eval(context), dtype=float).tobytes())
            except (TypeError, ValueError, RuntimeError):
                parts.append(repr(port.Eval(context)).encode())
    for i in range(context.num_numeric_parameter_groups()):
        parts.append(context.get_numeric_parameter(i).CopyToVector().tobytes())
    return b"|".join(parts)


_COMPILED = weakref.WeakKeyDictionary()


def _Cached(obj, key, build):
    """``build()`` cached per ``obj`` (weakly) and ``key``."""
    try:
        store = _COMPILED.setdefault(obj, {})
    except TypeError:  # not weak-referenceable
        return build()
    if key not in store:
        store[key] = build()
    return store[key]


# --------------------------------------------------------------------------------------------
# Mechanical systems M(q) qdd + c(q, v) = B u, y = C q
# --------------------------------------------------------------------------------------------


class MechanicalReferenceDynamics(ReferenceDynamics):
    """Reference dynamics of a :class:`~drake_stableinv.inversion.mechanical.MechanicalModel`.

    Parameters
    ----------
    model : MechanicalModel
        Provides ``num_positions()``, ``MassMatrix(q)``, ``BiasTerm(q, v)`` (float and AutoDiffXd),
        ``InputMatrix()`` (constant ``(n_q, m)``) and ``OutputMatrix()`` (constant ``(m, n_q)``);
        optionally the batch hooks ``MassMatrixBatch`` / ``BiasTermBatch`` (module docstring).
    fast_path : {"auto", "hooks", "symbolic", "none"}
        How ``M``, ``c`` and their derivatives are evaluated at many samples (module docstring).

    Raises
    ------
    ValueError
        Inconsistent sizes, ``B`` or ``C`` rank deficient, a batch hook that disagrees with the
        per-sample method, or a requested fast path that is not available.
    """

    name = "mechanical"
    jacobian_uses_u_guess = False

    def __init__(self, model, fast_path="auto"):
        if not IsMechanicalModel(model):
            raise ValueError(
                "the model does not provide the MechanicalModel methods (num_positions, "
                "MassMatrix, BiasTerm, InputMatrix, OutputMatrix)"
            )
        nq = int(model.num_positions())
        B = np.asarray(model.InputMatrix(), dtype=float)
        C = np.asarray(model.OutputMatrix(), dtype=float)
        if B.ndim != 2 or B.shape[0] != nq:
            raise ValueError(f"InputMatrix() must be ({nq}, m), got {B.shape}")
        m = B.shape[1]
        if C.shape != (m, nq):
            raise ValueError(
                f"OutputMatrix() must be ({m}, {nq}) (as many outputs as inputs), got {C.shape}"
            )
        if np.linalg.matrix_rank(B) < m or np.linalg.matrix_rank(C) < m:
            raise ValueError("InputMatrix() and OutputMatrix() must have full rank m")
        super().__init__(2 * (nq - m), m, 2 * nq, (2,) * m)
        self.model = model
        self._nq, self._ne = nq, nq - m
        self._B, self._C = B, C
        self._Cp = np.linalg.pinv(C)
        self._N = scipy.linalg.null_space(C) if nq > m else np.zeros((nq, 0))
        self._Bperp = scipy.linalg.null_space(B.T) if nq > m else np.zeros((nq, 0))
        self._Bplus = np.linalg.pinv(B)
        Z = np.zeros_like(self._N)
        self._Xz = np.block([[self._N, Z], [Z, self._N]])
        self._E = np.hstack([self._N, self._Cp])  # (nq, nq): q = E [eta; y]
        self._EE = scipy.linalg.block_diag(self._E, self._E)
        self.fast_path = "none"
        self._SetupFastPath(fast_path)

    # --- model evaluations -------------------------------------------------------------------
    def _SetupFastPath(self, fast_path):
        model, nq = self.model, self._nq
        has_hooks = callable(getattr(model, "MassMatrixBatch", None)) and callable(
            getattr(model, "BiasTermBatch", None))
        if fast_path == "hooks" and not has_hooks:
            raise ValueError("fast_path='hooks': the model has no MassMatrixBatch/BiasTermBatch")
        if fast_path in ("auto", "hooks") and has_hooks:
            self.fast_path = "hooks"
            self._CheckFastPath("MassMatrixBatch/BiasTermBatch")
            return
        if fast_path in ("auto", "symbolic"):
            try:
                self._values, self._derivs = _Cached(model, ("mechanical", nq), self._Compile)
                self.fast_path = "symbolic"
                self._CheckFastPath("the compiled symbolic MassMatrix/BiasTerm")
                return
            except (ValueError, RuntimeError, TypeError, RecursionError) as err:
                self.fast_path = "none"
                if fast_path == "symbolic":
                    raise ValueError(f"fast_path='symbolic' is not available: {err}") from err

    def _Compile(self):
        """Vectorized ``(M, c)`` and ``(M, c, dM/dq, dc/dq, dc/dv)`` from the symbolic model."""
        nq = self._nq
        q = MakeVectorVariable(nq, "q")
        v = MakeVectorVariable(nq, "v")
        # numpy ufuncs on Expression objects set spurious floating-point flags: ignore them
        with np.errstate(all="ignore"):
            M = _AsExpressions(self.model.MassMatrix(q))
            c = _AsExpressions(self.model.BiasTerm(q, v))
        if M.size != nq * nq or c.size != nq:
            raise ValueError("MassMatrix/BiasTerm returned the wrong size for symbolic arguments")
        qv = list(q) + list(v)
        values = CompileExpressions(list(M) + list(c), qv)
        dM = Jacobian(M, q)
        dc = Jacobian(c, np.concatenate([q, v]))
        derivs = CompileExpressions(list(M) + list(c) + list(dM.ravel()) + list(dc.ravel()), qv)
        return values, derivs

    def _CheckFastPath(self, what):
        rng = np.random.default_rng(0)
        q = 0.1 * rng.standard_normal((self._nq, 2))
        v = 0.1 * rng.standard_normal((self._nq, 2))
        Mb, cb = self._MassBias(q, v)
        if Mb.shape != (2, self._nq, self._nq) or cb.shape != (self._nq, 2):
            raise ValueError(
                f"{what}: MassMatrixBatch must return (n_q, n_q, K) and BiasTermBatch (n_q, K)")
        for k in range(2):
            M = np.asarray(self.model.MassMatrix(q[:, k]), dtype=float)
            c = np.asarray(self.model.BiasTerm(q[:, k], v[:, k]), dtype=float)
            scale = 1.0 + np.abs(M).max() + np.abs(c).max()
            err = max(np.abs(M - Mb[k]).max(), np.abs(c - cb[:, k]).max())
            if err > 1e-9 * scale:
                raise ValueError(f"{what} disagree with MassMatrix/BiasTerm by {err:.3g}")

    def _Terms(self, q, v, derivs):
        """``M (nq, nq, K)``, ``c (nq, K)`` and, if ``derivs``, ``dM (nq, nq, nq, K)`` (``dM[a,
        b, j] = dM_ab / dq_j``), ``c_q``, ``c_v`` ``(nq, nq, K)``: float, samples last."""
        nq = self._nq
        K = q.shape[1]
        n2 = nq * nq
        if self.fast_path == "symbolic":
            out = (self._derivs if derivs else self._values)(np.concatenate([q, v]))
            M = out[:n2].reshape(nq, nq, K)
            c = out[n2 : n2 + nq]
            if not derivs:
                return M, c
            dM = out[n2 + nq : n2 + nq + n2 * nq].reshape(nq, nq, nq, K)
            dc = out[n2 + nq + n2 * nq :].reshape(nq, 2 * nq, K)
            return M, c, dM, dc[:, :nq], dc[:, nq:]
        if self.fast_path == "hooks":
            M = np.asarray(self.model.MassMatrixBatch(q), dtype=float)
            c = np.asarray(self.model.BiasTermBatch(q, v), dtype=float)
            if not derivs:
                return M, c
            dM = np.empty((nq, nq, nq, K))
            cq = np.empty((nq, nq, K))
            cv = np.empty((nq, nq, K))
            hq = _FD_STEP * (1.0 + np.abs(q))
            hv = _FD_STEP * (1.0 + np.abs(v))
            for j in range(nq):
                dq = np.zeros_like(q)
                dq[j] = hq[j]
                Mp, cp = self._Terms(q + dq, v, False)
                Mm, cm = self._Terms(q - dq, v, False)
                dM[:, :, j] = (Mp - Mm) / (2.0 * hq[j])
                cq[:, j] = (cp - cm) / (2.0 * hq[j])
                dv = np.zeros_like(v)
                dv[j] = hv[j]
                cvp = np.asarray(self.model.BiasTermBatch(q, v + dv), dtype=float)
                cvm = np.asarray(self.model.BiasTermBatch(q, v - dv), dtype=float)
                cv[:, j] = (cvp - cvm) / (2.0 * hv[j])
            return M, c, dM, cq, cv
        M = np.empty((nq, nq, K))
        c = np.empty((nq, K))
        if not derivs:
            for k in range(K):
                M[:, :, k] = self.model.MassMatrix(q[:, k])
                c[:, k] = self.model.BiasTerm(q[:, k], v[:, k])
            return M, c
        # Per sample: one AutoDiff evaluation of M and c with 2 nq derivatives.
        dM = np.empty((nq, nq, nq, K))
        cq = np.empty((nq, nq, K))
        cv = np.empty((nq, nq, K))
        for k in range(K):
            qa = InitializeAutoDiff(q[:, k], 2 * nq, 0).reshape(-1)
            va = InitializeAutoDiff(v[:, k], 2 * nq, nq).reshape(-1)
            Ma = np.asarray(self.model.MassMatrix(qa)).reshape(nq * nq)
            ca = np.asarray(self.model.BiasTerm(qa, va)).reshape(nq)
            M[:, :, k] = ExtractValue(Ma).reshape(nq, nq)
            dM[:, :, :, k] = ExtractGradient(Ma)[:, :nq].reshape(nq, nq, nq)
            c[:, k] = ExtractValue(ca).reshape(nq)
            gc = ExtractGradient(ca)
            cq[:, :, k] = gc[:, :nq]
            cv[:, :, k] = gc[:, nq:]
        return M, c, dM, cq, cv

    def _MassBias(self, q, v):
        """``M (K, nq, nq)``, ``c (nq, K)`` (float)."""
        M, c = self._Terms(q, v, False)
        return _KFirst(M), c

    def _MassBiasDerivatives(self, q, v):
        """``M``, ``c``, ``dM (K, nq, nq, nq)`` (``dM[k, a, b, j] = dM_ab / dq_j``),
        ``c_q``, ``c_v`` ``(K, nq, nq)``."""
        M, c, dM, cq, cv = self._Terms(q, v, True)
        return (_KFirst(M), c, dM.transpose(3, 0, 1, 2), _KFirst(cq),
                _KFirst(cv))

    # --- protocol ----------------------------------------------------------------------------
    def StateJacobian(self):
        """``X_z = blockdiag(N, N)``, ``(2 n_q, d)``, with ``N (n_q, n_q - m)`` the orthonormal basis
        of ``ker C`` (constant)."""
        return self._Xz

    def State(self, Y, z):
        """``x = [q; v]`` with ``q = C^+ y_d + N eta``, ``v = C^+ y_d' + N eta'``, ``z = [eta;
        eta']``.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack (``p = 2``); only ``Y[0] = y_d`` [rad, m] and ``Y[1] =
            y_d'`` [rad/s, m/s] are used.
        z : (2 (n_q - m), K) ndarray
            ``[eta; eta']``.

        Returns
        -------
        (2 n_q, K) ndarray
        """
        ne = self._ne
        q = _Lin(self._Cp, Y[0]) + _Lin(self._N, z[:ne])
        v = _Lin(self._Cp, Y[1]) + _Lin(self._N, z[ne:])
        return np.concatenate([q, v])

    def StateRate(self, Ydot, zdot):
        """``xdot = [C^+ y_d' + N eta'; C^+ y_d'' + N eta'']``: ``X`` is linear, so this is
        :meth:`State` applied to the derivatives.

        Parameters
        ----------
        Ydot : (p+1, m, K) ndarray
            Time derivative of the stack ``Y`` (``Ydot[k] = y_d^(k+1)``; slots 0 and 1 are used).
        zdot : (2 (n_q - m), K) ndarray
            ``[eta'; eta'']``.

        Returns
        -------
        (2 n_q, K) ndarray
        """
        return self.State(Ydot, zdot)

    def Coordinates(self, x):
        """``z = [N^T q; N^T v]`` of states ``x = [q; v]`` (exact on states of the form ``X(Y,
        z)``, since ``N^T C^+ = 0``).

        Parameters
        ----------
        x : (2 n_q, K) array_like
            States.

        Returns
        -------
        (2 (n_q - m), K) ndarray
        """
        nq = self._nq
        x = np.asarray(x, dtype=float)
        return np.concatenate([_Lin(self._N.T, x[:nq]), _Lin(self._N.T, x[nq:])])

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        """``eta''`` and ``u`` of the module docstring (``zdot = [eta'; eta'']``) at ``K`` points
        (more than 6144 points in blocks of 4096).

        The Jacobians follow from ``M``, ``c`` and ``dM/dq``, ``dc/dq``, ``dc/dv`` as evaluated by
        the fast path (compiled symbolic derivatives, central differences of the batch hooks or
        per-sample AutoDiffXd).  ``sigma`` is the smallest singular value of ``C M^-1 B`` (2.13),
        0 where ``B_perp^T M N`` is exactly singular (the values there are finite but
        meaningless); ``consistency`` is zero.

        Parameters
        ----------
        Y : (3, m, K) ndarray
            ``[y_d; y_d'; y_d'']`` [rad, m and their time derivatives].
        z : (2 (n_q - m), K) ndarray
            ``[eta; eta']``.
        jacobian : bool
            Also compute ``zdot_z``, ``u_z`` and the Jacobians ``zdot_Y``, ``u_Y`` with respect to
            the ``3 m`` entries of ``Y``.
        u_guess : (m, K) ndarray or None
            Not used (the Jacobians do not depend on it).

        Returns
        -------
        ReferenceEvaluation
            ``u`` in the units of the model's input [N m, N].
        """
        return _InBlocks(self._EvaluateBlock, Y, z, jacobian, u_guess)

    def _EvaluateBlock(self, Y, z, jacobian, u_guess):
        del u_guess
        nq, ne, m = self._nq, self._ne, self.num_inputs
        N, Cp, Bp, Bplus, E = self._N, self._Cp, self._Bperp, self._Bplus, self._E
        K = z.shape[1]
        # Samples on the last axis and explicit sums over the small dimensions: no BLAS call
        # (whose threads only add overhead for matrices this small), no transposes.
        q = _Lin(Cp, Y[0]) + _Lin(N, z[:ne])
        v = _Lin(Cp, Y[1]) + _Lin(N, z[ne:])
        if jacobian:
            M, c, dM, cq, cv = self._Terms(q, v, True)
        else:
            M, c = self._Terms(q, v, False)
        ay = _Lin(Cp, Y[2])  # (nq, K)
        # One batched inverse of S = B_perp^T M N (ne x ne) serves the internal dynamics, the
        # Jacobians and the decoupling matrix: with x = M^-1 B = N a + C^+ b the rows B_perp^T
        # and B^+ of M x = B give a = H b, H = -S^-1 B_perp^T M C^+, and beta^-1 = B^+ M (C^+ +
        # N H), so beta = C M^-1 B = b needs no solve with the full M.
        ME = _MatConst(M, E)  # M [N, C^+], (nq, nq, K)
        MN, MCp = ME[:, :ne], ME[:, ne:]
        Sinv, singular = _SafeInverse(_KFirst(_Lin(Bp.T, MN)))
        Sinv = Sinv.transpose(1, 2, 0)  # (ne, ne, K)
        H = -_MatMat(Sinv, _Lin(Bp.T, MCp))  # (ne, m, K)
        beta_inv = _Lin(Bplus, MCp + _MatMat(MN, H))  # (m, m, K)
        sigma, sign = _BatchSigmaOfInverse(_KFirst(beta_inv))
        sigma[singular] = 0.0
        etadd = -_MatVec(Sinv, _Lin(Bp.T, _MatVec(M, ay) + c))  # (ne, K)
        qdd = ay + _Lin(N, etadd)
        u = _Lin(Bplus, _MatVec(M, qdd) + c)
        zdot = np.concatenate([z[ne:], etadd])
        x = np.concatenate([q, v])
        ev = ReferenceEvaluation(zdot=zdot, u=u, x=x, sigma=sigma, det_sign=sign,
                                 consistency=np.zeros(K))
        if not jacobian:
            return ev
        # d(M qdd + c) = Tq dq + c_v dv + M dqdd, with Tq = dM/dq . qdd + c_q; in the
        # coordinates dq = N deta + C^+ dy, dv = N detad + C^+ dyd: X = [Tq E, c_v E].
        Tq = cq.copy()
        for b in range(nq):
            Tq += dM[:, b] * qdd[b]
        X = np.concatenate([_MatConst(Tq, E), _MatConst(cv, E)], axis=1)  # (nq, 2 nq, K)
        WX = -_MatMat(Sinv, _Lin(Bp.T, X))  # (ne, 2 nq, K): d etadd / d[eta, y, etad, yd]
        UX = _Lin(Bplus, X + _MatMat(MN, WX))  # (m, 2 nq, K): du / d[eta, y, etad, yd]
        d = 2 * ne
        zdot_z = np.zeros((K, d, d))
        zdot_z[:, :ne, ne:] = np.eye(ne)
        zdot_z[:, ne:, :ne] = _KFirst(WX[:, :ne])
        zdot_z[:, ne:, ne:] = _KFirst(WX[:, nq : nq + ne])
        zdot_Y = np.zeros((K, d, 3 * m))
        zdot_Y[:, ne:, 0:m] = _KFirst(WX[:, ne:nq])
        zdot_Y[:, ne:, m : 2 * m] = _KFirst(WX[:, nq + ne :])
        zdot_Y[:, ne:, 2 * m : 3 * m] = _KFirst(H)
        u_z = np.empty((K, m, d))
        u_z[:, :, :ne] = _KFirst(UX[:, :ne])
        u_z[:, :, ne:] = _KFirst(UX[:, nq : nq + ne])
        u_Y = np.empty((K, m, 3 * m))
        u_Y[:, :, :m] = _KFirst(UX[:, ne:nq])
        u_Y[:, :, m : 2 * m] = _KFirst(UX[:, nq + ne :])
        u_Y[:, :, 2 * m :] = _KFirst(beta_inv)
        ev.zdot_z, ev.u_z, ev.zdot_Y, ev.u_Y = zdot_z, u_z, zdot_Y, u_Y
        return ev


# --------------------------------------------------------------------------------------------
# Generic Drake systems with xi linear in x
# --------------------------------------------------------------------------------------------


def _PrepareFloatContext(system, context):
    if context is None:
        context = system.CreateDefaultContext()
    else:
        context = context.Clone()
    for i in range(system.num_input_ports()):
        port = system.get_input_port(i)
        if not port.HasValue(context):
            port.FixValue(context, np.zeros(port.size()))
    return context


class DrakeEvaluator:
    """Float evaluations of a Drake system at many ``(x, u)``: the batch hooks when present, else
    one sample at a time through a context (other input ports at the context's values).

    Parameters
    ----------
    system : System
    context : Context or None
    u_port, y_port : InputPort, OutputPort
    """

    def __init__(self, system, context, u_port, y_port):
        self.system = system
        self._u_index = u_port.get_index()
        self._y_index = y_port.get_index()
        self.context = _PrepareFloatContext(system, context)
        port = system.get_input_port(self._u_index)
        # one fixed value, updated in place (FixValue per sample would allocate each time)
        self._u_value = port.FixValue(self.context, port.Eval(self.context))
        self._xdot = system.AllocateTimeDerivatives()
        self.has_batch = callable(getattr(system, "CalcTimeDerivativesBatch", None))
        self.has_output_batch = callable(getattr(system, "CalcOutputBatch", None))

    def PerSampleDerivatives(self, x, u):
        """``xdot (n, K)`` through the context.

        One ``CalcTimeDerivatives`` per sample on the evaluator's own copy of the context (time,
        parameters and other input ports as given), ignoring the batch hook.

        Parameters
        ----------
        x : (n, K) ndarray
            Continuous states.
        u : (m, K) ndarray
            Values of the inversion input port.

        Returns
        -------
        (n, K) ndarray
        """
        ctx = self.context
        out = np.empty_like(np.asarray(x, dtype=float))
        for k in range(x.shape[1]):
            ctx.SetContinuousState(x[:, k])  # invalidates the state-dependent caches
            self._u_value.GetMutableData().get_mutable_value().SetFromVector(u[:, k])
            self.system.CalcTimeDerivatives(ctx, self._xdot)
            out[:, k] = self._xdot.CopyToVector()
        return out

    def Derivatives(self, x, u):
        """``xdot (n, K)`` (batch hook if present).

        Parameters
        ----------
        x : (n, K) ndarray
            Continuous states.
        u : (m, K) ndarray
            Values of the inversion input port.

        Returns
        -------
        (n, K) ndarray
            ``CalcTimeDerivativesBatch(x, u)`` if the system has it, else
            :meth:`PerSampleDerivatives`.
        """
        if self.has_batch:
            return np.asarray(self.system.CalcTimeDerivativesBatch(x, u), dtype=float)
        return self.PerSampleDerivatives(x, u)

    def Output(self, x, u):
        """``y (m, K)`` of the inversion output (``CalcOutputBatch`` if present).

        Parameters
        ----------
        x : (n, K) ndarray
            Continuous states.
        u : (m, K) ndarray
            Values of the inversion input port (not passed to ``CalcOutputBatch``, which takes
            the states only).

        Returns
        -------
        (size of the output port, K) ndarray
        """
        if self.has_output_batch:
            return np.asarray(self.system.CalcOutputBatch(x), dtype=float)
        ctx = self.context
        y_port = self.system.get_output_port(self._y_index)
        out = np.empty((y_port.size(), x.shape[1]))
        for k in range(x.shape[1]):
            ctx.SetContinuousState(x[:, k])
            self._u_value.GetMutableData().get_mutable_value().SetFromVector(u[:, k])
            out[:, k] = y_port.Eval(ctx)
        return out


class SystemReferenceDynamics(ReferenceDynamics):
    """Reference dynamics of a Drake system whose ``xi = [y_i, .., y_i^(r_i - 1)]`` is linear in
    the state (see the module docstring).

    Parameters
    ----------
    system : pydrake.systems.framework.System
        Continuous-time, control-affine in the inversion input, convertible to AutoDiffXd (or
        providing ``CalcTimeDerivativesBatch``).
    context : Context or None
        The start equilibrium (state, inversion input, other inputs).
    u_port, y_port : InputPort, OutputPort
    report : ZeroDynamicsReport
        Of the linearization at ``context`` (gives ``Xi``, ``P``, ``N``, ``r``).
    fast_path : {"auto", "hooks", "symbolic", "none"}
        How ``f``, ``g`` and ``df/dx`` are evaluated at many samples (module docstring).

    Raises
    ------
    ValueError
        The system is not control-affine in ``u``, cannot be converted to AutoDiffXd, or a batch
        hook disagrees with the Drake system.
    """

    name = "system"

    @property
    def jacobian_uses_u_guess(self):
        """Per-sample AutoDiff linearizes at ``u_guess``; the fast paths at the computed input."""
        return self.fast_path == "none"

    def __init__(self, system, context, u_port, y_port, report, fast_path="auto"):
        nf = report.normal_form
        lin = report.linearization
        n = lin.x0.size
        m = lin.u0.size
        r = nf.relative_degree
        super().__init__(nf.N.shape[1], m, n, r)
        self.system = system
        self._x0 = lin.x0.copy()
        self._u0 = lin.u0.copy()
        self._y0 = lin.y0.copy()
        self._Xi, self._P, self._N = nf.Xi, nf.P, nf.N
        rows = []  # (output i, order k) of each row of Xi, ordered as (2.14)
        for i, ri in enumerate(r):
            rows.extend((i, k) for k in range(ri))
        self._rows = rows
        top = np.cumsum(r) - 1
        self._R = nf.Xi[top]  # rows C_i A^(r_i - 1)
        self._low = np.array([j for j in range(len(rows)) if j not in set(top)], dtype=int)
        self._xi0 = np.array([lin.y0[i] if k == 0 else 0.0 for i, k in rows])
        self._u_index = u_port.get_index()
        self._eval = DrakeEvaluator(system, context, u_port, y_port)
        self._ad = None
        self._mech = None
        self.fast_path = "none"
        has_hooks = self._eval.has_batch
        if fast_path == "hooks" and not has_hooks:
            raise ValueError("fast_path='hooks': the system has no CalcTimeDerivativesBatch")
        if fast_path in ("auto", "hooks") and has_hooks:
            self.fast_path = "hooks"
        elif fast_path in ("auto", "symbolic"):
            try:
                if IsMechanicalModel(system):
                    # M(q) and c(q, v) compiled (cached per model), M^-1 applied numerically per
                    # sample: the symbolic xdot of a large model contains the symbolic inverse
                    # of M, far too large to differentiate and compile
                    self._mech = MechanicalReferenceDynamics(system, "symbolic")
                else:
                    key = ("system", self._u_index, _ContextKey(system, self._eval.context))
                    self._fg, self._fag = _Cached(system, key, self._Compile)
                self.fast_path = "symbolic"
                self._CheckFastPath()
            except (ValueError, RuntimeError, TypeError, RecursionError) as err:
                self.fast_path = "none"
                self._mech = None
                if fast_path == "symbolic":
                    raise ValueError(f"fast_path='symbolic' is not available: {err}") from err
        if self.fast_path == "none":
            try:
                self._ad = system.ToAutoDiffXd()
            except RuntimeError as err:
                raise ValueError(
                    f"system {system.get_name()!r} does not convert to AutoDiffXd ({err}); "
                    "implement CalcTimeDerivativesBatch or use a TemplateSystem plant"
                ) from err
            self._ctx_ad = self._ad.CreateDefaultContext()
            self._ad.FixInputPortsFrom(system, self._eval.context, self._ctx_ad)
            self._ctx_ad.SetTimeStateAndParametersFrom(self._eval.context)
            port = self._ad.get_input_port(self._u_index)
            self._u_ad = port.FixValue(self._ctx_ad, port.Eval(self._ctx_ad))
            self._xdot_ad = self._ad.AllocateTimeDerivatives()
        self._CheckAffineAndFastPath()

    # --- system evaluations ------------------------------------------------------------------
    def _Compile(self):
        """Vectorized ``(F, G)`` and ``(F, A, G)`` of ``F(x, u) = f(x) + g(x) u`` from the
        symbolic form of the system (other inputs and parameters from the context)."""
        n, m = self.state_size, self.num_inputs
        sym = self.system.ToSymbolic()
        ctx = sym.CreateDefaultContext()
        sym.FixInputPortsFrom(self.system, self._eval.context, ctx)
        ctx.SetTimeStateAndParametersFrom(self._eval.context)
        x = MakeVectorVariable(n, "x")
        u = MakeVectorVariable(m, "u")
        ctx.SetContinuousState(_AsExpressions(x))
        sym.get_input_port(self._u_index).FixValue(ctx, _AsExpressions(u))
        with np.errstate(all="ignore"):  # spurious floating-point flags of ufuncs on Expression
            F = _AsExpressions(sym.EvalTimeDerivatives(ctx).CopyToVector())
        A = Jacobian(F, x)
        G = Jacobian(F, u)
        args = list(x) + list(u)
        fg = CompileExpressions(list(F) + list(G.ravel()), args)
        fag = CompileExpressions(list(F) + list(G.ravel()) + list(A.ravel()), args)
        return fg, fag

    def _Linearize(self, x, u, with_x):
        """``F(x, u) (n, K)``, ``G (K, n, m)`` and, if ``with_x``, ``A = dF/dx (K, n, n)`` (at
        ``u`` for the fast paths; see ``Evaluate`` for the per-sample path)."""
        n, m = self.state_size, self.num_inputs
        K = x.shape[1]
        if self.fast_path == "symbolic" and self._mech is not None:
            return self._MechanicalLinearize(x, u, with_x)
        if self.fast_path == "symbolic":
            out = (self._fag if with_x else self._fg)(np.concatenate([x, u]))
            F = out[:n]
            G = out[n : n + n * m].T.reshape(K, n, m)
            A = out[n + n * m :].T.reshape(K, n, n) if with_x else None
            return F, A, G
        if self.fast_path == "hooks":
            F = self._eval.Derivatives(x, u)
            G = np.empty((K, n, m))
            s = 1.0 + np.abs(u)
            for j in range(m):
                du = np.zeros_like(u)
                du[j] = s[j]
                G[:, :, j] = ((self._eval.Derivatives(x, u + du)
                               - self._eval.Derivatives(x, u - du)) / (2.0 * s[j])).T
            A = None
            if with_x:
                A = np.empty((K, n, n))
                hx = _FD_STEP * (1.0 + np.abs(x))
                for j in range(n):
                    dx = np.zeros_like(x)
                    dx[j] = hx[j]
                    A[:, :, j] = ((self._eval.Derivatives(x + dx, u)
                                   - self._eval.Derivatives(x - dx, u)) / (2.0 * hx[j])).T
            return F, A, G
        return self._ADLinearize(x, u, with_x)

    def _MechanicalLinearize(self, x, u, with_x):
        """``F``, ``A``, ``G`` of ``x = [q, v]``, ``M(q) vdot + c(q, v) = B u`` from the compiled
        model: ``vdot = a = M^-1 (B u - c)``, ``G = [0; M^-1 B]``, ``A = [[0, I], [-M^-1 (dM/dq .
        a + c_q), -M^-1 c_v]]``, with one batched solve with ``M`` per sample."""
        mech = self._mech
        nq, m = mech._nq, self.num_inputs
        n = 2 * nq
        K = x.shape[1]
        q, v = x[:nq], x[nq:]
        if with_x:
            M, c, dM, cq, cv = mech._MassBiasDerivatives(q, v)
        else:
            M, c = mech._MassBias(q, v)
        B = mech._B
        rhs = np.concatenate([(_Lin(B, u) - c).T[:, :, None], np.broadcast_to(B, (K, nq, m))], axis=2)
        sol = np.linalg.solve(M, rhs)  # (K, nq, 1 + m): [a, M^-1 B]
        a = sol[:, :, 0].T
        F = np.concatenate([v, a])
        G = np.zeros((K, n, m))
        G[:, nq:, :] = sol[:, :, 1:]
        A = None
        if with_x:
            Tq = np.matmul(a.T[:, None, None, :], dM)[:, :, 0, :] + cq  # d(M a + c)/dq at a
            da = -np.linalg.solve(M, np.concatenate([Tq, cv], axis=2))  # (K, nq, 2 nq)
            A = np.zeros((K, n, n))
            A[:, :nq, nq:] = np.eye(nq)
            A[:, nq:, :] = da
        return F, A, G

    def _ADLinearize(self, x, u, with_x):
        """Per-sample AutoDiff: ``F (n, K)``, ``A (K, n, n)`` (or None), ``G (K, n, m)``."""
        n, m = self.state_size, self.num_inputs
        K = x.shape[1]
        nd = n + m if with_x else m
        off = n if with_x else 0
        ctx = self._ctx_ad
        u_value = self._u_ad.GetMutableData().get_mutable_value()
        gx = np.eye(n, nd) if with_x else np.zeros((n, nd))
        gu = np.eye(m, nd, off)
        # The AutoDiff inputs made, and the outputs read, for all samples at once: only the
        # system's own evaluation stays per sample (1.5x faster on a cart-pole).
        X = InitializeAutoDiff(np.asarray(x, dtype=float).T.reshape(-1, 1),
                               np.tile(gx, (K, 1))).reshape(K, n)
        U = InitializeAutoDiff(np.asarray(u, dtype=float).T.reshape(-1, 1),
                               np.tile(gu, (K, 1))).reshape(K, m)
        out = np.empty((K, n), dtype=object)
        for k in range(K):
            ctx.SetContinuousState(X[k])
            u_value.SetFromVector(U[k])
            self._ad.CalcTimeDerivatives(ctx, self._xdot_ad)
            out[k] = self._xdot_ad.CopyToVector()
        flat = out.reshape(-1, 1)
        F = ExtractValue(flat).reshape(K, n).T.copy()
        grad = ExtractGradient(flat).reshape(K, n, nd)
        if with_x:
            return F, grad[:, :, :n].copy(), grad[:, :, n:].copy()
        return F, None, grad

    def _TestPoints(self):
        n, m = self.state_size, self.num_inputs
        rng = np.random.default_rng(1)
        x = self._x0[:, None] + 0.01 * rng.standard_normal((n, 2)) * (1.0 + np.abs(self._x0))[:, None]
        u = self._u0[:, None] + rng.standard_normal((m, 2))
        return x, u

    def _CheckFastPath(self):
        """The fast path equals the Drake system at two states."""
        x, u = self._TestPoints()
        ref = self._eval.PerSampleDerivatives(x, u)
        what = ("CalcTimeDerivativesBatch" if self.fast_path == "hooks"
                else "the compiled symbolic dynamics")
        fast = self._Linearize(x, u, False)[0]
        if fast.shape != ref.shape:
            raise ValueError(f"{what} must return (n, K), got {fast.shape}")
        err = np.abs(fast - ref).max()
        if err > 1e-9 * (1.0 + np.abs(ref).max()):
            raise ValueError(f"{what} disagrees with DoCalcTimeDerivatives by {err:.3g}")

    def _CheckAffineAndFastPath(self):
        """Control-affine in ``u`` near the equilibrium; the hooks equal the Drake system."""
        x, u = self._TestPoints()
        if self.fast_path == "hooks":
            self._CheckFastPath()
        ref = self._eval.PerSampleDerivatives(x, u)
        # affinity: F(x, u) - F(x, u0) linear in u - u0
        F0 = self._eval.PerSampleDerivatives(x, np.repeat(self._u0[:, None], 2, axis=1))
        F2 = self._eval.PerSampleDerivatives(x, 2.0 * u - self._u0[:, None])
        lin = 2.0 * ref - F0
        err = np.abs(F2 - lin).max()
        if err > 1e-7 * (1.0 + np.abs(F2).max()):
            raise ValueError(
                "the system is not control-affine in the inversion input (xdot = f(x) + g(x) u "
                f"is violated by {err:.3g}); the nonlinear inverses need a control-affine system"
            )

    # --- protocol ----------------------------------------------------------------------------
    def StateJacobian(self):
        """``X_z = N``, ``(n, d)``: the orthonormal basis of ``ker Xi`` of the linear normal form
        at the start equilibrium (constant)."""
        return self._N

    def _XiFromY(self, Y, shift=0):
        return np.stack([Y[k + shift, i] for i, k in self._rows])

    def State(self, Y, z):
        """``x = x0 + P (xi_d - xi0) + N z``, with ``xi_d`` the entries ``y_i^(k)``, ``k < r_i``,
        of ``Y`` ordered as (2.14) and ``xi0`` its value at the start equilibrium.

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack (the orders ``k < r_i`` of output ``i`` are used).
        z : (d, K) ndarray
            Internal states.

        Returns
        -------
        (n, K) ndarray
        """
        xi = self._XiFromY(Y)
        return self._x0[:, None] + _Lin(self._P, xi - self._xi0[:, None]) + _Lin(self._N, z)

    def StateRate(self, Ydot, zdot):
        """``xdot = P xi_d' + N zdot``.

        Parameters
        ----------
        Ydot : (p+1, m, K) ndarray
            Time derivative of the stack ``Y`` (``Ydot[k] = y_d^(k+1)``).
        zdot : (d, K) ndarray
            Time derivative of ``z``.

        Returns
        -------
        (n, K) ndarray
        """
        return _Lin(self._P, self._XiFromY(Ydot)) + _Lin(self._N, zdot)

    def Coordinates(self, x):
        """``z = N^T (x - x0)`` (exact on states of the form ``X(Y, z)``, since ``N^T P = 0``).

        Parameters
        ----------
        x : (n, K) array_like
            States.

        Returns
        -------
        (d, K) ndarray
        """
        x = np.asarray(x, dtype=float)
        return _Lin(self._N.T, x - self._x0.reshape((-1,) + (1,) * (x.ndim - 1)))

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        """``u = (R g(x))^-1 (y_d^(r) - R f(x))`` and ``zdot = N^T (f(x) + g(x) u)`` at ``x =
        X(Y, z)`` (module docstring), at ``K`` points (more than 6144 points in blocks of 4096).

        ``f`` and ``g`` come from one evaluation of ``F(x, u_guess)`` and ``G = dF/du`` (exact
        for a control-affine system).  ``sigma`` and ``det_sign`` are those of ``beta = R g(x)``
        (2.13); where ``beta`` is singular (``sigma <= 1e-14 max |beta|``) it is replaced by the
        identity, so the values stay finite.  ``consistency`` is ``max |Xi_k (f + g u) -
        xi_d^(k+1)|`` over the rows of ``Xi`` other than ``R`` (the orders ``k < r_i - 1``).

        Parameters
        ----------
        Y : (p+1, m, K) ndarray
            Reference-derivative stack, ``Y[k, i] = y_i^(k)``.
        z : (d, K) ndarray
            Internal states.
        jacobian : bool
            Also compute ``zdot_z``, ``u_z``, ``zdot_Y`` and ``u_Y`` (from ``A = dF/dx``).
        u_guess : (m, K) ndarray or None
            The input at which ``F`` and ``G`` are evaluated (None: the start equilibrium's
            input).  With ``fast_path="none"`` ``A`` comes from the same AutoDiffXd pass, i.e.
            at ``u_guess``; the fast paths evaluate ``A`` at the computed ``u``.  The values do
            not depend on it.

        Returns
        -------
        ReferenceEvaluation
        """
        return _InBlocks(self._EvaluateBlock, Y, z, jacobian, u_guess)

    def _EvaluateBlock(self, Y, z, jacobian, u_guess):
        m = self.num_inputs
        r = self.relative_degree
        K = z.shape[1]
        x = self.State(Y, z)
        vr = np.stack([Y[r[i], i] for i in range(m)])  # y^(r)
        if u_guess is None:
            u_guess = np.repeat(self._u0[:, None], K, axis=1)
        # Per sample, A comes with F and G at u_guess (one AutoDiff pass); the fast paths evaluate
        # A at the input u found below.
        per_sample = self.fast_path == "none"
        Fg, A, G = self._Linearize(x, u_guess, jacobian and per_sample)
        f = Fg - (G @ u_guess.T[:, :, None])[:, :, 0].T
        beta = self._R @ G  # (K, m, m)
        sigma, sign = _BatchSigma(beta)
        bad = _Singular(sigma, beta)
        u = _SafeSolve(beta, (vr - _Lin(self._R, f)).T[:, :, None], bad)[:, :, 0].T
        F = f + (G @ u.T[:, :, None])[:, :, 0].T
        zdot = _Lin(self._N.T, F)
        if self._low.size:
            xidot = self._XiFromY(Y, shift=1)[self._low]
            cons = np.abs(_Lin(self._Xi[self._low], F) - xidot).max(axis=0)
        else:
            cons = np.zeros(K)
        ev = ReferenceEvaluation(zdot=zdot, u=u, x=x, sigma=sigma, det_sign=sign,
                                 consistency=cons)
        if not jacobian:
            return ev
        if not per_sample:
            A = self._Linearize(x, u, True)[1]
        Binv = _SafeSolve(beta, np.broadcast_to(np.eye(m), (K, m, m)), bad)
        RA = self._R @ A  # (K, m, n)
        u_x = -Binv @ RA
        dF = A + G @ u_x  # (I - G beta^-1 R) A
        N, P = self._N, self._P
        zdot_z = N.T @ dF @ N
        u_z = u_x @ N
        p = self.max_order
        zdot_Y = np.zeros((K, self.num_states, (p + 1) * m))
        u_Y = np.zeros((K, m, (p + 1) * m))
        zx = N.T @ dF @ P  # (K, d, rho)
        ux = u_x @ P
        for j, (i, k) in enumerate(self._rows):
            zdot_Y[:, :, k * m + i] = zx[:, :, j]
            u_Y[:, :, k * m + i] = ux[:, :, j]
        zv = N.T @ G @ Binv
        for i in range(m):
            zdot_Y[:, :, r[i] * m + i] += zv[:, :, i]
            u_Y[:, :, r[i] * m + i] += Binv[:, :, i]
        ev.zdot_z, ev.u_z, ev.zdot_Y, ev.u_Y = zdot_z, u_z, zdot_Y, u_Y
        return ev


def MakeReferenceDynamics(system, report, context, u_port, y_port, kind="auto", fast_path="auto"):
    """The reference dynamics used by the nonlinear inverses.

    Parameters
    ----------
    system : System
    report : ZeroDynamicsReport
        At the start equilibrium.
    context : Context or None
    u_port, y_port : InputPort, OutputPort
    kind : {"auto", "mechanical", "system"} or ReferenceDynamics
        ``"mechanical"``: :class:`MechanicalReferenceDynamics` (the system must provide the
        MechanicalModel methods); ``"system"``: :class:`SystemReferenceDynamics`; ``"auto"``:
        mechanical when available; an object implementing :class:`ReferenceDynamics` is used as is.
    fast_path : {"auto", "hooks", "symbolic", "none"}
        See :data:`FAST_PATHS`.

    Returns
    -------
    ReferenceDynamics
    """
    if fast_path not in FAST_PATHS:
        raise ValueError(f"fast_path must be one of {FAST_PATHS}, got {fast_path!r}")
    if isinstance(kind, ReferenceDynamics):
        rd = kind
    elif kind == "mechanical" or (kind == "auto" and IsMechanicalModel(system)):
        if not IsMechanicalModel(system):
            raise ValueError(
                "reference_dynamics='mechanical' needs a system with the MechanicalModel methods "
                "(num_positions, MassMatrix, BiasTerm, InputMatrix, OutputMatrix)"
            )
        rd = MechanicalReferenceDynamics(system, fast_path)
        if rd.state_size != report.linearization.x0.size:
            raise ValueError(
                f"the mechanical model has 2 n_q = {rd.state_size} states but the system has "
                f"{report.linearization.x0.size}; the state must be [q, v]"
            )
    elif kind in ("system", "auto"):
        rd = SystemReferenceDynamics(system, context, u_port, y_port, report, fast_path)
    else:
        raise ValueError(
            f"reference_dynamics must be 'auto', 'mechanical', 'system' or a ReferenceDynamics, "
            f"got {kind!r}"
        )
    if tuple(rd.relative_degree) != tuple(report.relative_degree):
        raise RelativeDegreeError(
            f"the {rd.name} reference dynamics has relative degree {rd.relative_degree} but the "
            f"linearization at the start equilibrium has {tuple(report.relative_degree)} (for a "
            "mechanical model the decoupling matrix C M^-1 B must be invertible)"
        )
    if rd.num_inputs != report.linearization.u0.size:
        raise ValueError("the reference dynamics and the system have different input sizes")
    return rd
