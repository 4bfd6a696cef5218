"""Nonlinear stable inversion: minimum-energy exact tracking (Sec. 3.2) and the iterated sweep
(Appendix A), the ``"min_energy"`` and ``"sweep"`` methods of
:func:`drake_stableinv.ComputeStableInverse`.

Both methods solve the two-point boundary-value problem (2.29)-(2.30) of the reference dynamics

    zdot = Phi(Y_d(t), z),      u_d = U(Y_d(t), z),      x_d = X(Y_d(t), z)

(:mod:`drake_stableinv.inversion.reference_dynamics`), on a window ``[t_a, t_b]``, by Newton
iterations (:mod:`drake_stableinv.inversion.newton`) on the exact nonlinear residual of one and the
same discretization, Hermite-Simpson collocation (:mod:`drake_stableinv.inversion.collocation`), so
where both apply they converge to the same ``(x_d, u_d)``, returned as cubic-Hermite
``PiecewisePolynomial`` with the exact derivatives at the nodes:

- ``"sweep"`` (Appendix A): the boundary conditions are (A.6)-(A.9), ``z(t_a) - z_eq,a`` in the
  unstable subspace of the zero dynamics at the start equilibrium and ``z(t_b) - z_eq,b`` in the
  stable subspace at the end equilibrium (:mod:`drake_stableinv.inversion.equilibria`), each from
  its own ordered real Schur split; each Newton step is one banded solve
  (:mod:`drake_stableinv.inversion.sweep`).
- ``"min_energy"`` (Sec. 3.2): no boundary conditions; among all solutions on a solve window
  ``[T_a, T_b]`` the iteration picks the one that minimizes ``sum_k w_k |nu_k - nu_ref,k|^2``
  (``nu = u``, or ``u - gamma(x)`` with a pre-stabilizing feedback, Sec. 4.1 Approach I), i.e. the
  discretized (OCP I) / (OCD) (3.41)-(3.42), by Gauss-Newton (SQP) steps, each an O(N) banded
  null-space solve (:mod:`drake_stableinv.inversion.min_energy`).  ``nu_ref`` is the equilibrium
  input ``nu`` of the start equilibrium before the middle of the move and of the end equilibrium
  after it (for the thesis's systems, which rest at ``x = 0, u = 0`` at both ends, this is
  ``|u|^2`` itself).  The finite window adds boundary layers (Lemmas 1-2: ``u* = u_d`` only away
  from the window ends): the stable modes are wrong at ``T_a`` and decay forward at the slowest
  stable rate of the start equilibrium, the unstable ones at ``T_b``, decaying backward.  The solve
  window is therefore longer than the returned one, ``T_a = t0 - ln(1/tol) / min(lambda_u,
  |lambda_s|)`` at the start equilibrium (and the mirror image at the end), so that on the
  returned window the boundary layers are below ``tolerance``; it is recorded as
  ``info["solve_window"]``.

The default (returned) window is ``[t0 - ln(1/tol)/min Re(lambda_u), tf + ln(1/tol)/min
|Re(lambda_s)|]`` with the rates of the zero dynamics at the start and at the end equilibrium; the
result is checked to have decayed to ``tolerance`` at both ends (the window is lengthened, or, for a
user window, :class:`~drake_stableinv.exceptions.PreviewWindowError` is raised).  The default
sample step is ``h = 0.1 / max(2 pi / (tf - t0), |lambda|)`` over the eigenvalues ``lambda`` of the
zero dynamics at both equilibria: the error of Hermite-Simpson collocation grows like ``(h
|lambda|)^4``.  Finally the Drake system itself checks the result: its dynamics at ``(x_d, u_d)``
against the derivative of ``x_d``, and its output against ``y_d``.  No NaN is ever returned.  Hard
moves can be solved by continuation in the amplitude of the move (:class:`ScaledReference`) or in
its duration (a previous inverse as the initial guess).  The options are those of
:class:`~drake_stableinv.inversion.options.NonlinearOptions`.
"""

import math
import time as _time
from dataclasses import dataclass

import numpy as np

from drake_stableinv._limits import CheckSampleBudget, CheckStepResolution
from drake_stableinv.exceptions import (
    ConvergenceError,
    PreviewWindowError,
    RelativeDegreeError,
)
from drake_stableinv.inversion.analysis import _NotHyperbolic
from drake_stableinv.inversion.collocation import (
    _Blend,
    _Evaluate,
    _Grid,
    _Iterate,
    _MakeGrid,
    _TrapezoidWeights,
)
from drake_stableinv.inversion.equilibria import _FindEquilibrium, _Rates, _RestStack
from drake_stableinv.inversion.evaluation import DrakeEvaluator
from drake_stableinv.inversion.linear import _CheckRestToRest
from drake_stableinv.inversion.newton import _Cost, _Fmt, _Monitor, _Newton, _RaiseDecoupling
from drake_stableinv.inversion.options import NonlinearOptions
from drake_stableinv.inversion.reference_dynamics import (
    MakeReferenceDynamics,
    ReferenceDynamics,
    ReferenceEvaluation,
)
from drake_stableinv.inversion.result import StableInverseResult, _HermiteFromSamples
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from drake_stableinv.inversion.verification import VerifySystemInverse
from drake_stableinv.trajectories import Reference

