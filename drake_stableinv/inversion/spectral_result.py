"""The result of an hp inverse (:mod:`drake_stableinv.inversion.spectral`): its trajectories, the
independent checks and the driver of ``discretization="hp"``.

On each interval ``x_d`` and ``u_d`` are the polynomials of the interval's degree through the
values of ``X(Y_d, z)`` and ``U(Y_d, z)`` at its Legendre-Gauss-Lobatto nodes (one-sided at the
interval ends); ``nu_d = u_d - gamma(x_d)`` likewise with a feedback.  They are returned as Drake
``PiecewisePolynomial`` with a segment between consecutive output samples (the nodes, and
``_SUBSTEPS`` points in between where the a-posteriori check needs them): on each segment the
interval's polynomial in the local variable ``t - t_j``, of degree at most ``_LOCAL_DEGREE``
(fitted at Chebyshev points of the segment: the monomial form of a degree-20 polynomial on a whole
interval would lose digits, on a segment of ``1/p`` of it none), so that the segment times are the
samples ``result.times`` as for the other engines.  The closed-form tails are joined as for the
Hermite-Simpson engine (:func:`~drake_stableinv.inversion.assembly._JoinTails`), and the Drake
system checks the result (:func:`~drake_stableinv.inversion.verification.VerifySystemInverse`).
"""

import time as _time
from types import SimpleNamespace

import numpy as np
from numpy.polynomial import legendre as _leg
from pydrake.polynomial import Polynomial
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.inversion._effort import CheckEffortLimits
from drake_stableinv.inversion.assembly import _JoinTails, _ViewOf
from drake_stableinv.inversion.evaluation import DrakeEvaluator
from drake_stableinv.inversion.result import StableInverseResult
from drake_stableinv.inversion.spectral import _LGL, _Groups, _SolveHP
from drake_stableinv.inversion.verification import VerifySystemInverse

__all__ = []

#: Highest degree of a segment's local polynomial.
_LOCAL_DEGREE = 10
#: The terms left out of a segment's polynomial sum to at most this fraction of the tolerance
#: (the a-posteriori check adds up the defects of all segments).
_DROP = 1e-5
#: Output samples are added between the nodes until the two-point Gauss rule of the a-posteriori
#: check integrates a segment to this fraction of the tolerance (:func:`_Substeps`).
_CHECK_MARGIN = 0.3


def _SegmentCoefficients(grid, values):
    """``[(idx, a (c, n, p+1))]``: Legendre coefficients of ``values (c, K)`` given at the
    evaluation points, per degree group."""
    out = []
    for p, idx in _Groups(grid).items():
        T = _LGL(p)[2]
        G = grid.first[idx][:, None] + np.arange(p + 1)[None, :]
        out.append((p, idx, np.einsum("kj,cnj->cnk", T, values[:, G])))
    return out


def _Substeps(grid, coef_x, s_x, tol):
    """Output sub-steps per node gap ``(M,)`` of each interval: the two-point Gauss rule's error
    ``h^5 |x^(5)| / 4320`` of a gap, summed over the interval's gaps, below ``_CHECK_MARGIN
    tol`` relative to ``s_x`` (``|x^(5)|`` bounded by the Legendre series of the fifth
    derivative)."""
    q = np.ones(grid.degrees.size, dtype=int)
    for p, idx, a in coef_x:
        if p < 4:
            continue
        H = grid.breaks[idx + 1] - grid.breaks[idx]
        d5 = _leg.legder(a, m=5, axis=2)  # (c, n, p-4) in the interval variable
        bound = np.abs(d5).sum(axis=2) / np.reshape(s_x, (-1, 1))  # |P_k| <= 1
        bound = bound.max(axis=0) * (2.0 / H) ** 5  # per second^5
        gaps = p
        h = H / gaps * 1.6  # the largest gap of the Lobatto nodes is ~ pi/2 times the mean
        err = gaps * h**5 * bound / 4320.0
        need = np.ceil((err / (_CHECK_MARGIN * tol)) ** 0.2)
        q[idx] = np.clip(need, 1, 64).astype(int)
    return q


def _OutputTimes(grid, q):
    """``(times (S,), interval (S,))``: the nodes and ``q_i - 1`` equally spaced points in each
    gap of interval ``i``; the interval of a shared end is the one it starts."""
    times, owner = [], []
    for i, p in enumerate(grid.degrees):
        nodes = grid.times[grid.start[i] : grid.start[i] + p + 1]
        k = int(q[i])
        frac = np.arange(k) / k
        t = (nodes[:-1, None] + np.diff(nodes)[:, None] * frac[None, :]).ravel()
        times.append(t)
        owner.append(np.full(t.size, i))
    times.append(grid.times[-1:])
    owner.append(np.array([grid.degrees.size - 1]))
    return np.concatenate(times), np.concatenate(owner)


