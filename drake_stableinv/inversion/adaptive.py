"""The grids of the nonlinear inverses and the solve with closed-form tails.

:func:`_SolveOn` solves the collocated reference dynamics on a window: on a uniform grid (a
``time_step``, or ``mesh="uniform"`` with the default step of :func:`_TimeStep`), or on an
error-controlled one (:mod:`drake_stableinv.inversion.mesh`): the first grid from the excited time
scales, solved with continuation in the amplitude (:mod:`drake_stableinv.inversion.continuation`),
then remeshed from the error estimates and solved again from the interpolated solution (one Newton
solve of a few iterations each) until the estimated relative error is below the tolerance.

:func:`_SolveWithTails` (``tails="exact"``) collocates only around the move
(:mod:`drake_stableinv.inversion.tails`): first ``[t0, tf]`` alone, with the boundary conditions
(A.6)-(A.9) at its ends; then, where the remainder of the linearization along the closed-form
continuation is not below the tolerance, the collocated span is lengthened to the junctions it
predicts and solved again from the previous solution continued by the closed form, until the
junction criterion holds at both ends.  The window ends are checked on the closed form.
"""

import numpy as np

from drake_stableinv._limits import CheckSampleBudget, CheckStepResolution
from drake_stableinv.exceptions import ConvergenceError, PreviewWindowError
from drake_stableinv.inversion.collocation import _GridOn, _MakeGrid
from drake_stableinv.inversion.continuation import (
    _GuessMap,
    _Indices,
    _Solution,
    _SolveAttempt,
    _SolveStep,
    _StableRows,
)
from drake_stableinv.inversion.mesh import (
    _Errors,
    _InitialFactor,
    _InitialTimes,
    _InterpolateZ,
    _PriorDensity,
    _Remesh,
    _Scales,
)
from drake_stableinv.inversion.tails import (
    _DecayedDistance,
    _Deviation,
    _JunctionDistance,
    _MakeTail,
)

__all__ = []

#: Default uniform step: ``_STEP_FACTOR / max(2 pi / (tf - t0), |eigenvalues of the zero dynamics|)``.
_STEP_FACTOR = 0.1
#: A component's excursion is floored at this fraction of the largest (:func:`_TailScales`).
_COMPONENT_FLOOR = 1e-6
#: Remeshing passes of an error-controlled grid (after the first solve).
_MAX_PASSES = 6
#: The density of the first grid on a lengthened span aims at this fraction of the tolerance
#: (the phase-error model of :meth:`tails._Tail.Density` does not see the nonlinear terms).
_DENSITY_MARGIN = 0.08
#: An error-controlled grid whose estimated error stays above this many tolerances after its
#: refinements is a ConvergenceError (below, the estimate is recorded in ``info["mesh"]``).
_ACCEPT = 10.0
#: Lengthenings of the collocated span of the exact tails.
_MAX_EXTENSIONS = 4


def _TimeStep(problem):
    """The ``time_step`` option, or its default (the uniform grid)."""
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


def _BytesPerSample(rd):
    """Estimated memory per sample [bytes] of a nonlinear inverse: the collocation's nodes and
    midpoints with their Jacobians, the banded Newton matrices and the result's trajectories."""
    n, m = rd.state_size, rd.num_inputs
    return 800.0 * (n + m) + 24.0 * n * n


def _WindowForTails(pre, post, s_x, s_u, tol, window, opts):
    """``((t_a, t_b), dev)``: the window with the closed-form tails decayed to ``tol`` (relative
    to ``(s_x, s_u)``) at its ends, and their deviations there; lengthened where they have not
    decayed, or :func:`_WindowError` when the window is the caller's or may not be extended."""
    t_a, t_b = window
    dev = (float(_Deviation(pre, [pre.t_join - t_a], s_x, s_u)[0]),
           float(_Deviation(post, [t_b - post.t_join], s_x, s_u)[0]))
    if dev[0] > tol or dev[1] > tol:
        needed = (pre.t_join - _DecayedDistance(pre, s_x, s_u, tol, pre.t_join - t_a),
                  post.t_join + _DecayedDistance(post, s_x, s_u, tol, t_b - post.t_join))
        needed = (min(needed[0], t_a), max(needed[1], t_b))
        if opts.window is not None or not opts.extend_window:
            raise _WindowError(tol, (t_a, t_b), dev, needed)
        t_a = needed[0] if dev[0] > tol else t_a
        t_b = needed[1] if dev[1] > tol else t_b
        dev = (float(_Deviation(pre, [pre.t_join - t_a], s_x, s_u)[0]),
               float(_Deviation(post, [t_b - post.t_join], s_x, s_u)[0]))
    return (t_a, t_b), dev