__all__ = ["ComputeNonlinearStableInverse", "ScaledReference"]

#: Default sample step: ``_STEP_FACTOR / max(2 pi / (tf - t0), |eigenvalues of the zero dynamics|)``.
_STEP_FACTOR = 0.1


class ScaledReference(Reference):
    """The move ``y0 + s (y_d(t) - y0)`` of amplitude ``s`` (for continuation).

    Parameters
    ----------
    ref : Reference
    s : float
        Amplitude factor.
    """

    def __init__(self, ref: Reference, s: float):
        self._ref = ref
        self._s = float(s)
        self.t0, self.tf = ref.t0, ref.tf
        self.y0 = np.asarray(ref.y0, dtype=float)
        self.yf = self.y0 + self._s * (np.asarray(ref.yf, dtype=float) - self.y0)
        self.polynomial_degree = ref.polynomial_degree
        self.profile = getattr(ref, "profile", "scaled")

    def breaks(self):
        """Times [s] where the reference may lose smoothness: those of the unscaled reference
        (scaling the amplitude does not move them)."""
        return self._ref.breaks()

    def _inner_derivatives(self, t, order):
        D = np.array(self._ref._inner_derivatives(t, order), dtype=float)
        D[0] = self.y0[:, None] + self._s * (D[0] - self.y0[:, None])
        D[1:] *= self._s
        return D


# --------------------------------------------------------------------------------------------
# the problem: reference dynamics, feedback, the two equilibria
# --------------------------------------------------------------------------------------------


@dataclass
class _Equilibrium:
    """An equilibrium ``z`` of the reference dynamics at rest and its zero dynamics."""

    z: np.ndarray
    ev: ReferenceEvaluation  # with Jacobians
    eig: np.ndarray  # eigenvalues of the zero dynamics
    lam_u: float  # slowest unstable rate (inf: none)
    mu_s: float  # slowest stable rate |Re| (inf: none)


@dataclass
class _Problem:
    """What every window and continuation step shares."""

    options: NonlinearOptions
    ref: Reference
    rd: ReferenceDynamics
    lin: object  # the Linearization at the start equilibrium
    gamma: object  # None or (gamma(x), gamma_x(x))
    fb_info: dict | None
    monitor: _Monitor
    C_s: np.ndarray  # boundary rows at the start (A.6)-(A.7)
    start: _Equilibrium
    end: _Equilibrium  # of the full move
    context: str  # for messages


@dataclass
class _Solution:
    """The converged iterate on one window and what the iterations recorded."""

    grid: _Grid
    it: _Iterate
    iterations: int
    history: list
    defects: list
    per_step: list
    x_b: np.ndarray  # the end equilibrium
    u_b: np.ndarray
    ia: int  # the returned window is grid.times[ia : ib + 1]
    ib: int


