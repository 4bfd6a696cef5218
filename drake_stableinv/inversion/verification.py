"""An inverse that checks itself: an a-posteriori error estimate from between the nodes.

Every :class:`~drake_stableinv.inversion.result.StableInverseResult` is checked here before it is
returned.  The check does not use the method's own nodes or collocation points: it evaluates the
returned trajectories ``x_d``, ``u_d`` (the cubic-Hermite ``PiecewisePolynomial``s a user replays;
those a nonlinear inverse has not built yet from their samples, to the same bits:
``result._LazyHermite``) at the two Gauss-Legendre points ``t_k + (1/2 -+ sqrt(3)/6) h_k`` of
every step ``[t_k, t_k+1]`` and measures there

- the **dynamics defect** of each step, ``rho_k = x_d(t_k+1) - x_d(t_k) - h_k/2 (f(tau_1) +
  f(tau_2))`` with ``f = xdot`` of the model at ``(x_d(tau), u_d(tau))``: the Gauss rule
  integrates ``xdot_d - f`` over the step (exactly for the cubic ``x_d``), and because the node
  values are the right limits, a jump of ``x_d`` at a node (a reference not smooth enough for the
  relative degree) enters the step before it in full;
- the **output residual** ``y(x_d(tau), u_d(tau)) - y_d(tau)``.

The estimate (dimensionless, :attr:`InverseVerification.error_estimate`) is the larger of

- ``max_i sum_k |rho_k,i| / S_i``: the drift the defects add up to if nothing damps them
  (no cancellation between steps), relative to the range ``S_i`` of each state component over the
  window (floored at ``1e-6`` of the largest range), and
- ``max |y - y_d| / S_y`` over the check points, relative to the largest range ``S_y`` of the
  reference's components (floored at ``1e-12 (1 + |y0|)``).

A step of the Hermite-Simpson collocation (nonlinear methods) or of the exact discretization with
Hermite interpolation (linear method) has a defect of order ``h^5``, so the estimate falls like
``h^4``; it is an upper estimate of the relative output error of the open-loop replay of ``u_d``
through the plant, by a factor that does not depend on the step
(``benchmarks/bench_verification.py`` measures it, and the check's cost).  Too coarse a
``time_step``, a reference whose derivatives jump below the relative degree or an output that is
not what the method assumes make it of order one.

The model is the one the method inverts: for ``method="linear"`` the linearization at the start
equilibrium (exact for ``LinearSystem`` / ``AffineSystem``); for the nonlinear methods the Drake
system itself, through its batch hook or its compiled symbolic dynamics (checked against
``CalcTimeDerivatives`` when built, :mod:`~drake_stableinv.inversion.evaluation`), else one
``CalcTimeDerivatives`` per check point, and its output port (its ``CalcOutputBatch``, else
``OutputMatrix()`` of a MechanicalModel at every check point plus the output port itself at up to
:data:`_PORT_SAMPLES_MECHANICAL` check points and where each state component is largest and
smallest, else the port at up to :data:`_PORT_SAMPLES`: the steps with the largest defects and a
uniform spread).

The estimate must not exceed :func:`ErrorBound` of the tolerance; otherwise
:class:`~drake_stableinv.exceptions.AccuracyError` is raised with the worst time, the estimate,
the bound and a time step that would meet it.
"""

import functools
import math
import time as _time
from dataclasses import dataclass, fields

import numpy as np

from drake_stableinv.exceptions import AccuracyError
from drake_stableinv.inversion.result import _StepValues

__all__ = ["InverseVerification", "ErrorBound", "VerifyLinearInverse", "VerifySystemInverse"]