def _EvalSeries(grid, coefs, times, owner, deriv=0):
    """The interval polynomials (Legendre coefficients ``coefs``) at ``times`` of the intervals
    ``owner``: ``(c, S)`` (``deriv``: the time derivative of that order)."""
    c = coefs[0][2].shape[0]
    out = np.empty((c, times.size))
    for _, idx, a in coefs:
        pos = np.full(grid.degrees.size, -1)
        pos[idx] = np.arange(idx.size)
        sel = np.nonzero(pos[owner] >= 0)[0]
        if not sel.size:
            continue
        i = owner[sel]
        H = grid.breaks[i + 1] - grid.breaks[i]
        s = 2.0 * (times[sel] - grid.breaks[i]) / H - 1.0
        aa = a[:, pos[i], :]  # (c, k, p+1)
        if deriv:
            aa = _leg.legder(aa, m=deriv, axis=2)
        V = _leg.legvander(s, aa.shape[2] - 1)
        out[:, sel] = np.einsum("kj,ckj->ck", V, aa) * (2.0 / H)[None, :] ** deriv
    return out


def _Ranges(v):
    """The range of each row of ``v (c, K)``, floored at ``1e-6`` of the largest (as the
    a-posteriori check floors its state ranges)."""
    r = np.ptp(v, axis=1)
    return np.maximum(r, max(1e-6 * float(r.max()), 1e-300))


def _Trajectory(grid, coefs, times, owner, drop):
    """The ``PiecewisePolynomial`` with a segment per gap of ``times`` (module docstring); on each
    segment the trailing monomial terms whose sum is at most ``drop`` over the segment are left
    out, ``drop (c,)`` per component (a segment of a smooth solution needs far fewer than the
    interval's degree, and a ``TrajectorySource`` evaluates every term)."""
    L = min(_LOCAL_DEGREE, int(grid.degrees.max()))
    cheb = 0.5 * (1.0 - np.cos(np.pi * (np.arange(L + 1) + 0.5) / (L + 1)))  # in (0, 1)
    V = np.vander(cheb, L + 1, increasing=True)
    h = np.diff(times)
    seg_owner = owner[:-1]
    pts = times[:-1, None] + h[:, None] * cheb[None, :]  # (S-1, L+1)
    vals = _EvalSeries(grid, coefs, pts.ravel(), np.repeat(seg_owner, L + 1))  # (c, (S-1)(L+1))
    c = vals.shape[0]
    vals = vals.reshape(c, h.size, L + 1)
    coef = np.linalg.solve(V[None], vals.transpose(1, 2, 0))  # (S-1, L+1, c) in sigma
    tail = np.cumsum(np.abs(coef[:, ::-1, :]), axis=1)[:, ::-1, :]  # sum of the terms j..L
    keep = np.maximum(1, (tail > drop[None, None, :]).sum(axis=1))  # (S-1, c) terms kept (tail decreasing)
    coef = coef / (h[:, None, None] ** np.arange(L + 1)[None, :, None])  # in t - t_j
    polys = [np.array([[Polynomial(coef[k, : keep[k, r], r])] for r in range(c)], dtype=object)
             for k in range(h.size)]
    return PiecewisePolynomial(polys, list(times))