def ComputeNonlinearStableInverse(system, ref, *, report, u_port, y_port, context,
                                  options) -> StableInverseResult:
    """Nonlinear stable inverse by ``options.method`` (``"min_energy"`` or ``"sweep"``); see the
    module docstring for the algorithms.

    :func:`drake_stableinv.ComputeStableInverse` calls it for these methods (its arguments and
    keyword options collected in ``options``).

    Parameters
    ----------
    system : pydrake.systems.framework.System
        Continuous-time system, control-affine in the inversion input (``xdot = f(x) + g(x) u``).
        Besides the reference dynamics built from it, its own ``CalcTimeDerivatives`` and output
        port check the result: a relative dynamics residual above 1e-6 or ``max |y - y_d|`` above
        1e-6 times the scale of the move is a ``ValueError``.
    ref : Reference
        The reference output ``y_d`` (:class:`~drake_stableinv.trajectories.Reference`), a
        rest-to-rest move on ``[t0, tf]``: its derivatives of order ``1 .. max(r) - 1`` must vanish
        at ``t0`` and ``tf``, and ``ref.y0`` must be the output at the start equilibrium.
    report : ZeroDynamicsReport
        Zero dynamics of the linearization at ``context``; it must be hyperbolic
        (``NotHyperbolicError`` otherwise) and its relative degree must be that of the reference
        dynamics.
    u_port, y_port : InputPort, OutputPort
        The inversion input ``u`` (``m`` components) and output ``y`` (``m`` components).
    context : Context or None
        The start equilibrium: state ``x_eq,a``, input ``u_eq,a`` and the values of any other
        input ports (``None``: the default context, unconnected inputs zero).  It must be an
        equilibrium (``|xdot| <= 1e-8`` relative), else ``ValueError``.
    options : NonlinearOptions
        The method, tolerance, window, time step and options
        (:class:`~drake_stableinv.inversion.options.NonlinearOptions`).

    Returns
    -------
    StableInverseResult
        ``info`` holds ``reference_dynamics``, ``fast_path``, ``time_step``, ``solve_window``,
        ``preview_time``, ``decay``, ``continuation_steps``, ``iterations_per_step``,
        ``defect_history``, ``collocation_defect``, ``output_residual``, ``start_equilibrium`` /
        ``end_equilibrium`` (``x``, ``u``), ``end_zero_dynamics_eigenvalues``,
        ``min_decoupling_ratio``, ``feedback``, ``nu_d`` and ``initial_guess``.

    Raises
    ------
    NotHyperbolicError
        The zero dynamics has eigenvalues on the imaginary axis at the start or the end
        equilibrium.
    RelativeDegreeError
        The decoupling matrix is singular at the start equilibrium or becomes singular along
        the move (see ``decoupling_tolerance``), or the reference dynamics has another relative
        degree than the linearization.
    PreviewWindowError
        The inverse has not decayed to ``tolerance`` at the ends of a user window (or with
        ``extend_window=False``); the exception holds the window needed.
    ConvergenceError
        No end equilibrium found, or the iteration failed (singular linear problem, failed line
        search, divergence, ``max_iterations`` reached) with every continuation tried; it holds
        the time and state where the iteration failed.
    ValueError
        A bad option or argument, a context that is not an equilibrium or whose output is not
        ``ref.y0``, a reference not at rest at its ends, or a reference dynamics that disagrees
        with the system.
    """
    start = _time.perf_counter()
    problem = _Setup(system, ref, report, u_port, y_port, context, options)
    (t_a, t_b), preview = _ReturnedWindow(problem)
    time_step = _TimeStep(problem)
    CheckStepResolution(time_step, np.concatenate([problem.start.eig, problem.end.eig]))
    sol, decay = _SolveOnLongEnoughWindow(problem, t_a, t_b, time_step)
    result = _Assemble(system, context, u_port, y_port, problem, sol, report)
    result.iterations = sol.iterations
    result.history = sol.history
    result.info.update({
        "reference_dynamics": problem.rd.name,
        "fast_path": problem.rd.fast_path,
        "time_step": float(time_step),
        "preview_time": (float(preview[0]), float(preview[1])),
        "feedback": problem.fb_info,
        "start_equilibrium": {"x": problem.lin.x0.tolist(), "u": problem.lin.u0.tolist()},
        "end_zero_dynamics_eigenvalues": [[float(v.real), float(v.imag)] for v in
                                          np.sort_complex(problem.end.eig)],
        "solve_window": (float(sol.grid.times[0]), float(sol.grid.times[-1])),
        "decay": (float(decay[0]), float(decay[1])),
        "continuation_steps": len(sol.per_step),
        "iterations_per_step": sol.per_step,
        "defect_history": sol.defects,
        "end_equilibrium": {"x": sol.x_b.tolist(), "u": sol.u_b.tolist()},
        "initial_guess": None if options.initial_guess is None else [
            float(options.initial_guess.reference.t0), float(options.initial_guess.reference.tf)],
    })
    _, smallest = problem.monitor.Decoupling(sol.it, sol.grid)
    result.info["min_decoupling_ratio"] = float(smallest)
    result.runtime_s = _time.perf_counter() - start
    return result


def _Setup(system, ref, report, u_port, y_port, context, options):
    """Check the start, build the reference dynamics, the feedback and both equilibria."""
    if options.initial_guess is not None:
        _CheckGuess(options.initial_guess, system.num_continuous_states())
    _CheckStart(report, ref)
    lin = report.linearization
    rd = MakeReferenceDynamics(system, report, context, u_port, y_port,
                               options.reference_dynamics_kind, options.fast_path)
    _CheckRestToRest(ref, rd.max_order)
    gamma, fb_info = _MakeFeedback(options.feedback, lin.x0, rd.state_size, rd.num_inputs)
    context_msg = f"method {options.method!r}"
    start, monitor = _StartEquilibrium(rd, ref, report, options.decoupling_tolerance)
    C_s = SplitBoundaryRows(start.ev.zdot_z[0], "unstable")
    end = _EndEquilibrium(rd, ref, start, lin, monitor, context_msg)
    return _Problem(options, ref, rd, lin, gamma, fb_info, monitor, C_s, start, end, context_msg)


def _CheckStart(report, ref):
    """The start is a hyperbolic equilibrium whose output is ``ref.y0``."""
    lin = report.linearization
    if not report.is_hyperbolic:
        bad = report.imaginary_axis_eigenvalues
        raise _NotHyperbolic(" at the start equilibrium", bad, " (thesis Assumption 3)")
    if np.linalg.norm(lin.f0) > 1e-8 * max(1.0, np.linalg.norm(lin.A @ lin.x0) + 1.0):
        raise ValueError(
            f"context is not an equilibrium: |xdot| = {np.linalg.norm(lin.f0):.3g}. The move must "
            "start at rest; set the context's state and input (e.g. the input that balances "
            "gravity) to an equilibrium")
    scale_y = max(1.0, float(np.max(np.abs(ref.y0))))
    if np.max(np.abs(ref.y0 - lin.y0)) > 1e-9 * scale_y:
        raise ValueError(
            f"y_d starts at {ref.y0.tolist()} but the output at the start equilibrium (context) is "
            f"{lin.y0.tolist()}; start the move where the system rests")