#: The two Gauss-Legendre points of a step, as fractions of it.
_GAUSS = (0.5 - math.sqrt(3.0) / 6.0, 0.5 + math.sqrt(3.0) / 6.0)
#: At most this many check points go through the output port one at a time (no batch hook).
_PORT_SAMPLES = 256
#: The same for a MechanicalModel, whose ``OutputMatrix() q`` is checked at every check point:
#: the port then only confirms that it computes ``C q``, at the worst and a spread of steps and
#: where each state component is extreme (2 n points more).
_PORT_SAMPLES_MECHANICAL = 32
#: Relative floor of a state component's range (components that barely move).
_STATE_FLOOR = 1e-6
#: The estimate may exceed the tolerance by this factor (see :func:`ErrorBound`).
_BOUND_FACTOR = 1e3


def ErrorBound(tolerance: float) -> float:
    """The largest error estimate a result of ``tolerance`` may have: ``1000 * tolerance``.

    The tolerance is the relative decay of the inverse at the window ends and the convergence
    tolerance of the nonlinear iterations; the discretization error is set by the time step, and
    the estimate is an upper one.  The factor leaves room for the default time steps (and the
    coarser ones the chapters choose), while a result whose estimate exceeds ``1000 *
    tolerance``, i.e. whose error is hundreds of times what the tolerance asks for, is refused.

    Parameters
    ----------
    tolerance : float
        In ``(0, 1)``.

    Returns
    -------
    float
    """
    return _BOUND_FACTOR * float(tolerance)


@dataclass(frozen=True)
class InverseVerification:
    """The a-posteriori check of one inverse (``result.info["verification"]`` as a dict).

    Attributes
    ----------
    error_estimate : float
        ``max(dynamics_defect, output_residual)`` (dimensionless; module docstring).
    dynamics_defect : float
        ``max_i sum_k |rho_k,i| / S_i``.
    output_residual : float
        ``max |y - y_d| / S_y`` at the check points.
    worst_time : float
        Middle [s] of the step with the largest relative defect.
    worst_state : int
        State component of that defect.
    bound : float
        :func:`ErrorBound` of the tolerance.
    check_points : int
        Gauss points evaluated (two per step).
    model : str
        What evaluated ``f`` and ``y`` (e.g. ``"linearization"``, ``"system (symbolic)"``).
    runtime_s : float
        Wall time of the check [s].
    """

    error_estimate: float
    dynamics_defect: float
    output_residual: float
    worst_time: float
    worst_state: int
    bound: float
    check_points: int
    model: str
    runtime_s: float

    def to_dict(self) -> dict:
        """The fields as a JSON-ready dict."""
        return {name: getattr(self, name) for name in _FIELDS}


#: The field names of :class:`InverseVerification`, in order (its flat ``asdict``).
_FIELDS = tuple(f.name for f in fields(InverseVerification))


def _CheckPoints(times):
    """``(tau (2 (N-1),), h (N-1,))``: the Gauss points of every step, step by step."""
    h = np.diff(times)
    tau = (times[:-1, None] + h[:, None] * np.array(_GAUSS)[None, :]).ravel()
    return tau, h


def _Defects(result, tau, h, xdot):
    """``rho (n, N-1)``: the dynamics defect of every step from ``xdot`` at the Gauss points."""
    f = xdot.reshape(xdot.shape[0], h.size, 2)
    x = np.asarray(result.x_samples, dtype=float)
    return np.diff(x, axis=1) - 0.5 * h[None, :] * (f[:, :, 0] + f[:, :, 1])


def _StateScale(result):
    """``S (n,)``: total variation of each state component over the nodes, floored."""
    x = np.asarray(result.x_samples, dtype=float)
    S = np.abs(np.diff(x, axis=1)).sum(axis=1)
    top = float(S.max()) if S.size else 0.0
    return np.maximum(S, max(_STATE_FLOOR * top, 1e-300))


def _OutputScale(ref, y_d):
    """``S_y``: the largest range of the reference's components, floored."""
    spread = float(np.max(y_d.max(axis=1) - y_d.min(axis=1))) if y_d.size else 0.0
    move = float(np.max(np.abs(np.asarray(ref.yf) - np.asarray(ref.y0))))
    floor = 1e-12 * (1.0 + float(np.max(np.abs(ref.y0))))
    return max(spread, move, floor)


