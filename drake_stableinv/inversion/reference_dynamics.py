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
   back to the next path.  The compiled functions are cached per model object.
3. ``"none"``: per sample, AutoDiffXd through ``MassMatrix``/``BiasTerm`` or through one
   AutoDiffXd context of ``system.ToAutoDiffXd()``.

A fast path is checked against the per-sample evaluation at two states when the reference
dynamics is built; a mismatch of a hook is a ``ValueError``.

All arrays follow one layout: samples on the last axis (``(n, K)``), stacks of matrices on the first
(``(K, a, b)``).  ``Y`` is the reference-derivative stack ``(p + 1, m, K)``, ``Y[k, i] =
y_i^(k)``, ``p = max(r)``; Jacobians with respect to ``Y`` use the flat index ``k m + i``.
"""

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
        """The evaluation at the points ``idx`` (an index array)."""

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
        """A copy with the points ``idx`` replaced by ``other`` (same fields present)."""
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
    try:
        return np.linalg.solve(S, rhs)
    except np.linalg.LinAlgError:
        S = S.copy()
        sing = np.abs(np.linalg.det(S)) <= 1e-300
        S[sing | ~np.all(np.isfinite(S), axis=(1, 2))] = np.eye(S.shape[1])
        return np.linalg.solve(S, rhs)


def _Singular(sigma, M):
    """Mask of the matrices of a stack whose smallest singular value is negligible."""
    scale = np.abs(M).max(axis=(1, 2)) if M.size else np.zeros(M.shape[0])
    return ~(sigma > 1e-14 * scale)


class ReferenceDynamics:
    """Protocol of a reference dynamics ``zdot = Phi(Y, z)``, ``u = U(Y, z)``, ``x = X(Y, z)``.

    A model can implement it by hand (pass it as the ``reference_dynamics`` option of
    :func:`drake_stableinv.ComputeStableInverse`); :class:`MechanicalReferenceDynamics` and
    :class:`SystemReferenceDynamics` are the generic constructions.  ``X`` must be affine in
    ``(Y, z)`` with a constant ``z`` part: ``x = X(Y, 0) + X_z z``.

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
    """

    name = "custom"
    fast_path = "none"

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
        """``x = X(Y, z)``, ``(n, K)``."""
        raise NotImplementedError

    def StateRate(self, Ydot, zdot) -> np.ndarray:
        """``xdot = dX/dY Ydot + X_z zdot`` for the derivative stack ``Ydot`` (orders ``1..p+1``
        in slots ``0..p``) and ``zdot``; ``(n, K)``."""
        raise NotImplementedError

    def Coordinates(self, x) -> np.ndarray:
        """``z`` of states ``x (n, K)`` (exact on states of the form ``X(Y, z)``)."""
        raise NotImplementedError

    def StateJacobian(self) -> np.ndarray:
        """``X_z = dX/dz``, ``(n, d)`` (constant)."""
        raise NotImplementedError

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None) -> ReferenceEvaluation:
        """``Phi``, ``U`` (with Jacobians if ``jacobian``) at ``Y (p+1, m, K)``, ``z (d, K)``.

        ``u_guess (m, K)`` is an estimate of ``U(Y, z)`` (e.g. from the previous iterate) that a
        construction may use to save evaluations of the Jacobians (only the Jacobians, never the
        values, may depend on it).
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
            code = "(" + " + ".join(emit(a, depth + 1) for a in args) + ")"
        elif kind == ExpressionKind.Mul:
            code = "(" + " * ".join(emit(a, depth + 1) for a in args) + ")"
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
        lines.append(f"    {name} = {code}")
        memo[code] = name
        return name

    outs = [emit(e, 0) for e in expressions]
    src = (
        "def _f(X):\n" + "\n".join(lines) + "\n    K = X.shape[1]\n"
        + "    out = np.empty((" + str(len(outs)) + ", K))\n"
        + "".join(f"    out[{i}] = {o}\n" for i, o in enumerate(outs))
        + "    return out\n"
    )
    namespace = {"np": np}
    exec(compile(src, "<drake_stableinv symbolic>", "exec"), namespace)  # noqa: S102
    return namespace["_f"]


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

    def _MassBias(self, q, v):
        """``M (K, nq, nq)``, ``c (nq, K)`` (float)."""
        nq = self._nq
        K = q.shape[1]
        if self.fast_path == "hooks":
            M = np.moveaxis(np.asarray(self.model.MassMatrixBatch(q), dtype=float), 2, 0)
            c = np.asarray(self.model.BiasTermBatch(q, v), dtype=float)
            return M, c
        if self.fast_path == "symbolic":
            out = self._values(np.concatenate([q, v]))
            return out[: nq * nq].T.reshape(K, nq, nq), out[nq * nq :]
        M = np.empty((K, nq, nq))
        c = np.empty((nq, K))
        for k in range(K):
            M[k] = self.model.MassMatrix(q[:, k])
            c[:, k] = self.model.BiasTerm(q[:, k], v[:, k])
        return M, c

    def _MassBiasDerivatives(self, q, v):
        """``M``, ``c``, ``dM (K, nq, nq, nq)`` (``dM[k, a, b, j] = dM_ab / dq_j``),
        ``c_q``, ``c_v`` ``(K, nq, nq)``."""
        nq = self._nq
        K = q.shape[1]
        if self.fast_path == "symbolic":
            out = self._derivs(np.concatenate([q, v]))
            n2 = nq * nq
            M = out[:n2].T.reshape(K, nq, nq)
            c = out[n2 : n2 + nq]
            dM = out[n2 + nq : n2 + nq + n2 * nq].T.reshape(K, nq, nq, nq)
            dc = out[n2 + nq + n2 * nq :].T.reshape(K, nq, 2 * nq)
            return M, c, dM, dc[:, :, :nq], dc[:, :, nq:]
        if self.fast_path == "hooks":
            M, c = self._MassBias(q, v)
            dM = np.empty((K, nq, nq, nq))
            cq = np.empty((K, nq, nq))
            cv = np.empty((K, nq, nq))
            hq = _FD_STEP * (1.0 + np.abs(q))
            hv = _FD_STEP * (1.0 + np.abs(v))
            for j in range(nq):
                dq = np.zeros_like(q)
                dq[j] = hq[j]
                Mp, cp = self._MassBias(q + dq, v)
                Mm, cm = self._MassBias(q - dq, v)
                dM[:, :, :, j] = (Mp - Mm) / (2.0 * hq[j])[:, None, None]
                cq[:, :, j] = ((cp - cm) / (2.0 * hq[j])).T
                dv = np.zeros_like(v)
                dv[j] = hv[j]
                cvp = np.asarray(self.model.BiasTermBatch(q, v + dv), dtype=float)
                cvm = np.asarray(self.model.BiasTermBatch(q, v - dv), dtype=float)
                cv[:, :, j] = ((cvp - cvm) / (2.0 * hv[j])).T
            return M, c, dM, cq, cv
        # Per sample: one AutoDiff evaluation of M and c with 2 nq derivatives.
        M = np.empty((K, nq, nq))
        c = np.empty((nq, K))
        dM = np.empty((K, nq, nq, nq))
        cq = np.empty((K, nq, nq))
        cv = np.empty((K, nq, nq))
        for k in range(K):
            qa = InitializeAutoDiff(q[:, k], 2 * nq, 0).reshape(-1)
            va = InitializeAutoDiff(v[:, k], 2 * nq, nq).reshape(-1)
            Ma = np.asarray(self.model.MassMatrix(qa)).reshape(nq * nq)
            ca = np.asarray(self.model.BiasTerm(qa, va)).reshape(nq)
            M[k] = ExtractValue(Ma).reshape(nq, nq)
            gM = ExtractGradient(Ma)
            dM[k] = gM[:, :nq].reshape(nq, nq, nq)
            c[:, k] = ExtractValue(ca).reshape(nq)
            gc = ExtractGradient(ca)
            cq[k] = gc[:, :nq]
            cv[k] = gc[:, nq:]
        return M, c, dM, cq, cv

    # --- protocol ----------------------------------------------------------------------------
    def StateJacobian(self):
        return self._Xz

    def State(self, Y, z):
        ne = self._ne
        q = self._Cp @ Y[0] + self._N @ z[:ne]
        v = self._Cp @ Y[1] + self._N @ z[ne:]
        return np.concatenate([q, v])

    def StateRate(self, Ydot, zdot):
        return self.State(Ydot, zdot)

    def Coordinates(self, x):
        nq = self._nq
        x = np.asarray(x, dtype=float)
        return np.concatenate([self._N.T @ x[:nq], self._N.T @ x[nq:]])

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
        del u_guess
        nq, ne, m = self._nq, self._ne, self.num_inputs
        N, Cp, Bp, Bplus = self._N, self._Cp, self._Bperp, self._Bplus
        K = z.shape[1]
        q = Cp @ Y[0] + N @ z[:ne]
        v = Cp @ Y[1] + N @ z[ne:]
        if jacobian:
            M, c, dM, cq, cv = self._MassBiasDerivatives(q, v)
        else:
            M, c = self._MassBias(q, v)
        ay = Cp @ Y[2]  # (nq, K)
        S = np.einsum("ia,kij,jb->kab", Bp, M, N)  # B_perp^T M N, singular iff beta is
        beta = self._C @ _SafeSolve(M, np.broadcast_to(self._B, (K, nq, m)))  # C M^-1 B
        sigma, sign = _BatchSigma(beta)
        bad = _Singular(sigma, beta)
        Ma = np.einsum("kij,jk->ik", M, ay)
        rhs = Bp.T @ (Ma + c)
        etadd = -_SafeSolve(S, rhs.T[:, :, None], bad)[:, :, 0].T if ne else np.zeros((0, K))
        qdd = ay + N @ etadd
        force = np.einsum("kij,jk->ik", M, qdd) + c
        u = Bplus @ force
        zdot = np.concatenate([z[ne:], etadd])
        x = np.concatenate([q, v])
        ev = ReferenceEvaluation(zdot=zdot, u=u, x=x, sigma=sigma, det_sign=sign,
                                 consistency=np.zeros(K))
        if not jacobian:
            return ev
        # d(M qdd + c) = Tq dq + c_v dv + M dqdd, with Tq = dM/dq . qdd + c_q.
        Tq = np.einsum("kabj,bk->kaj", dM, qdd) + cq
        W = -_SafeSolve(S, np.broadcast_to(Bp.T, (K, ne, nq)), bad)  # (K, ne, nq)
        MCp = M @ Cp  # (K, nq, m)
        MN = M @ N  # (K, nq, ne)
        d_eta = W @ Tq @ N
        d_etad = W @ cv @ N
        d_y = W @ Tq @ Cp
        d_yd = W @ cv @ Cp
        d_ydd = W @ MCp
        d = 2 * ne
        zdot_z = np.zeros((K, d, d))
        zdot_z[:, :ne, ne:] = np.eye(ne)
        zdot_z[:, ne:, :ne] = d_eta
        zdot_z[:, ne:, ne:] = d_etad
        zdot_Y = np.zeros((K, d, 3 * m))
        zdot_Y[:, ne:, 0:m] = d_y
        zdot_Y[:, ne:, m : 2 * m] = d_yd
        zdot_Y[:, ne:, 2 * m : 3 * m] = d_ydd
        u_z = np.concatenate([Bplus @ (Tq @ N + MN @ d_eta), Bplus @ (cv @ N + MN @ d_etad)], axis=2)
        u_Y = np.concatenate(
            [Bplus @ (Tq @ Cp + MN @ d_y), Bplus @ (cv @ Cp + MN @ d_yd),
             Bplus @ (MCp + MN @ d_ydd)],
            axis=2,
        )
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
        """``xdot (n, K)`` through the context."""
        ctx = self.context
        out = np.empty_like(np.asarray(x, dtype=float))
        for k in range(x.shape[1]):
            ctx.SetContinuousState(x[:, k])  # invalidates the state-dependent caches
            self._u_value.GetMutableData().get_mutable_value().SetFromVector(u[:, k])
            self.system.CalcTimeDerivatives(ctx, self._xdot)
            out[:, k] = self._xdot.CopyToVector()
        return out

    def Derivatives(self, x, u):
        """``xdot (n, K)`` (batch hook if present)."""
        if self.has_batch:
            return np.asarray(self.system.CalcTimeDerivativesBatch(x, u), dtype=float)
        return self.PerSampleDerivatives(x, u)

    def Output(self, x, u):
        """``y (m, K)`` of the inversion output (``CalcOutputBatch`` if present)."""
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
        self.fast_path = "none"
        has_hooks = self._eval.has_batch
        if fast_path == "hooks" and not has_hooks:
            raise ValueError("fast_path='hooks': the system has no CalcTimeDerivativesBatch")
        if fast_path in ("auto", "hooks") and has_hooks:
            self.fast_path = "hooks"
        elif fast_path in ("auto", "symbolic"):
            try:
                key = ("system", self._u_index, _ContextKey(system, self._eval.context))
                self._fg, self._fag = _Cached(system, key, self._Compile)
                self.fast_path = "symbolic"
                self._CheckFastPath()
            except (ValueError, RuntimeError, TypeError, RecursionError) as err:
                self.fast_path = "none"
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

    def _ADLinearize(self, x, u, with_x):
        """Per-sample AutoDiff: ``F (n, K)``, ``A (K, n, n)`` (or None), ``G (K, n, m)``."""
        n, m = self.state_size, self.num_inputs
        K = x.shape[1]
        nd = n + m if with_x else m
        off = n if with_x else 0
        ctx = self._ctx_ad
        F = np.empty((n, K))
        A = np.empty((K, n, n)) if with_x else None
        G = np.empty((K, n, m))
        gx = np.eye(n, nd) if with_x else np.zeros((n, nd))
        gu = np.eye(m, nd, off)
        for k in range(K):
            ctx.SetContinuousState(InitializeAutoDiff(x[:, k:k + 1], gx).reshape(-1))
            self._u_ad.GetMutableData().get_mutable_value().SetFromVector(
                InitializeAutoDiff(u[:, k:k + 1], gu).reshape(-1))
            self._ad.CalcTimeDerivatives(ctx, self._xdot_ad)
            d = self._xdot_ad.CopyToVector()
            F[:, k] = ExtractValue(d).reshape(n)
            grad = ExtractGradient(d)
            if with_x:
                A[k] = grad[:, :n]
                G[k] = grad[:, n:]
            else:
                G[k] = grad
        return F, A, G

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
        return self._N

    def _XiFromY(self, Y, shift=0):
        return np.stack([Y[k + shift, i] for i, k in self._rows])

    def State(self, Y, z):
        xi = self._XiFromY(Y)
        return self._x0[:, None] + self._P @ (xi - self._xi0[:, None]) + self._N @ z

    def StateRate(self, Ydot, zdot):
        return self._P @ self._XiFromY(Ydot) + self._N @ zdot

    def Coordinates(self, x):
        x = np.asarray(x, dtype=float)
        return self._N.T @ (x - self._x0.reshape((-1,) + (1,) * (x.ndim - 1)))

    def Evaluate(self, Y, z, *, jacobian=False, u_guess=None):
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
        f = Fg - np.einsum("kij,jk->ik", G, u_guess)
        beta = np.einsum("ai,kij->kaj", self._R, G)  # (K, m, m)
        sigma, sign = _BatchSigma(beta)
        bad = _Singular(sigma, beta)
        u = _SafeSolve(beta, (vr - self._R @ f).T[:, :, None], bad)[:, :, 0].T
        F = f + np.einsum("kij,jk->ik", G, u)
        zdot = self._N.T @ F
        if self._low.size:
            xidot = self._XiFromY(Y, shift=1)[self._low]
            cons = np.abs(self._Xi[self._low] @ F - xidot).max(axis=0)
        else:
            cons = np.zeros(K)
        ev = ReferenceEvaluation(zdot=zdot, u=u, x=x, sigma=sigma, det_sign=sign,
                                 consistency=cons)
        if not jacobian:
            return ev
        if not per_sample:
            A = self._Linearize(x, u, True)[1]
        Binv = _SafeSolve(beta, np.broadcast_to(np.eye(m), (K, m, m)), bad)
        RA = np.einsum("ai,kij->kaj", self._R, A)  # (K, m, n)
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