def _StartEquilibrium(rd, ref, report, decoupling_tolerance):
    """The start equilibrium (from the context), checked against the linearization, and the
    monitor of the decoupling matrix relative to its value there."""
    lin = report.linearization
    z_a = rd.Coordinates(lin.x0[:, None])[:, 0]
    ev_a = rd.Evaluate(_RestStack(rd, ref.y0), z_a[:, None], jacobian=True,
                       u_guess=lin.u0[:, None])
    u_err = float(np.abs(ev_a.u[:, 0] - lin.u0).max())
    if u_err > 1e-7 * (1.0 + float(np.abs(lin.u0).max())) or not np.all(np.isfinite(ev_a.zdot)):
        raise ValueError(
            f"the {rd.name} reference dynamics disagrees with the system at the start equilibrium: "
            f"it needs u = {_Fmt(ev_a.u[:, 0])} to hold it, the context's input is "
            f"{_Fmt(lin.u0)} (do the model's MassMatrix/BiasTerm/InputMatrix match its dynamics?)")
    eig_a, lam_ua, mu_sa, _ = _Rates(ev_a.zdot_z[0])
    if rd.num_states and report.eigenvalues.size == rd.num_states:
        dist = max(float(np.min(np.abs(report.eigenvalues - e))) for e in eig_a)
        if dist > 1e-6 * max(1.0, float(np.abs(report.eigenvalues).max())):
            raise ValueError(
                f"the {rd.name} reference dynamics has zero-dynamics eigenvalues "
                f"{np.round(eig_a, 6).tolist()} at the start equilibrium, the linearization of the "
                f"system {np.round(report.eigenvalues, 6).tolist()}: the model's methods disagree "
                "with its dynamics")
    sigma0 = float(ev_a.sigma[0])
    sign0 = float(ev_a.det_sign[0])
    if not sigma0 > 0:
        raise RelativeDegreeError("the decoupling matrix is singular at the start equilibrium")
    return (_Equilibrium(z_a, ev_a, eig_a, lam_ua, mu_sa),
            _Monitor(sigma0, sign0, decoupling_tolerance))


def _EndEquilibrium(rd, ref, start, lin, monitor, context):
    """The end equilibrium of the full move (the windows are set from it), checked."""
    z_b, ev_b = _FindEquilibrium(rd, ref.yf, ref.y0, start.z, lin.u0, context)
    _CheckEnd(ev_b, monitor, ref, context, rd, start.z, z_b)
    eig_b, lam_ub, mu_sb, bad_b = _Rates(ev_b.zdot_z[0])
    if bad_b.size:
        raise _NotHyperbolic(f" at the end equilibrium (y = {_Fmt(ref.yf)})", bad_b)
    return _Equilibrium(z_b, ev_b, eig_b, lam_ub, mu_sb)


def _CheckEnd(ev_b, monitor, ref, context, rd, z_a, z_b):
    """The end equilibrium must have a regular decoupling matrix of the start's sign; if not,
    name the first singular point along the move (on the initial guess)."""
    ratio = float(ev_b.sigma[0]) / monitor.sigma0
    flipped = bool(ev_b.det_sign[0] != monitor.sign0)
    if ratio >= monitor.tol and not flipped:
        return
    times = np.linspace(ref.t0, ref.tf, 2001)
    ev = rd.Evaluate(ref.Derivatives(times, rd.max_order), _Blend(times, ref, z_a, z_b))
    bad = ~(ev.sigma / monitor.sigma0 >= monitor.tol) | (ev.det_sign != monitor.sign0)
    if np.any(bad):
        k = int(np.argmax(bad))
        if k > 0 and ev.sigma[k - 1] < ev.sigma[k]:
            k -= 1  # the sample nearer to the singular point
        _RaiseDecoupling((float(times[k]), ev.x[:, k].copy(), float(ev.sigma[k] / monitor.sigma0),
                          bool(np.any(ev.det_sign[: k + 2] != monitor.sign0))), context)
    _RaiseDecoupling((float(ref.tf), ev_b.x[:, 0].copy(), ratio, flipped),
                     context + " (at the end equilibrium)")


def _MakeFeedback(feedback, x_eq, n, m):
    """``((gamma, gamma_x), info)`` of the ``feedback`` option, or ``(None, None)``."""
    if feedback is None:
        return None, None
    if callable(feedback):
        def gamma(x):
            return np.column_stack([np.asarray(feedback(x[:, k]), dtype=float).reshape(m)
                                    for k in range(x.shape[1])])

        def gamma_x(x):
            K = x.shape[1]
            out = np.empty((K, m, n))
            for j in range(n):
                hx = 1e-6 * (1.0 + np.abs(x[j]))
                dx = np.zeros_like(x)
                dx[j] = hx
                out[:, :, j] = ((gamma(x + dx) - gamma(x - dx)) / (2 * hx)).T
            return out

        return (gamma, gamma_x), {"kind": "callable"}
    Kfb = np.asarray(feedback, dtype=float)
    if Kfb.shape != (m, n):
        raise ValueError(f"feedback: a gain K must have shape (m, n) = ({m}, {n}), got {Kfb.shape}")
    if not np.all(np.isfinite(Kfb)):
        raise ValueError("feedback: the gain must be finite")

    def gamma(x):
        return -Kfb @ (x - x_eq[:, None])

    def gamma_x(x):
        return np.broadcast_to(-Kfb, (x.shape[1], m, n))

    return (gamma, gamma_x), {"kind": "gain", "K": Kfb.tolist()}


# --------------------------------------------------------------------------------------------
# windows and time step
# --------------------------------------------------------------------------------------------


