"""Evaluation of a model at many samples, for the reference dynamics (``fast_path``).

The constructions of :mod:`drake_stableinv.inversion.reference_dynamics` need, at every sample of
an iterate, ``M(q)``, ``c(q, v)`` and their derivatives (mechanical models) or ``F(x, u) = f(x) +
g(x) u``, ``G = dF/du`` and ``A = dF/dx`` (Drake systems).  Per-sample evaluation through a Drake
context, with AutoDiff for the Jacobians, is slow in Python; the model is therefore evaluated, in
this order (``fast_path="auto"``):

1. ``"hooks"``: vectorized float methods of the model, with central differences for the Jacobians
   (all samples at once):

   ``CalcTimeDerivativesBatch(x, u) -> xdot``
       ``x`` ``(n, K)``, ``u`` ``(m, K)`` float arrays, ``xdot`` ``(n, K)``: the same function as
       ``DoCalcTimeDerivatives`` for the inversion input ``u`` (other input ports at the values of
       the context passed to :func:`drake_stableinv.ComputeStableInverse`).  Used by
       :class:`~drake_stableinv.inversion.reference_dynamics.SystemReferenceDynamics`.
   ``CalcOutputBatch(x) -> y``
       ``x`` ``(n, K)``, ``y`` ``(m, K)``: the inversion output.  Optional; used for the final
       output check (else a subsample is checked through the output port).
   ``MassMatrixBatch(q) -> M`` and ``BiasTermBatch(q, v) -> c``
       ``q``, ``v`` ``(n_q, K)``; ``M`` ``(n_q, n_q, K)``, ``c`` ``(n_q, K)``.  Used by
       :class:`~drake_stableinv.inversion.reference_dynamics.MechanicalReferenceDynamics`.

2. ``"symbolic"``: the model's own equations (``MassMatrix``/``BiasTerm``, or the system's
   ``DoCalcTimeDerivatives`` through ``ToSymbolic()``) evaluated once with symbolic arguments,
   differentiated symbolically, and compiled by
   :func:`~drake_stableinv.inversion.codegen.CompileExpressions` into one vectorized numpy function
   with shared subexpressions.  Every plant of this project converts to ``Expression``, so the
   robots need no hooks; a model that does not (or uses if-then-else) falls back to the next path.
   The compiled functions are cached per model object (and per context values they depend on).
   For a Drake system that provides the MechanicalModel methods, only ``M(q)`` and ``c(q, v)`` are
   compiled and ``xdot = [v; M^-1 (B u - c)]`` and its Jacobians come from one batched numeric
   solve with ``M`` per sample (the symbolic ``xdot`` of such a model holds the symbolic inverse of
   ``M``, far too large to differentiate for a large model).
3. ``"none"``: per sample through the model itself, for the Jacobians AutoDiffXd through
   ``MassMatrix``/``BiasTerm`` or through one AutoDiffXd context of ``system.ToAutoDiffXd()``.
   Only the evaluations that need ``A = dF/dx`` (or ``dM/dq``, ``dc/dq``, ``dc/dv``) run in
   AutoDiffXd: the values-only ones (midpoints, line-search trials, error estimates) are float
   evaluations (``F`` and ``G`` from ``1 + m`` of them: ``F`` is affine in ``u``), and a
   MultibodyPlant's derivatives of ``M`` and ``c`` are central differences of float ones (its
   AutoDiffXd evaluation costs far more than the ``1 + 4 n_q`` float ones).  A Drake system is
   evaluated at all the samples of a call in one ``BatchEvalTimeDerivatives`` (the loop over
   the samples in C++), and samples that repeat bit for bit (the equilibria of a first guess)
   once.  A Python plant then costs its own code per sample: ``1 + m`` calls at a values-only
   sample, one AutoDiffXd call (about two float ones) where Jacobians are needed.

A fast path is checked against the per-sample evaluation at two states when the reference
dynamics is built; a mismatch of a hook is a ``ValueError``.  :class:`DrakeEvaluator` evaluates the
system itself (batch hook, else through a context) for these checks and for the independent
checks of an inverse.
"""

import contextlib
import threading

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.common import Parallelism
from pydrake.symbolic import Jacobian, MakeVectorVariable
from pydrake.systems.analysis import BatchEvalTimeDerivatives