def _RelativeDefects(result, tau, h, xdot):
    """``|rho| / S (n, N-1)``: the defects of :func:`_Defects` relative to :func:`_StateScale`."""
    return np.abs(_Defects(result, tau, h, xdot)) / _StateScale(result)[:, None]


def _Finish(result, tau, h, xdot, y_err, model, tolerance, tic, rel=None):
    """Assemble the :class:`InverseVerification`, store it on ``result``, raise if too large
    (``rel``: :func:`_RelativeDefects` when the caller has them)."""
    if rel is None:
        rel = _RelativeDefects(result, tau, h, xdot)
    drift = rel.sum(axis=1)
    dyn = float(drift.max()) if drift.size else 0.0
    if rel.size:
        i, k = np.unravel_index(int(np.argmax(rel)), rel.shape)
    else:
        i, k = 0, 0
    t = np.asarray(result.times, dtype=float)
    worst_time = float(t[k] + 0.5 * h[k]) if h.size else float(t[0])
    out = float(y_err)
    estimate = max(dyn, out)
    if not np.isfinite(estimate):
        estimate = math.inf
    bound = ErrorBound(tolerance)
    check = InverseVerification(
        error_estimate=estimate, dynamics_defect=dyn, output_residual=out,
        worst_time=worst_time, worst_state=int(i), bound=bound, check_points=int(tau.size),
        model=model, runtime_s=_time.perf_counter() - tic)
    result.error_estimate = estimate
    result.info["verification"] = check.to_dict()
    if not estimate <= bound:
        raise AccuracyError(_Message(result, check, h), estimate, bound, worst_time,
                            _SuggestedStep(result, h, estimate, bound))
    return result


def _SuggestedStep(result, h, estimate, bound):
    """A time step [s] that would bring the estimate below ``bound`` (it falls like ``h^4``), or
    None when the estimate does not come from the step (a jump: no step helps)."""
    if not (np.isfinite(estimate) and h.size):
        return None
    step = float(result.info.get("time_step", float(np.max(h))))
    factor = (0.5 * bound / estimate) ** 0.25
    if not factor > 1e-3:
        return None
    ref = result.reference
    # an h^4 extrapolation from a step longer than the move itself is too optimistic
    return min(step * factor, float(ref.tf - ref.t0) / 50.0)


def _JumpAt(result, time, h):
    """``(break time, order, size)`` of a jump of ``y_d^(k)``, ``k`` below the relative degree, at
    a break of the reference within two steps of ``time``; None if there is none."""
    ref = result.reference
    r = getattr(result.zero_dynamics, "relative_degree", None)
    if not r or not h.size:
        return None
    order = max(int(v) for v in r) - 1
    width = 2.0 * float(np.max(h))
    near = [float(b) for b in np.unique(ref.breaks()) if abs(float(b) - time) <= width]
    if not near:
        return None
    T = max(float(ref.tf - ref.t0), 1e-300)
    amp = max(float(np.max(np.abs(np.asarray(ref.yf) - np.asarray(ref.y0)))), 1e-300)
    for b in near:
        delta = 1e-9 * max(1.0, abs(b), T)
        D = np.asarray(ref.Derivatives(np.array([b - delta, b + delta]), order), dtype=float)
        for k in range(order + 1):
            jump = float(np.max(np.abs(D[k, :, 1] - D[k, :, 0])))
            if jump > 1e-6 * amp / T**k:
                return b, k, jump
    return None