def _Preview(problem):
    """``(ln(1/tolerance), T_pre, T_post)``: the default preview times before and after the move."""
    L = math.log(1.0 / problem.options.tolerance)
    lam_ua, mu_sb = problem.start.lam_u, problem.end.mu_s
    T_pre = L / lam_ua if np.isfinite(lam_ua) else 0.0
    T_post = L / mu_sb if np.isfinite(mu_sb) else 0.0
    return L, T_pre, T_post


def _ReturnedWindow(problem):
    """``((t_a, t_b), (T_pre, T_post))``: the user's window (checked) or the default one."""
    ref, window = problem.ref, problem.options.window
    _, T_pre, T_post = _Preview(problem)
    if window is not None:
        t_a, t_b = float(window[0]), float(window[1])
        if not (np.isfinite(t_a) and np.isfinite(t_b)) or t_a > ref.t0 or t_b < ref.tf:
            raise ValueError(f"window {window} must contain the move [t0, tf] = [{ref.t0}, {ref.tf}]")
    else:
        t_a, t_b = ref.t0 - T_pre, ref.tf + T_post
    return (t_a, t_b), (T_pre, T_post)


def _TimeStep(problem):
    """The ``time_step`` option, or its default (module docstring)."""
    ref, time_step = problem.ref, problem.options.time_step
    speeds = [2.0 * np.pi / (ref.tf - ref.t0)]
    if problem.rd.num_states:
        speeds += [float(np.abs(problem.start.eig).max()), float(np.abs(problem.end.eig).max())]
    if time_step is None:
        # Hermite-Simpson: the error grows like (h * speed)^4, the cost like 1 / h
        time_step = min(_STEP_FACTOR / max(speeds), (ref.tf - ref.t0) / 50.0)
    if not (np.isfinite(time_step) and time_step > 0):
        raise ValueError(f"time_step must be positive, got {time_step}")
    return time_step


def _SolveWindow(problem, t_a, t_b):
    """``(T_a, T_b)``: the window of the iterations (longer than the returned one for
    ``"min_energy"``, whose boundary layers must decay before ``[t_a, t_b]``)."""
    opts, ref = problem.options, problem.ref
    if opts.method == "sweep":
        return t_a, t_b
    solve_window = opts.solve_window
    if solve_window is not None:
        Ta, Tb = float(solve_window[0]), float(solve_window[1])
        if Ta > t_a or Tb < t_b:
            raise ValueError(f"solve_window {solve_window} must contain the window "
                             f"[{t_a}, {t_b}]")
        return Ta, Tb
    # boundary layers: stable modes at T_a (none without stable zeros), unstable ones at T_b
    L, T_pre, T_post = _Preview(problem)
    Lm = L + math.log(1000.0)
    lam_ua, mu_sa = problem.start.lam_u, problem.start.mu_s
    lam_ub, mu_sb = problem.end.lam_u, problem.end.mu_s
    pre = Lm / min(lam_ua, mu_sa) if np.isfinite(mu_sa) else T_pre
    post = Lm / min(mu_sb, lam_ub) if np.isfinite(lam_ub) else T_post
    return min(t_a, ref.t0 - pre), max(t_b, ref.tf + post)


def _SolveOnLongEnoughWindow(problem, t_a, t_b, time_step):
    """Solve on ``[t_a, t_b]``; a default window on which the inverse has not decayed to the
    tolerance is lengthened (at most 5 windows in all).  Returns ``(solution, decay)``."""
    opts, lin = problem.options, problem.lin
    tolerance = opts.tolerance
    for _attempt in range(5):
        sol = _SolveAttempt(problem, t_a, t_b, time_step)
        it, ia, ib = sol.it, sol.ia, sol.ib
        x = it.nodes.x[:, ia : ib + 1]
        u = it.nodes.u[:, ia : ib + 1].copy()
        u[:, -1] = it.left.u[:, ib]
        dev_a, dev_b = _Decay(x, u, lin.x0, sol.x_b, lin.u0, sol.u_b)
        if dev_a <= tolerance and dev_b <= tolerance:
            return sol, (dev_a, dev_b)
        new_a, new_b = _LongerWindow(problem, t_a, t_b, dev_a, dev_b)
        if opts.window is not None or not opts.extend_window:
            raise PreviewWindowError(
                f"the stable inverse has not decayed to the tolerance {tolerance:g} at the window "
                f"ends: relative deviation {dev_a:.3g} at t_a = {t_a:g} s and {dev_b:.3g} at "
                f"t_b = {t_b:g} s. A window of at least [{new_a:.6g}, {new_b:.6g}] s is needed",
                (new_a, new_b))
        t_a, t_b = new_a, new_b
    raise PreviewWindowError("could not find a window long enough", (t_a, t_b))  # pragma: no cover


def _Decay(x, u, x_a, x_b, u_a, u_b):
    """Relative deviations of ``(x, u)`` from the start and end equilibria at the window ends."""
    dx = x - x_a[:, None]
    sx = max(float(np.abs(dx).max()), float(np.abs(x_b - x_a).max()), 1e-300)
    su = max(float(np.abs(u - u[:, :1]).max()), float(np.abs(u - u[:, -1:]).max()), 1e-300)
    dev_a = max(float(np.abs(x[:, 0] - x_a).max()) / sx, float(np.abs(u[:, 0] - u_a).max()) / su)
    dev_b = max(float(np.abs(x[:, -1] - x_b).max()) / sx, float(np.abs(u[:, -1] - u_b).max()) / su)
    return dev_a, dev_b