from drake_stableinv.inversion._batch import _KFirst, _Lin
from drake_stableinv.inversion._effort import ProbeScales
from drake_stableinv.inversion._inputs import FixAllInputsFrom
from drake_stableinv.inversion._reuse import _InnerValues, _PerObject, _Reused
from drake_stableinv.inversion.analysis import _AutoDiffSystem, _ContextWithInputs
from drake_stableinv.inversion.codegen import CompileExpressions, _AsExpressions, _CheckTreeSize
from drake_stableinv.inversion.mechanical import IsMechanicalModel
from drake_stableinv.inversion.mechanical_view import (
    FindMultibodyPlants,
    MechanicalView,
    MultibodyMechanics,
)

__all__ = ["DrakeEvaluator", "FAST_PATHS"]

#: Values of the ``fast_path`` option: ``"auto"`` (batch hooks, else the symbolic fast path,
#: else per-sample AutoDiff), ``"hooks"``, ``"symbolic"``, ``"none"`` (per-sample AutoDiff).
FAST_PATHS = ("auto", "hooks", "symbolic", "none")

_FD_STEP = 6e-6  # central differences: truncation ~ step^2, round-off ~ eps / step
_FALLBACK_ERRORS = (ValueError, RuntimeError, TypeError, RecursionError)
#: At most this many samples (the equilibria, whose Jacobians set the closed-form tails) keep
#: the exact AutoDiffXd derivatives of a MultibodyPlant's M and c on the fallback path.
_FEW_SAMPLES = 8
_SERIAL = Parallelism(1)


def _BatchDerivatives(system, context, u_index, x, u):
    """``xdot (n, K)`` of ``system`` at the states ``x (n, K)`` and inversion inputs ``u (m, K)``
    (float or AutoDiffXd arrays; time, parameters and other inputs from ``context``): Drake's
    ``BatchEvalTimeDerivatives``, one thread (Python systems hold the GIL), i.e. one
    ``EvalTimeDerivatives`` per sample on a clone of ``context`` with the input fixed afresh
    (what the per-sample loop in Python did, without its overhead)."""
    times = np.full(x.shape[1], context.get_time(), dtype=x.dtype)
    return BatchEvalTimeDerivatives(system, context, times, x, u, u_index, _SERIAL)