def _AssembleHP(system, context, u_port, y_port, problem, sol, report, tails, window):
    """The result (module docstring), checked."""
    from drake_stableinv.inversion.spectral import _Scales

    grid, it = sol.grid, sol.it
    tol = problem.options.tolerance
    ev = it.ev
    _, s_u, s_x = _Scales(problem, it, sol.x_b, sol.u_b)
    coef_x = _SegmentCoefficients(grid, ev.x)
    coef_u = _SegmentCoefficients(grid, ev.u)
    q = _Substeps(grid, coef_x, s_x, tol)
    times, owner = _OutputTimes(grid, q)
    x = _EvalSeries(grid, coef_x, times, owner)
    u = _EvalSeries(grid, coef_u, times, owner)
    # the last sample: the left value of the last interval (owner is that interval)
    x_d = _Trajectory(grid, coef_x, times, owner, _DROP * tol * _Ranges(ev.x))
    u_d = _Trajectory(grid, coef_u, times, owner, _DROP * tol * _Ranges(ev.u))
    info = {"nu_d": None}
    if problem.gamma is not None:
        gamma = problem.gamma[0]
        coef_nu = _SegmentCoefficients(grid, ev.u - gamma(ev.x))
        info["nu_d"] = _Trajectory(grid, coef_nu, times, owner,
                                   _DROP * tol * _Ranges(ev.u - gamma(ev.x)))
    CheckEffortLimits(system, u_port, times, u)  # a MultibodyPlant clamps beyond them
    # the Drake system at the nodes: its xdot against the derivative of x_d, its output
    checker = DrakeEvaluator(system, context, u_port, y_port)
    xdot = _EvalSeries(grid, coef_x, grid.eval_times, _EvalOwner(grid), deriv=1)
    sub = np.arange(grid.eval_times.size) if checker.has_batch else np.unique(
        np.linspace(0, grid.eval_times.size - 1, 64).astype(int))
    fx = checker.Derivatives(ev.x[:, sub], ev.u[:, sub])
    xdot_scale = max(float(np.abs(xdot).max()), 1e-300)
    dyn = float(np.abs(fx - xdot[:, sub]).max()) / xdot_scale
    if dyn > max(1e-6, 100.0 * tol):
        raise ValueError(
            f"the {problem.rd.name} reference dynamics disagrees with the system's dynamics along "
            f"the hp inverse (relative residual {dyn:.3g})")
    info["collocation_defect"] = float(np.abs(it.F).max()) if it.F.size else 0.0
    samples = (times, x, u)
    duck = SimpleNamespace(it=sol.duck, grid=None, x_b=sol.x_b, u_b=sol.u_b)
    trajs, samples, tail_info, tail_dyn = _JoinTails(
        system, context, u_port, y_port, problem, duck, tails, window, (x_d, u_d, info["nu_d"]),
        samples, xdot_scale)
    x_d, u_d, info["nu_d"] = trajs
    info["tails"] = tail_info
    dyn = max(dyn, tail_dyn)
    times, x, u = samples
    return VerifySystemInverse(StableInverseResult(
        u_d=u_d, x_d=x_d, window=(float(times[0]), float(times[-1])),
        method=problem.options.method, iterations=0, history=[], residual=dyn, times=times,
        x_samples=x, u_samples=u, reference=problem.ref, zero_dynamics=report, info=info,
    ), system, context, u_port, y_port, tol, view=_ViewOf(problem.rd))


def _EvalOwner(grid):
    """The interval of each evaluation point."""
    return np.repeat(np.arange(grid.degrees.size), grid.degrees + 1)


def _ComputeHP(system, context, u_port, y_port, problem, report, window, preview, start):
    """The ``discretization="hp"`` inverse (the driver of
    :func:`~drake_stableinv.inversion.nonlinear.ComputeNonlinearStableInverse`)."""
    from drake_stableinv.inversion.tradeoff import _PreviewZeros

    sol, tails, window, decay, spans = _SolveHP(problem, *window)
    result = _AssembleHP(system, context, u_port, y_port, problem, sol, report, tails, window)
    result.iterations = sol.iterations
    result.history = sol.history
    g = sol.grid
    result.info.update({
        "reference_dynamics": problem.rd.name,
        "fast_path": problem.rd.fast_path,
        "time_step": float(np.diff(g.times).max()),
        "mesh": {"kind": "hp", "passes": sol.passes, "estimated_error": sol.estimate,
                 "nodes": int(g.times.size), "intervals": int(g.degrees.size),
                 "degrees": [int(p) for p in g.degrees],
                 "breaks": [float(b) for b in g.breaks], "min_degree": int(g.degrees.min()),
                 "max_degree": int(g.degrees.max()), "collocated_spans": spans},
        "collocated_window": (float(g.times[0]), float(g.times[-1])),
        "preview_time": (float(preview[0]), float(preview[1])),
        "preview_zeros": _PreviewZeros(problem),
        "feedback": problem.fb_info,
        "start_equilibrium": {"x": problem.lin.x0.tolist(), "u": problem.lin.u0.tolist()},
        "end_zero_dynamics_eigenvalues": [[float(v.real), float(v.imag)] for v in
                                          np.sort_complex(problem.end.eig)],
        "solve_window": (float(g.times[0]), float(g.times[-1])),
        "decay": (float(decay[0]), float(decay[1])),
        "continuation_steps": len(sol.per_step),
        "iterations_per_step": sol.per_step,
        "defect_history": [],
        "end_equilibrium": {"x": sol.x_b.tolist(), "u": sol.u_b.tolist()},
        "initial_guess": None,
        "tolerance_table": [],
    })
    ratio = sol.it.ev.sigma / problem.monitor.sigma0
    result.info["min_decoupling_ratio"] = float(ratio.min()) if ratio.size else 1.0
    result.runtime_s = _time.perf_counter() - start
    return result