def _LongerWindow(problem, t_a, t_b, dev_a, dev_b):
    """The window lengthened on the sides that have not decayed (``extend_window``)."""
    tolerance, ref = problem.options.tolerance, problem.ref
    lam_ua, mu_sb = problem.start.lam_u, problem.end.mu_s
    new_a, new_b = t_a, t_b
    if dev_a > tolerance and np.isfinite(lam_ua):
        new_a = t_a - 1.2 * math.log(dev_a / tolerance) / lam_ua - 0.05 * (ref.t0 - t_a)
    if dev_b > tolerance and np.isfinite(mu_sb):
        new_b = t_b + 1.2 * math.log(dev_b / tolerance) / mu_sb + 0.05 * (t_b - ref.tf)
    return new_a, new_b


# --------------------------------------------------------------------------------------------
# one window: continuation in the amplitude, Newton at each step
# --------------------------------------------------------------------------------------------


def _SolveAttempt(problem, t_a, t_b, time_step):
    """Solve on one window, with the numbers of continuation steps of the options in turn."""
    opts = problem.options
    Ta, Tb = _SolveWindow(problem, t_a, t_b)
    CheckSampleBudget((Ta, Tb), problem.ref.breaks(), time_step, _BytesPerSample(problem.rd),
                      step_given=opts.time_step is not None, window_given=opts.window is not None,
                      move=(problem.ref.t0, problem.ref.tf))
    guess = None
    if opts.initial_guess is not None:
        guess = _GuessMap(opts.initial_guess, problem.rd, problem.ref, (t_a, t_b))
    steps_list = opts.continuation_steps
    last_err = None
    for steps in steps_list:
        try:
            return _SolveWithContinuation(problem, (Ta, Tb), (t_a, t_b), time_step, steps, guess)
        except ConvergenceError as err:
            last_err = err
    tried = "" if len(steps_list) == 1 else f" (also tried {steps_list[1:]} continuation steps)"
    raise ConvergenceError(str(last_err) + tried, history=last_err.history,
                           time=last_err.time, state=last_err.state) from last_err


def _BytesPerSample(rd):
    """Estimated memory per sample [bytes] of a nonlinear inverse: the collocation's nodes and
    midpoints with their Jacobians, the banded Newton matrices and the result's trajectories
    (about 9 kB for 10 states and 1 input, measured)."""
    n, m = rd.state_size, rd.num_inputs
    return 800.0 * (n + m) + 24.0 * n * n


def _SolveWithContinuation(problem, solve_win, ret_win, time_step, steps, guess=None):
    """The moves of amplitude ``j / steps``, ``j = 1 .. steps``, each from the previous one."""
    rd, ref = problem.rd, problem.ref
    t_a, t_b = ret_win
    extra = np.array([t_a, t_b]) if problem.options.method == "min_energy" else np.zeros(0)
    iterations, history, defects, per_step = 0, [], [], []
    z = z_last = None
    z_b, y_b, u_b = problem.start.z, ref.y0, problem.lin.u0
    for j in range(1, steps + 1):
        s = j / steps
        ref_s = ref if j == steps else ScaledReference(ref, s)
        grid = _MakeGrid(ref_s, solve_win, extra, time_step, rd.max_order)
        if j == steps:  # the end equilibrium of the full move, found (and checked) before
            z_b, ev_b = problem.end.z, problem.end.ev
        else:
            z_prev = z_b
            z_b, ev_b = _FindEquilibrium(rd, ref_s.yf, y_b, z_b, u_b, problem.context)
            y_b = ref_s.yf
            _CheckEnd(ev_b, problem.monitor, ref_s, problem.context, rd, z_prev, z_b)
        u_b = ev_b.u[:, 0]
        x_b = ev_b.x[:, 0]
        z, z_last = _StartingIterate(problem, grid, z, z_last, z_b, guess)
        it, k, hist, dfs = _SolveStep(problem, grid, z, ev_b, z_b, x_b, u_b, j, steps)
        z = it.z
        iterations += k
        history += hist
        defects += dfs
        per_step.append(k)
    ia = int(np.searchsorted(grid.times, t_a - 1e-12 * max(1.0, abs(t_a))))
    ib = int(np.searchsorted(grid.times, t_b + 1e-12 * max(1.0, abs(t_b)))) - 1
    return _Solution(grid, it, iterations, history, defects, per_step, x_b, u_b, ia, ib)


def _StartingIterate(problem, grid, z, z_last, z_b, guess):
    """``(z, z_last)``: the warm start, the blend of the equilibria (first step) or the secant
    prediction from the last two solutions."""
    if z is None and guess is not None:
        return guess(grid.times), z_last  # warm start (steps == 1)
    if z is None:
        z_a = problem.start.z
        z = _Blend(grid.times, problem.ref, z_a, z_b)
        return z, np.repeat(z_a[:, None], z.shape[1], axis=1)  # the solution for s = 0
    pred = 2.0 * z - z_last  # secant predictor in the amplitude
    if problem.monitor.Bad(_Evaluate(problem.rd, grid, pred, False), grid):
        pred = z  # the secant overshoots into a singular region: restart from the last solution
    return pred, z