def _Distinct(x, u):
    """``(first, inverse)``: the first sample of each distinct one (columns of ``x (n, K)`` and
    ``u (m, K)``, compared bit for bit) and the index of each sample among those; None when no
    sample repeats."""
    xu = np.ascontiguousarray(np.concatenate([x, u]).T, dtype=float)  # (K, n + m)
    keys = xu.view(np.dtype((np.void, xu.dtype.itemsize * xu.shape[1]))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    if first.size == keys.size:
        return None
    return first, inverse.ravel()


def _OncePerDistinct(evaluate, x, u):
    """``evaluate(x, u) -> (F (n, K), A (K, n, n) or None, G (K, n, m))`` with each distinct
    sample (:func:`_Distinct`) evaluated once."""
    distinct = _Distinct(x, u)
    if distinct is None:
        return evaluate(x, u)
    first, inverse = distinct
    F, A, G = evaluate(np.ascontiguousarray(x[:, first]), np.ascontiguousarray(u[:, first]))
    return F[:, inverse], None if A is None else A[inverse], G[inverse]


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
        self.context = _ContextWithInputs(system, context)
        self._u_port = system.get_input_port(self._u_index)
        self._u_port.FixValue(self.context, self._u_port.Eval(self.context))
        self._y_port = system.get_output_port(self._y_index)
        self.has_batch = callable(getattr(system, "CalcTimeDerivativesBatch", None))
        self.has_output_batch = callable(getattr(system, "CalcOutputBatch", None))
        # whether y may read u: only then does an output-only evaluation fix the input
        self._y_reads_u = _ReadsInput(system, self._u_index, self._y_index)
        # A MultibodyPlant's context is costly to copy (its cache entries): a few samples'
        # xdot in a loop here, else on the copy BatchEvalTimeDerivatives makes (the loop in C++)
        self._copy_is_costly = bool(FindMultibodyPlants(system))
        # a shared evaluator (_SharedEvaluator) lets one thread at a time in its scratch context
        self._lock = contextlib.nullcontext()

    def _SetSample(self, x, u):
        """The evaluator's context at the state ``x (n,)`` and inversion input ``u (m,)``."""
        self.context.SetContinuousState(x)  # invalidates the state-dependent caches
        # A fresh fixed value per sample: an edit of the held value in place is not seen by
        # systems that cache what depends on their input (MultibodyPlant).
        self._u_port.FixValue(self.context, u)
        return self.context

    def PerSampleDerivatives(self, x, u):
        """``xdot (n, K)`` through the context.

        One ``EvalTimeDerivatives`` per sample on a copy of the evaluator's own context (time,
        parameters and other input ports as given; Drake's ``BatchEvalTimeDerivatives`` on one
        thread), ignoring the batch hook.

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
        x = np.asarray(x, dtype=float)
        if not x.shape[1]:
            return np.empty_like(x)
        with self._lock:
            return _BatchDerivatives(self.system, self.context, self._u_port.get_index(), x,
                                     np.asarray(u, dtype=float))

    def Derivatives(self, x, u):
        """``xdot (n, K)``: ``CalcTimeDerivativesBatch(x, u)`` if the system has it, else
        :meth:`PerSampleDerivatives`.

        Parameters
        ----------
        x, u : (n, K), (m, K) ndarray
            Continuous states and values of the inversion input port.

        Returns
        -------
        (n, K) ndarray
        """
        if self.has_batch:
            return np.asarray(self.system.CalcTimeDerivativesBatch(x, u), dtype=float)
        return self.PerSampleDerivatives(x, u)

    def Output(self, x, u):
        """``y`` of the inversion output (``CalcOutputBatch`` if present).

        Parameters
        ----------
        x, u : (n, K), (m, K) ndarray
            Continuous states and values of the inversion input port (``u`` is not passed to
            ``CalcOutputBatch``, which takes the states only).

        Returns
        -------
        (size of the output port, K) ndarray
        """
        if self.has_output_batch:
            return np.asarray(self.system.CalcOutputBatch(x), dtype=float)
        return self.Samples(x, u, False, True)[1]

    def Samples(self, x, u, derivatives, output):
        """``(xdot (n, K) or None, y (size of the output port, K) or None)``, each sample once
        through the evaluator's own context, ignoring the batch hooks.

        One loop over the samples: the state set, the inversion input fixed afresh (where
        ``xdot``, or ``y`` through Drake's declared dependencies, reads it), then
        ``EvalTimeDerivatives`` and the output port's ``Eval`` (the values
        :meth:`PerSampleDerivatives` and the port give at the same ``(x, u)``).  ``xdot`` is
        evaluated in this loop only for a system with a MultibodyPlant, whose context costs
        more to copy than the loop in Python does for the few samples of the checks; else by
        :meth:`PerSampleDerivatives` (the loop in C++, on the copy).

        Parameters
        ----------
        x : (n, K) ndarray
            Continuous states.
        u : (m, K) ndarray
            Values of the inversion input port.
        derivatives, output : bool
            Which of the two to evaluate.

        Returns
        -------
        tuple of (n, K) ndarray or None, (size of the output port, K) ndarray or None
        """
        batched = None
        if derivatives and not self._copy_is_costly:
            batched = self.PerSampleDerivatives(x, u)
            derivatives = False
            if not output:
                return batched, None
        # rows of the transposed copies: contiguous (n,) and (m,) arrays for pybind
        xs = np.ascontiguousarray(np.asarray(x, dtype=float).T)
        us = np.ascontiguousarray(np.asarray(u, dtype=float).T)
        K = xs.shape[0]
        xdot = np.empty((K, xs.shape[1])) if derivatives else None
        y = np.empty((K, self._y_port.size())) if output else None
        ctx, port = self.context, self._u_port
        fix = derivatives or self._y_reads_u
        eval_xdot, eval_y = self.system.EvalTimeDerivatives, self._y_port.EvalBasicVector
        with self._lock:
            for k in range(K):
                ctx.SetContinuousState(xs[k])  # invalidates the state-dependent caches
                if fix:
                    # a fresh fixed value per sample: an edit of the held value in place is
                    # not seen by systems that cache what depends on their input
                    port.FixValue(ctx, us[k])
                if derivatives:
                    xdot[k] = eval_xdot(ctx).CopyToVector()
                if output:
                    y[k] = eval_y(ctx).get_value()  # copied out of the cache at once
        xdot, y = (None if a is None else np.ascontiguousarray(a.T) for a in (xdot, y))
        return (batched if batched is not None else xdot), y


def _ReadsInput(system, u_index, y_index):
    """Whether the output ``y_index`` of ``system`` may depend on its input ``u_index``: Drake's
    ``HasDirectFeedthrough`` (from the declared dependencies of the output, else from a symbolic
    evaluation of the system), True when that cannot tell.  A property of the system's
    structure, kept per system object (:func:`_reuse._PerObject`)."""
    def build():
        try:
            with np.errstate(all="ignore"):  # a symbolic evaluation sets spurious flags
                return bool(system.HasDirectFeedthrough(u_index, y_index))
        except (*_FALLBACK_ERRORS, ArithmeticError):
            return True

    return _PerObject(system, ("reads input", int(u_index), int(y_index)), build)


def _SharedEvaluator(system, context, u_port, y_port):
    """The :class:`DrakeEvaluator` of ``system`` at ``context`` that the checks of a result share
    with those of every call at the same context values (:func:`_reuse._Reused`; a context
    without a fingerprint gets a new one).  Shared as it is: it keeps only its scratch context
    (a clone of ``context`` with unset vector inputs at zero), whose state and inversion input
    every evaluation sets afresh, one thread at a time."""
    def build():
        evaluator = DrakeEvaluator(system, context, u_port, y_port)
        evaluator._lock = threading.Lock()
        return evaluator

    return _Reused(system, context, ("evaluator", u_port.get_index(), y_port.get_index()), build,
                   immutable=True)


# --------------------------------------------------------------------------------------------
# caching of compiled functions per model
# --------------------------------------------------------------------------------------------


def _ContextKey(system, context):
    """What the compiled dynamics of ``system`` depends on besides ``(x, u)``: the values of the
    fixed input ports, the numeric parameters of ``context`` and what its subsystems hold that
    compares by value (:func:`_reuse._InnerValues`) (as bytes)."""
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
    inner = _InnerValues(system, context)  # a MultibodyPlant's joint locks, subsystems' inputs
    parts.append(b"?" if inner is None else b"|".join(inner))
    return b"|".join(parts)


def _Cached(obj, key, build):
    """``build()`` cached per ``obj`` and ``key`` (on the object: :func:`_reuse._PerObject`; a
    failure to compile is kept as well and raised again)."""
    return _PerObject(obj, ("compiled", key), build, failures=_FALLBACK_ERRORS)


# --------------------------------------------------------------------------------------------
# mechanical models: M(q), c(q, v) and their derivatives
# --------------------------------------------------------------------------------------------


def _MechanicalMatrices(model):
    """``(n_q, B, C)`` of a MechanicalModel, checked (``ValueError``)."""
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
    return nq, B, C


class _MechanicalTerms:
    """``M``, ``c`` and their derivatives of a MechanicalModel at many samples, by ``fast_path``."""

    def __init__(self, model, nq, B, fast_path):
        self.model = model
        self.num_positions = nq
        self.B = B
        self.fast_path = "none"
        # a MultibodyPlant's equations (directly or through its view)
        self._multibody = isinstance(model, MultibodyMechanics) or (
            isinstance(model, MechanicalView) and isinstance(model.model, MultibodyMechanics))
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
            except _FALLBACK_ERRORS as err:
                self.fast_path = "none"
                if fast_path == "symbolic":
                    raise ValueError(f"fast_path='symbolic' is not available: {err}") from err

    def _Compile(self):
        """Vectorized ``(M, c)`` and ``(M, c, dM/dq, dc/dq, dc/dv)`` from the symbolic model."""
        nq = self.num_positions
        q = MakeVectorVariable(nq, "q")
        v = MakeVectorVariable(nq, "v")
        # numpy ufuncs on Expression objects set spurious floating-point flags: ignore them
        with np.errstate(all="ignore"):
            M = _AsExpressions(self.model.MassMatrix(q))
            c = _AsExpressions(self.model.BiasTerm(q, v))
        if M.size != nq * nq or c.size != nq:
            raise ValueError("MassMatrix/BiasTerm returned the wrong size for symbolic arguments")
        _CheckTreeSize(list(M) + list(c))
        qv = list(q) + list(v)
        values = CompileExpressions(list(M) + list(c), qv)
        dM = Jacobian(M, q)
        dc = Jacobian(c, np.concatenate([q, v]))
        derivs = CompileExpressions(list(M) + list(c) + list(dM.ravel()) + list(dc.ravel()), qv)
        return values, derivs

    def _CheckFastPath(self, what):
        """The fast path equals ``MassMatrix``/``BiasTerm`` at two random states."""
        nq = self.num_positions
        rng = np.random.default_rng(0)
        q = 0.1 * rng.standard_normal((nq, 2))
        v = 0.1 * rng.standard_normal((nq, 2))
        Mb, cb = self.MassBias(q, v)
        if Mb.shape != (2, nq, nq) or cb.shape != (nq, 2):
            raise ValueError(
                f"{what}: MassMatrixBatch must return (n_q, n_q, K) and BiasTermBatch (n_q, K)")
        for k in range(2):
            M = np.asarray(self.model.MassMatrix(q[:, k]), dtype=float)
            c = np.asarray(self.model.BiasTerm(q[:, k], v[:, k]), dtype=float)
            scale = 1.0 + np.abs(M).max() + np.abs(c).max()
            err = max(np.abs(M - Mb[k]).max(), np.abs(c - cb[:, k]).max())
            if err > 1e-9 * scale:
                raise ValueError(f"{what} disagree with MassMatrix/BiasTerm by {err:.3g}")

    def Terms(self, q, v, derivs):
        """``M (nq, nq, K)``, ``c (nq, K)`` and, if ``derivs``, ``dM (nq, nq, nq, K)`` (``dM[a,
        b, j] = dM_ab / dq_j``), ``c_q``, ``c_v`` ``(nq, nq, K)``: float, samples last."""
        if self.fast_path == "symbolic":
            return self._SymbolicTerms(q, v, derivs)
        if self.fast_path == "hooks":
            return self._HookTerms(q, v, derivs)
        # (decided on all the samples, before the repeated ones are left out)
        differences = derivs and self._multibody and q.shape[1] > _FEW_SAMPLES
        distinct = _Distinct(q, v)
        if distinct is not None:  # each distinct sample once (the equilibria of a first guess)
            first, inverse = distinct
            q, v = np.ascontiguousarray(q[:, first]), np.ascontiguousarray(v[:, first])
        out = self._DifferenceTerms(q, v) if differences else self._AutoDiffTerms(q, v, derivs)
        if distinct is None:
            return out
        return tuple(a[..., inverse] for a in out)

    def _SymbolicTerms(self, q, v, derivs):
        """:meth:`Terms` from the compiled functions."""
        nq = self.num_positions
        K = q.shape[1]
        n2 = nq * nq
        out = (self._derivs if derivs else self._values)(np.concatenate([q, v]))
        M = out[:n2].reshape(nq, nq, K)
        c = out[n2 : n2 + nq]
        if not derivs:
            return M, c
        dM = out[n2 + nq : n2 + nq + n2 * nq].reshape(nq, nq, nq, K)
        dc = out[n2 + nq + n2 * nq :].reshape(nq, 2 * nq, K)
        return M, c, dM, dc[:, :nq], dc[:, nq:]

    def _HookTerms(self, q, v, derivs):
        """:meth:`Terms` from the batch hooks (derivatives by central differences)."""
        nq = self.num_positions
        K = q.shape[1]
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
            Mp, cp = self.Terms(q + dq, v, False)
            Mm, cm = self.Terms(q - dq, v, False)
            dM[:, :, j] = (Mp - Mm) / (2.0 * hq[j])
            cq[:, j] = (cp - cm) / (2.0 * hq[j])
            dv = np.zeros_like(v)
            dv[j] = hv[j]
            cvp = np.asarray(self.model.BiasTermBatch(q, v + dv), dtype=float)
            cvm = np.asarray(self.model.BiasTermBatch(q, v - dv), dtype=float)
            cv[:, j] = (cvp - cvm) / (2.0 * hv[j])
        return M, c, dM, cq, cv

    def _AutoDiffTerms(self, q, v, derivs):
        """:meth:`Terms` per sample (AutoDiffXd for the derivatives)."""
        nq = self.num_positions
        K = q.shape[1]
        M = np.empty((nq, nq, K))
        c = np.empty((nq, K))
        if not derivs:
            for k in range(K):
                M[:, :, k] = self.model.MassMatrix(q[:, k])
                c[:, k] = self.model.BiasTerm(q[:, k], v[:, k])
            return M, c
        # Per sample: one AutoDiff evaluation of M and c with 2 nq derivatives; the AutoDiff
        # arguments made, and the results read, for all samples at once.
        grad = np.eye(2 * nq)
        qa = InitializeAutoDiff(np.ascontiguousarray(q.T).reshape(-1, 1),
                                np.tile(grad[:nq], (K, 1))).reshape(K, nq)
        va = InitializeAutoDiff(np.ascontiguousarray(v.T).reshape(-1, 1),
                                np.tile(grad[nq:], (K, 1))).reshape(K, nq)
        Ma = np.empty((K, nq * nq), dtype=object)
        ca = np.empty((K, nq), dtype=object)
        mass, bias = self.model.MassMatrix, self.model.BiasTerm
        for k in range(K):
            Ma[k] = np.asarray(mass(qa[k])).reshape(nq * nq)
            ca[k] = np.asarray(bias(qa[k], va[k])).reshape(nq)
        Ma, ca = Ma.reshape(-1, 1), ca.reshape(-1, 1)
        M = ExtractValue(Ma).reshape(K, nq, nq).transpose(1, 2, 0).copy()
        dM = ExtractGradient(Ma).reshape(K, nq, nq, 2 * nq)[..., :nq].transpose(1, 2, 3, 0).copy()
        c = ExtractValue(ca).reshape(K, nq).T.copy()
        gc = ExtractGradient(ca).reshape(K, nq, 2 * nq)
        cq = gc[:, :, :nq].transpose(1, 2, 0).copy()
        cv = gc[:, :, nq:].transpose(1, 2, 0).copy()
        return M, c, dM, cq, cv

    def _DifferenceTerms(self, q, v):
        """:meth:`Terms` with the derivatives by central differences of the float ``M`` and
        ``c`` per sample: a MultibodyPlant's AutoDiffXd ``M`` and ``c`` cost some 25 float
        evaluations each, these ``1 + 2 n_q`` of ``(M, c)`` and ``2 n_q`` of ``c`` (relative
        errors ~1e-10: truncation ``~ step^2``, round-off ``~ eps / step``)."""
        nq = self.num_positions
        K = q.shape[1]
        M, c = self._AutoDiffTerms(q, v, False)
        dM = np.empty((nq, nq, nq, K))
        cq = np.empty((nq, nq, K))
        cv = np.empty((nq, nq, K))
        bias = self.model.BiasTerm
        for j in range(nq):
            qp, qm = q.copy(), q.copy()
            h = _FD_STEP * (1.0 + np.abs(q[j]))
            qp[j] += h
            qm[j] -= h
            Mp, cp = self._AutoDiffTerms(qp, v, False)
            Mm, cm = self._AutoDiffTerms(qm, v, False)
            span = qp[j] - qm[j]  # the steps as represented
            dM[:, :, j] = (Mp - Mm) / span
            cq[:, j] = (cp - cm) / span
            vp, vm = v.copy(), v.copy()
            h = _FD_STEP * (1.0 + np.abs(v[j]))
            vp[j] += h
            vm[j] -= h
            for k in range(K):
                cv[:, j, k] = ((np.asarray(bias(q[:, k], vp[:, k]), dtype=float)
                                - np.asarray(bias(q[:, k], vm[:, k]), dtype=float))
                               / (vp[j, k] - vm[j, k]))
        return M, c, dM, cq, cv

    def MassBias(self, q, v):
        """``M (K, nq, nq)``, ``c (nq, K)`` (float)."""
        M, c = self.Terms(q, v, False)
        return _KFirst(M), c

    def MassBiasDerivatives(self, q, v):
        """``M``, ``c``, ``dM (K, nq, nq, nq)`` (``dM[k, a, b, j] = dM_ab / dq_j``),
        ``c_q``, ``c_v`` ``(K, nq, nq)``."""
        M, c, dM, cq, cv = self.Terms(q, v, True)
        return (_KFirst(M), c, dM.transpose(3, 0, 1, 2), _KFirst(cq),
                _KFirst(cv))


# --------------------------------------------------------------------------------------------
# Drake systems: F(x, u) = f(x) + g(x) u, G = dF/du, A = dF/dx
# --------------------------------------------------------------------------------------------


class _SystemLinearizer:
    """``F(x, u)``, ``G = dF/du`` and ``A = dF/dx`` of a control-affine Drake system at many
    samples, by ``fast_path`` (other inputs and parameters from ``context``)."""

    def __init__(self, system, context, u_port, y_port, x0, u0, fast_path, view=None):
        self.system = system
        self._view = view
        self.state_size, self.num_inputs = x0.size, u0.size
        self._x0, self._u0 = x0, u0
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
            self._SetupSymbolic(fast_path)
        if self.fast_path == "none":
            self._SetupAutoDiff()
        self._CheckAffineAndFastPath()

    def _SetupSymbolic(self, fast_path):
        """The symbolic fast path, or ``"none"`` when it is not available."""
        system = self.system
        try:
            if IsMechanicalModel(system):
                # M(q) and c(q, v) compiled (cached per model), M^-1 applied numerically per
                # sample: the symbolic xdot of a large model contains the symbolic inverse
                # of M, far too large to differentiate and compile
                nq, B, _ = _MechanicalMatrices(system)
                self._mech = _MechanicalTerms(system, nq, B, "symbolic")
            elif self._view is not None:  # a MultibodyPlant, or a model with a nonlinear output
                view = self._view
                self._mech = _MechanicalTerms(view.model, view.num_positions(),
                                              view.InputMatrix(), "symbolic")
            else:
                key = ("system", self._u_index, _ContextKey(system, self._eval.context))
                self._fg, self._fag = _Cached(system, key, self._Compile)
            self.fast_path = "symbolic"
            self._CheckFastPath()
        except _FALLBACK_ERRORS as err:
            self.fast_path = "none"
            self._mech = None
            if fast_path == "symbolic":
                raise ValueError(f"fast_path='symbolic' is not available: {err}") from err

    def _SetupAutoDiff(self):
        """One AutoDiffXd context of the system (inputs, time and parameters from the float one)."""
        system = self.system
        try:
            self._ad = _AutoDiffSystem(system)  # converted once per system object
        except RuntimeError as err:
            raise ValueError(
                f"system {system.get_name()!r} does not convert to AutoDiffXd ({err}); "
                "implement CalcTimeDerivativesBatch or use a TemplateSystem plant"
            ) from err
        self._ctx_ad = self._ad.CreateDefaultContext()
        FixAllInputsFrom(system, self._eval.context, self._ad, self._ctx_ad)
        self._ctx_ad.SetTimeStateAndParametersFrom(self._eval.context)

    def _Compile(self):
        """Vectorized ``(F, G)`` and ``(F, A, G)`` of ``F(x, u) = f(x) + g(x) u`` from the
        symbolic form of the system (other inputs and parameters from the context)."""
        n, m = self.state_size, self.num_inputs
        sym = self.system.ToSymbolic()
        ctx = sym.CreateDefaultContext()
        FixAllInputsFrom(self.system, self._eval.context, sym, ctx)
        ctx.SetTimeStateAndParametersFrom(self._eval.context)
        x = MakeVectorVariable(n, "x")
        u = MakeVectorVariable(m, "u")
        ctx.SetContinuousState(_AsExpressions(x))
        sym.get_input_port(self._u_index).FixValue(ctx, _AsExpressions(u))
        with np.errstate(all="ignore"):  # spurious floating-point flags of ufuncs on Expression
            F = _AsExpressions(sym.EvalTimeDerivatives(ctx).CopyToVector())
        _CheckTreeSize(F)
        A = Jacobian(F, x)
        G = Jacobian(F, u)
        args = list(x) + list(u)
        fg = CompileExpressions(list(F) + list(G.ravel()), args)
        fag = CompileExpressions(list(F) + list(G.ravel()) + list(A.ravel()), args)
        return fg, fag

    def Linearize(self, x, u, with_x):
        """``F(x, u) (n, K)``, ``A = dF/dx (K, n, n)`` if ``with_x`` (else None) and ``G (K, n,
        m)`` (at ``u`` for the fast paths; see ``SystemReferenceDynamics.Evaluate``)."""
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
            return self._HookLinearize(x, u, with_x)
        return self._ADLinearize(x, u, with_x)

    def Rates(self, x, u):
        """``F(x, u) (n, K)`` alone: the values of :meth:`Linearize` without ``A`` and ``G``
        (the batched solve with ``M`` of a mechanical model the same, ``M^-1 B`` not stored)."""
        if self.fast_path == "symbolic" and self._mech is not None:
            return self._MechanicalLinearize(x, u, False, with_g=False)[0]
        return self.Linearize(x, u, False)[0]

    def _HookLinearize(self, x, u, with_x):
        """:meth:`Linearize` by central differences of ``CalcTimeDerivativesBatch``."""
        n, m = self.state_size, self.num_inputs
        K = x.shape[1]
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

    def _MechanicalLinearize(self, x, u, with_x, with_g=True):
        """``F``, ``A``, ``G`` of ``x = [q, v]``, ``M(q) vdot + c(q, v) = B u`` from the compiled
        model: ``vdot = a = M^-1 (B u - c)``, ``G = [0; M^-1 B]`` (None unless ``with_g``), ``A
        = [[0, I], [-M^-1 (dM/dq . a + c_q), -M^-1 c_v]]``, with one batched solve with ``M`` per
        sample (for ``[a, M^-1 B]`` together: LAPACK rounds ``a`` differently when solved
        alone)."""
        mech = self._mech
        nq, m = mech.num_positions, self.num_inputs
        n = 2 * nq
        K = x.shape[1]
        q, v = x[:nq], x[nq:]
        if with_x:
            M, c, dM, cq, cv = mech.MassBiasDerivatives(q, v)
        else:
            M, c = mech.MassBias(q, v)
        B = mech.B
        rhs = np.concatenate([(_Lin(B, u) - c).T[:, :, None], np.broadcast_to(B, (K, nq, m))], axis=2)
        sol = np.linalg.solve(M, rhs)  # (K, nq, 1 + m): [a, M^-1 B]
        a = sol[:, :, 0].T
        F = np.concatenate([v, a])
        G = None
        if with_g:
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
        """Per-sample AutoDiff: ``F (n, K)``, ``A (K, n, n)`` (or None), ``G (K, n, m)``.

        Without ``A`` (values only), ``F`` and ``G`` come from ``1 + m`` float evaluations per
        sample instead (:meth:`_FloatAffine`).  Samples that repeat (the same ``x`` and ``u``
        bit for bit: the equilibria before and after the move of an initial guess) are
        evaluated once."""
        return _OncePerDistinct(self._FloatAffine if not with_x else self._ADJacobians, x, u)

    def _ADJacobians(self, x, u):
        """``F``, ``A``, ``G`` from one AutoDiffXd evaluation per sample (derivatives along
        ``x`` and ``u``)."""
        n, m = self.state_size, self.num_inputs
        K = x.shape[1]
        nd = n + m
        # The AutoDiff inputs made, and the outputs read, for all samples at once: only the
        # system's own evaluation stays per sample.
        X = InitializeAutoDiff(np.asarray(x, dtype=float).T.reshape(-1, 1),
                               np.tile(np.eye(n, nd), (K, 1))).reshape(K, n)
        U = InitializeAutoDiff(np.asarray(u, dtype=float).T.reshape(-1, 1),
                               np.tile(np.eye(m, nd, n), (K, 1))).reshape(K, m)
        out = _BatchDerivatives(self._ad, self._ctx_ad, self._u_index, X.T, U.T).T  # (K, n)
        flat = np.ascontiguousarray(out).reshape(-1, 1)
        F = ExtractValue(flat).reshape(K, n).T.copy()
        grad = ExtractGradient(flat).reshape(K, n, nd)
        return F, grad[:, :, :n].copy(), grad[:, :, n:].copy()

    def _FloatAffine(self, x, u):
        """``F (n, K)``, None, ``G (K, n, m)`` of a control-affine system from float evaluations
        through the evaluator's context: ``F(x, u)`` and ``F(x, u + s_j e_j)``, ``s_j = 1 +
        |u_j|``, so ``G e_j = (F(x, u + s_j e_j) - F(x, u)) / s_j`` (exact for ``F = f(x) + g(x)
        u`` up to the rounding of ``F``).  The per-sample AutoDiff costs several float
        evaluations of a Python system; the Jacobian ``A`` is then not needed."""
        n, m = self.state_size, self.num_inputs
        K = x.shape[1]
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        s = 1.0 + np.abs(u)  # (m, K)
        # every evaluation at once: the inputs u, u + s_1 e_1, ..., u + s_m e_m at each state
        U = np.repeat(u[:, None, :], m + 1, axis=1)  # (m, m + 1, K)
        for j in range(m):
            U[j, j + 1] += s[j]
        X = np.repeat(x[:, None, :], m + 1, axis=1)
        ev = self._eval
        out = _BatchDerivatives(self.system, ev.context, self._u_index, X.reshape(n, -1),
                                U.reshape(m, -1)).reshape(n, m + 1, K)
        F = out[:, 0].copy()
        G = (out[:, 1:] - out[:, :1]).transpose(2, 0, 1) / s.T[:, None, :]
        return F, None, G

    def _TestPoints(self):
        """Two random states near the start equilibrium and two inputs."""
        n, m = self.state_size, self.num_inputs
        rng = np.random.default_rng(1)
        x = self._x0[:, None] + 0.01 * rng.standard_normal((n, 2)) * (1.0 + np.abs(self._x0))[:, None]
        # inside the effort limits of a MultibodyPlant's actuators (saturation is not affinity)
        s = ProbeScales(self.system, self.system.get_input_port(self._u_index), self._u0)
        u = self._u0[:, None] + s[:, None] * rng.standard_normal((m, 2))
        return x, u

    def _CheckFastPath(self):
        """The fast path equals the Drake system at two states."""
        x, u = self._TestPoints()
        ref = self._eval.PerSampleDerivatives(x, u)
        what = ("CalcTimeDerivativesBatch" if self.fast_path == "hooks"
                else "the compiled symbolic dynamics")
        fast = self.Linearize(x, u, False)[0]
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