def _Message(result, check, h):
    """The message of the :class:`AccuracyError`."""
    what = ("the output residual y(x_d, u_d) - y_d" if check.output_residual >= check.dynamics_defect
            else f"the dynamics defect of state {check.worst_state}")
    head = (f"the inverse is not accurate: its a-posteriori error estimate "
            f"{check.error_estimate:.3g} (from {what}, evaluated between the samples through the "
            f"{check.model}) exceeds {check.bound:.3g} = 1000 x the tolerance")
    jump = _JumpAt(result, check.worst_time, h)
    if jump is not None:
        b, k, size = jump
        return (f"{head}: y_d^({k}) jumps by {size:.3g} at t = {b:.6g} s, where the error is; "
                f"exact tracking with relative degree "
                f"{max(result.zero_dynamics.relative_degree)} needs y_d and its derivatives up to "
                f"order {max(result.zero_dynamics.relative_degree) - 1} continuous (no time step "
                "cures this: smooth the reference)")
    step = _SuggestedStep(result, h, check.error_estimate, check.bound)
    now = float(result.info.get("time_step", float(h.max()) if h.size else 0.0))
    hint = (f"a time_step of about {step:.3g} s (now {now:.3g} s) or a larger tolerance would "
            "meet it" if step is not None else "smooth the reference or check the model")
    return f"{head}; the worst step is near t = {check.worst_time:.6g} s: {hint}"


def VerifyLinearInverse(result, lin, tolerance):
    """Check ``result`` against the linearization it inverts; return it (``method="linear"``).

    Parameters
    ----------
    result : StableInverseResult
        Its ``error_estimate`` and ``info["verification"]`` are set.
    lin : Linearization
        ``xdot = A (x - x0) + B (u - u0) + f0``, ``y = C (x - x0) + D (u - u0) + y0``.
    tolerance : float
        The inverse's tolerance (the bound is :func:`ErrorBound` of it).

    Returns
    -------
    StableInverseResult
        ``result`` itself.

    Raises
    ------
    AccuracyError
        The estimate exceeds the bound.
    """
    tic = _time.perf_counter()
    tau, h = _CheckPoints(np.asarray(result.times, dtype=float))
    dx = result.x_d.vector_values(tau) - lin.x0[:, None]
    du = result.u_d.vector_values(tau) - lin.u0[:, None]
    xdot = lin.A @ dx + lin.B @ du + lin.f0[:, None]
    y = lin.C @ dx + lin.D @ du + lin.y0[:, None]
    y_d = np.asarray(result.reference.value(tau), dtype=float)
    y_err = float(np.max(np.abs(y - y_d))) / _OutputScale(result.reference, y_d) if tau.size else 0.0
    return _Finish(result, tau, h, xdot, y_err, "linearization", tolerance, tic)


