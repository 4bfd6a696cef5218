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
user window, :class:`~drake_stableinv.exceptions.PreviewWindowError` is raised).

Samples (:mod:`drake_stableinv.inversion.adaptive`): without a ``time_step`` the grid is
error-controlled (:mod:`drake_stableinv.inversion.mesh`: estimated errors of ``(x_d, u_d)``
below ``tolerance``), and for ``"sweep"`` the tails are in closed form where the reference rests
(:mod:`drake_stableinv.inversion.tails`: the decaying solution of the zero dynamics linearized at
the equilibrium, from where its nonlinear part is below the tolerance), so only the part around
the move is collocated.  With a ``time_step`` (or ``mesh="uniform"``) each smooth segment of the
window is divided uniformly (default ``h = 0.1 / max(2 pi / (tf - t0), |lambda|)`` over the
eigenvalues of the zero dynamics at both equilibria: the error of Hermite-Simpson collocation
grows like ``(h |lambda|)^4``) and the whole window is collocated.

Finally the Drake system itself checks the result (:mod:`drake_stableinv.inversion.assembly`): its
dynamics at ``(x_d, u_d)`` against the derivative of ``x_d`` (on the closed-form tails too), and its
output against ``y_d``.  No NaN is ever returned.  Hard moves can be solved by continuation in the
amplitude of the move (:class:`ScaledReference`, :mod:`drake_stableinv.inversion.continuation`) or
in its duration (a previous inverse as the initial guess).  The options are those of
:class:`~drake_stableinv.inversion.options.NonlinearOptions`.
"""

import math
import time as _time

import numpy as np

from drake_stableinv.exceptions import (
    NotHyperbolicError,
    PreviewWindowError,
    RelativeDegreeError,
)
from drake_stableinv.inversion._reuse import _ReusedSetup
from drake_stableinv.inversion.adaptive import (
    _SolveOn,
    _SolveWithTails,
    _TimeStep,
    _WindowError,
)
from drake_stableinv.inversion.analysis import _NotHyperbolic
from drake_stableinv.inversion.assembly import _Assemble
from drake_stableinv.inversion.construction import MakeReferenceDynamics
from drake_stableinv.inversion.continuation import (
    ScaledReference,
    _CheckEnd,
    _CheckGuess,
    _CheckSplit,
    _Equilibrium,
    _Problem,
)
from drake_stableinv.inversion.equilibria import _FindEquilibrium, _Rates, _RestStack
from drake_stableinv.inversion.linear import _CheckRestToRest
from drake_stableinv.inversion.newton import _Fmt, _Monitor
from drake_stableinv.inversion.result import StableInverseResult
from drake_stableinv.inversion.spectral_result import _ComputeHP
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from drake_stableinv.inversion.tradeoff import _PreviewZeros, _ToleranceTable
from drake_stableinv.trajectories import _EndJumps

__all__ = ["ComputeNonlinearStableInverse", "ScaledReference"]

# --------------------------------------------------------------------------------------------
# the problem: reference dynamics, feedback, the two equilibria
# --------------------------------------------------------------------------------------------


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
        ``info`` holds ``reference_dynamics``, ``fast_path``, ``time_step``, ``mesh``, ``tails``,
        ``collocated_window``, ``solve_window``, ``preview_time``, ``preview_zeros``,
        ``tolerance_table``, ``decay``, ``continuation_steps``, ``iterations_per_step``,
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
    if options.discretization == "hp":  # Legendre-Gauss-Lobatto hp collocation (spectral.py)
        return _ComputeHP(system, context, u_port, y_port, problem, report, (t_a, t_b), preview,
                          start)
    tails = None
    if options.exact_tails:
        sol, tails, (t_a, t_b), decay = _SolveWithTails(problem, t_a, t_b)
    else:
        sol, decay = _SolveOnLongEnoughWindow(problem, t_a, t_b)
    result = _Assemble(system, context, u_port, y_port, problem, sol, report, tails, (t_a, t_b))
    result.iterations = sol.iterations
    result.history = sol.history
    mesh = sol.mesh
    colloc = (float(sol.grid.times[sol.ia]), float(sol.grid.times[sol.ib]))
    result.info.update({
        "reference_dynamics": problem.rd.name,
        "fast_path": problem.rd.fast_path,
        "time_step": mesh["time_step"] if mesh["kind"] == "uniform" else mesh["max_step"],
        "mesh": mesh,
        "collocated_window": colloc,
        "preview_time": (float(preview[0]), float(preview[1])),
        "preview_zeros": _PreviewZeros(problem),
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
    if tails is None:
        result.info["tails"] = {"kind": "collocated"}
    result.info["tolerance_table"] = _ToleranceTable(problem, sol, tails)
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
    context_msg = f"method {options.method!r}"

    def build():  # what depends on the system, the context and the ends of the move only
        rd = MakeReferenceDynamics(system, report, context, u_port, y_port,
                                   options.reference_dynamics_request, options.fast_path)
        _CheckRestToRest(ref, rd.max_order)
        _MakeFeedback(options.feedback, lin.x0, rd.state_size, rd.num_inputs)  # its errors first
        start, monitor = _StartEquilibrium(rd, ref, report, options.decoupling_tolerance)
        C_s = SplitBoundaryRows(start.ev.zdot_z[0], "unstable")
        end = _EndEquilibrium(rd, ref, start, lin, monitor, context_msg)
        return rd, start, monitor, C_s, end

    rd, start, monitor, C_s, end = _ReusedSetup(
        system, context, u_port, y_port, report, options.reference_dynamics_request,
        options.fast_path, ref.y0, ref.yf, options.decoupling_tolerance, build)
    _CheckRestToRest(ref, rd.max_order)
    gamma, fb_info = _MakeFeedback(options.feedback, lin.x0, rd.state_size, rd.num_inputs)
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
    _CheckSplit(start, ev_b, context, NotHyperbolicError)
    return _Equilibrium(z_b, ev_b, eig_b, lam_ub, mu_sb)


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
        # u_d jumps at an end of the move without preview there: one step at rest beyond it (the
        # value held outside the window is then the equilibrium input, not the limit inside)
        jump_0, jump_f = _EndJumps(ref, problem.rd.relative_degree)
        if (T_pre == 0 and jump_0) or (T_post == 0 and jump_f):
            h = _TimeStep(problem)
            t_a = ref.t0 - h if T_pre == 0 and jump_0 else t_a
            t_b = ref.tf + h if T_post == 0 and jump_f else t_b
    return (t_a, t_b), (T_pre, T_post)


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


def _SolveOnLongEnoughWindow(problem, t_a, t_b):
    """Solve on ``[t_a, t_b]`` (collocated tails); a default window on which the inverse has not
    decayed to the tolerance is lengthened (at most 5 windows in all).  Returns ``(solution,
    decay)``."""
    opts, lin = problem.options, problem.lin
    tolerance = opts.tolerance
    for _attempt in range(5):
        sol = _SolveOn(problem, _SolveWindow(problem, t_a, t_b), (t_a, t_b))
        it, ia, ib = sol.it, sol.ia, sol.ib
        x = it.nodes.x[:, ia : ib + 1]
        u = it.nodes.u[:, ia : ib + 1].copy()
        u[:, -1] = it.left.u[:, ib]
        dev_a, dev_b = _Decay(x, u, lin.x0, sol.x_b, lin.u0, sol.u_b)
        if dev_a <= tolerance and dev_b <= tolerance:
            return sol, (dev_a, dev_b)
        new_a, new_b = _LongerWindow(problem, t_a, t_b, dev_a, dev_b)
        if opts.window is not None or not opts.extend_window:
            raise _WindowError(tolerance, (t_a, t_b), (dev_a, dev_b), (new_a, new_b))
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