def _WindowError(tolerance, window, dev, needed):
    """The ``PreviewWindowError`` of a window on which the inverse has not decayed."""
    (t_a, t_b), (dev_a, dev_b), (new_a, new_b) = window, dev, needed
    return PreviewWindowError(
        f"the stable inverse has not decayed to the tolerance {tolerance:g} at the window "
        f"ends: relative deviation {dev_a:.3g} at t_a = {t_a:g} s and {dev_b:.3g} at "
        f"t_b = {t_b:g} s. A window of at least [{new_a:.6g}, {new_b:.6g}] s is needed",
        (new_a, new_b))


def _Kept(problem, sol, name, make):
    """``make()``, kept on ``sol`` under ``name`` for this ``problem`` and the solution's iterate,
    grid and end equilibrium (the mesh loop, the tails, their pieces and the tolerance table ask
    for the scales of one solution several times)."""
    key = (problem, sol.it, sol.grid, sol.x_b, sol.u_b)
    kept = sol.__dict__.setdefault("_kept", {}).get(name)
    if kept is not None and all(a is b for a, b in zip(kept[0], key, strict=True)):
        return kept[1]
    value = make()
    sol._kept[name] = (key, value)
    return value


def _ScalesOf(problem, sol):
    """The excursions ``(s_z, s_u, s_x)`` of a solution (:func:`mesh._Scales`)."""
    start = problem.start
    return _Kept(problem, sol, "scales", lambda: _Scales(
        sol.it, sol.grid, start.z, problem.end.z, start.ev.x[:, 0], sol.x_b, start.ev.u[:, 0],
        sol.u_b))


def _TailScales(problem, sol):
    """``(s_z, s_u, s_x)`` for the closed-form tails: as :func:`_ScalesOf`, but ``s_u``, ``s_x``
    one per component, each its own excursion (floored at ``_COMPONENT_FLOOR`` of the largest,
    as the a-posteriori check floors its state ranges): the tails' junctions and pieces then
    follow every state to the tolerance of its own size, as the check measures them, not only
    the largest one (a stiff bearing's deflection next to a motor's speed)."""
    s_z = _ScalesOf(problem, sol)[0]
    start = problem.start

    def excursion(v, a, b):
        dev = np.maximum(np.abs(v - a[:, None]).max(axis=1), np.abs(v - b[:, None]).max(axis=1))
        dev = np.maximum(dev, np.abs(b - a))
        return np.maximum(dev, max(_COMPONENT_FLOOR * float(dev.max()), 1e-300))

    return _Kept(problem, sol, "tail_scales", lambda: (
        s_z, excursion(sol.it.nodes.u, start.ev.u[:, 0], sol.u_b),
        excursion(sol.it.nodes.x, start.ev.x[:, 0], sol.x_b)))