def _SolveStep(problem, grid, z, ev_b, z_b, x_b, u_b, j, steps):
    """Newton on one continuation step: ``(iterate, iterations, history, defects)``."""
    rd, opts = problem.rd, problem.options
    C_u = SplitBoundaryRows(ev_b.zdot_z[0], "stable")
    cost = None
    if opts.method == "sweep":
        bc = (problem.C_s, problem.start.z, C_u, z_b)
    else:
        bc = (problem.C_s, C_u)  # only to parameterize the boundary layers (min_energy.py)
        cost = _MinEnergyCost(problem, grid, x_b, u_b)
    if rd.num_states == 0:
        return _Evaluate(rd, grid, z, True), 0, [], []
    # intermediate continuation steps need not be solved to the final tolerance
    tol_j = opts.tolerance if j == steps else max(opts.tolerance, 1e-4)
    context = problem.context + (f" (continuation step {j}/{steps})" if steps > 1 else "")
    return _Newton(opts.method, rd, grid, z, z_ref=problem.start.z, bc=bc, cost=cost, tol=tol_j,
                   max_iterations=opts.max_iterations, monitor=problem.monitor, context=context)


def _MinEnergyCost(problem, grid, x_b, u_b):
    """The cost of ``"min_energy"`` on ``grid``, normalized (the weights only scale it)."""
    lin, gamma, ref = problem.lin, problem.gamma, problem.ref
    w = _TrapezoidWeights(grid)
    x_a = lin.x0
    nu_a = lin.u0 if gamma is None else lin.u0 - gamma[0](x_a[:, None])[:, 0]
    nu_b = u_b if gamma is None else u_b - gamma[0](x_b[:, None])[:, 0]
    t_mid = 0.5 * (ref.t0 + ref.tf)
    nu_ref = np.where(grid.times[None, :] < t_mid, nu_a[:, None], nu_b[:, None])
    u_scale = max(float(np.abs(nu_b - nu_a).max()), 1e-3 * (1.0 + float(np.abs(nu_a).max())))
    w = w / ((grid.times[-1] - grid.times[0]) * u_scale**2)
    return _Cost(w, nu_ref, gamma, problem.rd.StateJacobian())


# --------------------------------------------------------------------------------------------
# the result and its independent checks
# --------------------------------------------------------------------------------------------


def _Assemble(system, context, u_port, y_port, problem, sol, report):
    """The result on the returned window, checked through the Drake system."""
    rd, grid, it = problem.rd, sol.grid, sol.it
    sl = slice(sol.ia, sol.ib + 1)
    times = grid.times[sl]
    x = it.nodes.x[:, sl]
    uR = it.nodes.u[:, sl]
    uL = it.left.u[:, sl]
    u = uR.copy()
    u[:, -1] = uL[:, -1]
    xdR, udR = _SampleRates(rd, it.nodes, grid.Yn, sl)
    xdL, udL = _SampleRates(rd, it.left, grid.YL, sl)
    segs = sorted({sol.ia, sol.ib} | {s for s in grid.seg if sol.ia <= s <= sol.ib})
    segs = [s - sol.ia for s in segs]
    x_d = _Hermite(times, segs, x, x, xdR, xdL)
    u_d = _Hermite(times, segs, uR, uL, udR, udL)
    info = {"nu_d": None}
    gamma = problem.gamma
    if gamma is not None:
        gR = gamma[0](x)
        gx = gamma[1](x)
        nuR, nuL = uR - gR, uL - gR
        nudR = udR - np.einsum("kab,bk->ak", gx, xdR)
        nudL = udL - np.einsum("kab,bk->ak", gx, xdL)
        info["nu_d"] = _Hermite(times, segs, nuR, nuL, nudR, nudL)
    dyn, y_res = _IndependentChecks(system, context, u_port, y_port, problem, grid, it, sl,
                                    x, uR, xdR)
    info["collocation_defect"] = float(np.abs(it.D).max()) if it.D.size else 0.0
    info["output_residual"] = y_res
    return VerifySystemInverse(StableInverseResult(
        u_d=u_d,
        x_d=x_d,
        window=(float(times[0]), float(times[-1])),
        method=problem.options.method,
        iterations=0,
        history=[],
        residual=dyn,
        times=times.copy(),
        x_samples=x.copy(),
        u_samples=u,
        reference=problem.ref,
        zero_dynamics=report,
        info=info,
    ), system, context, u_port, y_port, problem.options.tolerance)


def _SampleRates(rd, ev, Y, sl):
    """``(xdot, udot)`` at the samples ``sl`` of an evaluation ``ev`` at the stack ``Y``."""
    p, m = rd.max_order, rd.num_inputs
    Yd = Y[1:, :, sl]  # orders 1..p+1 in slots 0..p
    K = Yd.shape[2]
    xdot = rd.StateRate(Yd, ev.zdot[:, sl])
    flat = Yd.reshape((p + 1) * m, K)
    udot = (np.einsum("kab,bk->ak", ev.u_Y[sl], flat)
            + np.einsum("kab,bk->ak", ev.u_z[sl], ev.zdot[:, sl]))
    return xdot, udot