def VerifySystemInverse(result, system, context, u_port, y_port, tolerance, view=None):
    """Check ``result`` through the Drake system itself; return it (nonlinear methods).

    Parameters
    ----------
    result : StableInverseResult
        Its ``error_estimate`` and ``info["verification"]`` are set.
    system : System
        The inverted system (continuous state, control-affine in ``u_port``).
    context : Context or None
        Other inputs and parameters (as given to the inverse).
    u_port, y_port : InputPort, OutputPort
    tolerance : float
    view : MechanicalView, optional
        The mechanical structure the inverse used for a system that is not a MechanicalModel (a
        ``MultibodyPlant`` in a Diagram): its compiled ``M``, ``c`` give the dynamics at the check
        points (as a symbolic system's compiled program does; a view's ``M``, ``c`` agree with the
        system's own derivatives to rounding, checked when the view is made and again by the
        result's checks at nodes through the system), and a linear output ``C q + d`` is
        compared at every check point, the port one sample at a time at a few of them.

    Returns
    -------
    StableInverseResult
        ``result`` itself.

    Raises
    ------
    AccuracyError
        The estimate exceeds the bound.
    """
    from drake_stableinv.inversion._reuse import _ReusedLinearizer
    from drake_stableinv.inversion.evaluation import _SharedEvaluator, _SystemLinearizer
    from drake_stableinv.inversion.mechanical import IsMechanicalModel

    tic = _time.perf_counter()
    tau, h = _CheckPoints(np.asarray(result.times, dtype=float))
    x, u = _StepValues(result, ("x_d", "u_d"), tau)  # = x_d, u_d.vector_values(tau), exactly
    evaluator = _SharedEvaluator(system, context, u_port, y_port)
    model = "system"
    xdot = None
    if not evaluator.has_batch:
        try:
            x0, u0 = result.x_samples[:, 0], result.u_samples[:, 0]
            fast = _ReusedLinearizer(system, context, u_port, y_port, x0, u0, lambda: (
                _SystemLinearizer(system, context, u_port, y_port, x0, u0, "auto", view=view)),
                view=view)
        except (ValueError, RuntimeError, TypeError):
            fast = None
        if fast is not None and fast.fast_path != "none":
            xdot = fast.Rates(x, u)
            model = f"system ({fast.fast_path})"
    if xdot is None:
        xdot = evaluator.Derivatives(x, u)
        model = "system (batch hook)" if evaluator.has_batch else "system (per sample)"
    y_d = np.asarray(result.reference.value(tau), dtype=float)
    scale = _OutputScale(result.reference, y_d)
    y_err = 0.0
    rel = None
    if tau.size:
        if evaluator.has_output_batch:
            y_err = float(np.max(np.abs(evaluator.Output(x, u) - y_d)))
        else:
            limit = _PORT_SAMPLES
            C = d = None
            if IsMechanicalModel(system):
                C = np.asarray(system.OutputMatrix(), dtype=float)
                d = np.zeros(C.shape[0])
            elif view is not None and view.linear_output:
                C, d = np.asarray(view.OutputMatrix(), float), np.asarray(view.OutputOffset(), float)
            if C is not None and C.shape[0] == y_d.shape[0] and C.shape[1] <= x.shape[0]:
                y_err = float(np.max(np.abs(C @ x[: C.shape[1]] + d[:, None] - y_d)))
                limit = _PORT_SAMPLES_MECHANICAL
            rel = _RelativeDefects(result, tau, h, xdot)
            idx = _PortSamples(rel, tau.size, limit,
                               x if limit == _PORT_SAMPLES_MECHANICAL else None)
            y = evaluator.Output(x[:, idx], u[:, idx])
            y_err = max(y_err, float(np.max(np.abs(y - y_d[:, idx]))))
        y_err /= scale
    return _Finish(result, tau, h, xdot, y_err, model, tolerance, tic, rel)


def _PortSamples(rel, num_points, limit=_PORT_SAMPLES, x=None):
    """Indices of the check points evaluated through the output port one at a time: both Gauss
    points of the steps with the largest relative defects (``rel``: :func:`_RelativeDefects`)
    and of a uniform spread of steps, at most ``limit`` points, and with the states ``x (n,
    num_points)`` the points where each state component is largest and smallest (where a smooth
    function of the state that the output matrix misses peaks)."""
    steps = rel.shape[1]
    if 2 * steps <= limit:
        return np.arange(num_points)
    chosen = np.zeros(steps, dtype=bool)
    chosen[np.argsort(rel.max(axis=0))[-limit // 4 :]] = True  # the worst steps
    chosen[_Spread(steps, limit // 4)] = True
    points = np.zeros(num_points, dtype=bool)
    points[0::2] = chosen  # both Gauss points of each chosen step
    points[1::2] = chosen
    if x is not None and x.size:
        points[np.argmax(x, axis=1)] = True
        points[np.argmin(x, axis=1)] = True
    return np.flatnonzero(points)  # increasing, each once


@functools.lru_cache(maxsize=64)
def _Spread(steps, count):
    """``count`` step indices spread uniformly over ``steps`` (read-only)."""
    out = np.linspace(0, steps - 1, count).astype(int)
    out.flags.writeable = False
    return out