def _SolveOn(problem, solve_win, ret_win, guess=None, keep=None, tails=None):
    """The solution on ``solve_win`` (``ret_win`` inside it returned), on a uniform or an
    error-controlled grid (module docstring); ``guess`` a function ``times -> z`` (default: the
    ``initial_guess`` option, if any), ``keep`` a previous grid whose nodes are kept inside its
    span on the first error-controlled grid, ``tails = (pre, post, scales)`` the closed forms
    that set its density outside that span."""
    opts, ref, rd = problem.options, problem.ref, problem.rd
    p = rd.max_order
    extra = np.array(ret_win) if opts.method == "min_energy" else np.zeros(0)
    if guess is None and opts.initial_guess is not None:
        guess = _GuessMap(opts.initial_guess, rd, ref, ret_win)
    if not opts.adaptive:
        step = _TimeStep(problem)
        CheckStepResolution(step, np.concatenate([problem.start.eig, problem.end.eig]))
        CheckSampleBudget(solve_win, ref.breaks(), step, _BytesPerSample(rd),
                          step_given=opts.time_step is not None, window_given=opts.window is not None,
                          move=(ref.t0, ref.tf))
        sol = _SolveAttempt(problem, solve_win, ret_win,
                            lambda r: _MakeGrid(r, solve_win, extra, step, p), guess)
        sol.mesh = {"kind": "uniform", "time_step": float(step), "passes": 0,
                    "nodes": int(sol.grid.times.size)}
        return sol
    times, seg = _FirstTimes(problem, solve_win, extra, keep, tails)
    if times.size > 1:  # the first error-controlled grid, as a mean step
        CheckSampleBudget(solve_win, ref.breaks(), (times[-1] - times[0]) / (times.size - 1),
                          _BytesPerSample(rd), step_given=False,
                          window_given=opts.window is not None, move=(ref.t0, ref.tf))
    sol = _SolveAttempt(problem, solve_win, ret_win, lambda r: _GridOn(r, times, seg, p), guess)
    return _Refine(problem, sol, ret_win)


def _FirstTimes(problem, span, extra, keep, tails=None):
    """``(times, seg)`` of the first error-controlled grid on ``span``: the excited time scales
    (:func:`mesh._PriorDensity`), or the nodes of ``keep`` inside its span and outside it the
    density the closed forms ``tails = (pre, post, scales)`` need (:meth:`tails._Tail.Density`)."""
    ref, tol = problem.ref, problem.options.tolerance
    factor = _InitialFactor(tol)

    layers = span if problem.options.method == "min_energy" else None

    def density(t):
        return _PriorDensity(t, ref, problem.start.eig, problem.end.eig, factor, layers)

    breaks = np.concatenate([ref.breaks(), extra])
    if keep is None:
        return _InitialTimes(span, breaks, density)
    lo, hi = float(keep.times[0]), float(keep.times[-1])
    pre_density, post_density = density, density
    if tails is not None:
        pre, post, (_, s_u, s_x) = tails

        def pre_density(t):
            return pre.Density(lo - t, s_x, s_u, _DENSITY_MARGIN * tol)

        def post_density(t):
            return post.Density(t - hi, s_x, s_u, _DENSITY_MARGIN * tol)

    parts = [(keep.times, keep.seg)]
    if span[0] < lo:
        parts.insert(0, _InitialTimes((span[0], lo), breaks, pre_density))
    if hi < span[1]:
        parts.append(_InitialTimes((hi, span[1]), breaks, post_density))
    times, seg = parts[0][0], list(parts[0][1])
    for t, sg in parts[1:]:
        offset = times.size - 1
        times = np.concatenate([times, t[1:]])
        seg += [offset + k for k in sg[1:]]
    return times, seg


def _Refine(problem, sol, ret_win):
    """Remesh and solve again until the estimated error is below the tolerance (at most
    ``_MAX_PASSES`` times); the solution with ``sol.mesh`` recording the passes."""
    opts, ref, rd = problem.options, problem.ref, problem.rd
    tol = opts.tolerance
    C_u = _StableRows(problem, problem.end.ev)
    per_pass = []
    err = None
    for _pass in range(_MAX_PASSES + 1):
        err = _Errors(rd, ref, sol.grid, sol.it, (problem.C_s, C_u), _ScalesOf(problem, sol),
                      tol)
        if err.value <= tol or _pass == _MAX_PASSES:
            break
        times, seg = _Remesh(sol.grid, err, tol)
        grid = _GridOn(ref, times, seg, rd.max_order)
        z0 = _InterpolateZ(sol.grid, sol.it, times)
        try:
            it, k, hist, dfs = _SolveStep(problem, grid, z0, problem.end.ev, problem.end.z,
                                          sol.x_b, sol.u_b, 1, 1)
        except ConvergenceError:
            break  # keep the last solution (checked below)
        per_pass.append(k)
        ia, ib = _Indices(grid, ret_win)
        sol = _Solution(grid, it, sol.iterations + k, sol.history + hist, sol.defects + dfs,
                        sol.per_step, sol.x_b, sol.u_b, ia, ib)
    if err is not None and not err.value <= _ACCEPT * tol:
        raise ConvergenceError(
            f"{problem.context}: the error-controlled grid does not reach the tolerance {tol:g}: "
            f"estimated relative error {err.value:.3g} of (x_d, u_d) with "
            f"{sol.grid.times.size} samples after {len(per_pass)} refinements. Give a time_step "
            "(a uniform grid), a looser tolerance, or continuation=<steps>")
    h = sol.grid.h
    sol.mesh = {
        "kind": "adaptive",
        "passes": len(per_pass),
        "iterations_per_pass": per_pass,
        "estimated_error": None if err is None else float(err.value),
        "nodes": int(sol.grid.times.size),
        "min_step": float(h.min()),
        "max_step": float(h.max()),
    }
    sol.errors = err
    return sol