def _Hermite(times, segs, values_r, values_l, dR, dL):
    """The cubic-Hermite trajectory of right / left values and derivatives, one piece per smooth
    segment (``segs``: indices of its boundaries)."""
    pieces = []
    for a, b in zip(segs[:-1], segs[1:], strict=True):
        v = values_r[:, a : b + 1].copy()
        v[:, -1] = values_l[:, b]
        pieces.append((times[a : b + 1], v, dL[:, a : b + 1], dR[:, a : b + 1]))
    return _HermiteFromSamples(pieces)


def _IndependentChecks(system, context, u_port, y_port, problem, grid, it, sl, x, uR, xdR):
    """``(dynamics residual, output residual)`` through the Drake system on (a subsample of) the
    nodes: its xdot at ``(x_d, u_d)`` against the derivative of ``x_d``, its output against
    ``y_d``; a ``ValueError`` where they disagree."""
    rd, ref, p = problem.rd, problem.ref, problem.rd.max_order
    K = x.shape[1]
    checker = DrakeEvaluator(system, context, u_port, y_port)
    sub = np.unique(np.linspace(0, K - 1, min(K, 64)).astype(int))
    idx = np.arange(K) if checker.has_batch else sub
    fx = checker.Derivatives(x[:, idx], uR[:, idx])
    xdot_scale = max(float(np.abs(xdR).max()), 1e-300)
    dyn = float(np.abs(fx - xdR[:, idx]).max()) / xdot_scale
    idy = np.arange(K) if checker.has_output_batch else sub
    y = checker.Output(x[:, idy], uR[:, idy])
    y_res = float(np.abs(y - grid.Yn[0][:, sl][:, idy]).max())
    y_scale = 1.0 + float(np.abs(ref.yf - ref.y0).max()) + float(np.abs(ref.y0).max())
    if y_res > 1e-6 * y_scale:
        raise ValueError(
            f"the {rd.name} reference dynamics does not reproduce the system's output: max |y - "
            f"y_d| = {y_res:.3g} on the inverse. "
            + ("The 'system' construction needs outputs whose first r_i - 1 derivatives are linear "
               "in the state (e.g. y = C q of a mechanical system)" if rd.name == "system" else
               "Does OutputMatrix() match the output port?"))
    cons = max(float(np.max(it.nodes.consistency)), float(np.max(it.mid.consistency)))
    if cons > 1e-6 * (1.0 + float(np.abs(grid.Yn[1 : p + 1]).max())):
        raise ValueError(
            "the output derivatives y_i^(k), k < r_i, are not linear in the state along the inverse "
            f"(residual {cons:.3g}); the 'system' reference dynamics does not apply. Use a "
            "MechanicalModel (reference_dynamics='mechanical') or a hand-made ReferenceDynamics")
    if dyn > 1e-6:
        raise ValueError(
            f"the {rd.name} reference dynamics disagrees with the system's dynamics along the "
            f"inverse (relative residual {dyn:.3g})")
    return dyn, y_res


# --------------------------------------------------------------------------------------------
# warm start (initial_guess)
# --------------------------------------------------------------------------------------------


def _CheckGuess(guess, n):
    """The ``initial_guess`` fits a system of ``n`` states (``ValueError`` naming it)."""
    times = np.asarray(guess.times, dtype=float)
    x = np.asarray(guess.x_samples, dtype=float)
    if times.ndim != 1 or times.size < 2 or x.shape != (n, times.size):
        raise ValueError(
            f"initial_guess has x_samples of shape {np.shape(guess.x_samples)} and "
            f"{np.size(guess.times)} sample times; the system has {n} states, so (n, N) = "
            f"({n}, N) with N >= 2 sample times is needed (a result of another system?)")
    if not (np.all(np.isfinite(times)) and np.all(np.isfinite(x)) and np.all(np.diff(times) > 0)):
        raise ValueError("initial_guess has non-finite samples or non-increasing sample times")
    ref = guess.reference
    t0, tf = getattr(ref, "t0", None), getattr(ref, "tf", None)
    if t0 is None or tf is None or not (np.isfinite(t0) and np.isfinite(tf) and tf > t0):
        raise ValueError("initial_guess must have a reference with a move [t0, tf], tf > t0")


def _GuessMap(guess, rd, ref, ret_win):
    """``times -> z``: the internal coordinates of the previous inverse ``guess`` at the times
    mapped affinely (move onto move, tails onto tails, clamped to its window)."""
    o0, of = float(guess.reference.t0), float(guess.reference.tf)
    w0, w1 = float(guess.times[0]), float(guess.times[-1])
    t_a, t_b = ret_win
    t0, tf = ref.t0, ref.tf

    def mapped(t):
        s = o0 + (t - t0) * ((of - o0) / (tf - t0))
        pre, post = t < t0, t > tf
        if t0 > t_a:
            s = np.where(pre, w0 + (t - t_a) * ((o0 - w0) / (t0 - t_a)), s)
        if t_b > tf:
            s = np.where(post, of + (t - tf) * ((w1 - of) / (t_b - tf)), s)
        return np.clip(s, w0, w1)

    def z_of(times):
        s = mapped(np.asarray(times, dtype=float))
        x = np.asarray(guess.x_d.vector_values(s), dtype=float)
        return rd.Coordinates(x)

    return z_of