# --------------------------------------------------------------------------------------------
# exact tails
# --------------------------------------------------------------------------------------------


def _Tails(problem, sol):
    """``(pre, post)``: the closed forms from the ends of the collocated span."""
    rd, grid, it = problem.rd, sol.grid, sol.it
    start, end = problem.start, problem.end
    ref = problem.ref
    pre = _MakeTail("pre", grid.times[0], it.z[:, 0], start, rd, start.ev.x[:, 0],
                    start.ev.u[:, 0], ref.y0)
    post = _MakeTail("post", grid.times[-1], it.z[:, -1], end, rd, sol.x_b, sol.u_b, ref.yf)
    return pre, post


def _Continued(sol, pre, post):
    """``times -> z``: the solution, continued by the closed forms outside its span."""
    grid = sol.grid

    def z_of(times):
        times = np.asarray(times, dtype=float)
        z = _InterpolateZ(grid, sol.it, np.clip(times, grid.times[0], grid.times[-1]))
        before, after = times < grid.times[0], times > grid.times[-1]
        if np.any(before):
            z[:, before] = pre.z_eq[:, None] + pre.Z(pre.t_join - times[before])
        if np.any(after):
            z[:, after] = post.z_eq[:, None] + post.Z(times[after] - post.t_join)
        return z

    return z_of


def _SolveWithTails(problem, t_a, t_b):
    """Collocate around the move, closed-form tails outside (module docstring).  Returns
    ``(solution, (pre, post), (t_a, t_b), decay)`` with the window lengthened if needed."""
    opts, ref = problem.options, problem.ref
    tol = opts.tolerance
    span = (ref.t0, ref.tf)
    try:
        sol = _SolveOn(problem, span, span)
    except ConvergenceError:  # the move alone does not converge: the whole window, as before
        span = (t_a, t_b)
        sol = _SolveOn(problem, span, span)
    spans, before = [list(span)], (0, [], [])  # what the solves on shorter spans did
    tails = None  # the closed forms of ``sol``
    for _ in range(_MAX_EXTENSIONS):
        pre, post = tails = _Tails(problem, sol)
        scales = _TailScales(problem, sol)
        d_pre = _JunctionDistance(pre, span[0] - t_a, problem.start, scales, tol)
        d_post = _JunctionDistance(post, t_b - span[1], problem.end, scales, tol)
        slack = 0.05 * (span[1] - span[0])
        if d_pre <= slack and d_post <= slack:
            break
        new = (max(t_a, span[0] - 1.2 * d_pre) if d_pre > slack else span[0],
               min(t_b, span[1] + 1.2 * d_post) if d_post > slack else span[1])
        before = (before[0] + sol.iterations, before[1] + sol.history, before[2] + sol.defects)
        sol = _SolveOn(problem, new, new, guess=_Continued(sol, pre, post), keep=sol.grid,
                       tails=(pre, post, scales))
        tails = None
        span = new
        spans.append(list(span))
    sol.iterations += before[0]  # every Newton iteration of every solve, in order
    sol.history = before[1] + sol.history
    sol.defects = before[2] + sol.defects
    sol.mesh["collocated_spans"] = spans
    # those the junction criterion profiled (kept on them for the tolerance table), unless the
    # last lengthening was solved after it
    pre, post = tails if tails is not None else _Tails(problem, sol)
    _, s_u, s_x = _ScalesOf(problem, sol)
    (t_a, t_b), dev = _WindowForTails(pre, post, s_x, s_u, tol, (t_a, t_b), opts)
    return sol, (pre, post), (t_a, t_b), dev
