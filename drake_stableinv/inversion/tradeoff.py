"""The accuracy trade-off of a nonlinear stable inverse, predicted from its own result.

For the tolerances :data:`~drake_stableinv.inversion.windows.TOLERANCES` :func:`_ToleranceTable`
gives the default window (lengthened where the closed-form tails have not decayed), the collocated
span and the number of samples an inverse would need: on an error-controlled grid the errors of
this result scale like ``h^4`` and ``h^5`` (the equidistribution of
:mod:`drake_stableinv.inversion.mesh`), beyond its span with the decay of the slowest mode; with
exact tails the collocated span ends where the remainder of the linearization falls below the
tolerance (:mod:`drake_stableinv.inversion.tails`), evaluated on the collocated nodes and the
closed form beyond them; on a uniform grid the count is the window over the step.
"""

import math

import numpy as np

from drake_stableinv.inversion.adaptive import _ScalesOf, _TimeStep
from drake_stableinv.inversion.mesh import _PredictedDensities, _PredictedNodes
from drake_stableinv.inversion.tails import (
    _JUNCTION_MARGIN,
    _ClosedForm,
    _CriterionAt,
    _CriterionOf,
    _DecayedDistance,
    _Deviation,
    _JoinedOffsets,
    _KeptLength,
    _Remainder,
)
from drake_stableinv.inversion.windows import (
    TOLERANCES,
    _DefaultWindow,
    _DistinctBreaks,
    _PreviewZerosOf,
    _UniformCount,
    _UniformTable,
)

__all__ = []


def _PreviewZeros(problem):
    """:func:`~drake_stableinv.inversion.windows._PreviewZerosOf` of a nonlinear problem's two
    equilibria."""
    return _PreviewZerosOf(problem.start.eig, problem.end.eig)


def _JunctionProfile(side, tail, problem, scales, inside):
    """``(times, criterion)`` of one side, from the move outward: the criterion of
    :mod:`~drake_stableinv.inversion.tails` on the collocated nodes of that tail and the closed
    form beyond them (``inside = (times, z - z_eq)`` of those nodes), up to the window of the
    smallest tolerance; None without a tail."""
    ref = problem.ref
    if side == "pre":
        eq, edge, sign, rate = problem.start, ref.t0, -1.0, problem.start.lam_u
    else:
        eq, edge, sign, rate = problem.end, ref.tf, 1.0, problem.end.mu_s
    if not tail.w.size:
        return None
    # the distances from the move, increasing: the collocated nodes, then the closed form from
    # the junction to the default window of the smallest tolerance
    d_join = sign * (tail.t_join - edge)
    length = (math.log(1.0 / min(TOLERANCES)) / rate if np.isfinite(rate) else 1.0) - d_join
    # the closed form as the solve's junction criterion profiled it, if it went as far
    prof = _ClosedForm(tail, _KeptLength(tail, max(length, 1e-3), eq), eq)
    s_out, dz_out, R_out = prof["s"], prof["dz"], prof["R"]
    t_in, dz_in = inside
    d_in = sign * (t_in - edge)
    if "q" in prof and d_in.size and d_in.max() == d_join:  # the junction is a collocated node
        order = np.argsort(d_in, kind="stable")
        d_in, dz_in = d_in[order], dz_in[:, order]
        keep = np.concatenate([[True], np.diff(d_in) > 0])
        d_in, dz_in = d_in[keep], dz_in[:, keep]
        q = _JoinedOffsets(side, d_in, _Remainder(dz_in, tail, eq), d_join + s_out, prof, eq)
        dist = np.concatenate([d_in, d_join + s_out[1:]])
        return edge + sign * dist, _CriterionOf(q, tail, scales)
    dist = np.concatenate([d_in, d_join + s_out])
    dz = np.concatenate([dz_in, dz_out], axis=1)
    R_in = _Remainder(dz_in, tail, eq) if dz_in.shape[1] else np.zeros((dz_in.shape[0], 0))
    R = np.concatenate([R_in, R_out], axis=1)
    order = np.argsort(dist, kind="stable")
    dist, dz, R = dist[order], dz[:, order], R[:, order]
    keep = np.concatenate([[True], np.diff(dist) > 0])
    dist, dz, R = dist[keep], dz[:, keep], R[:, keep]
    return edge + sign * dist, _CriterionAt(side, dist, dz, tail, eq, scales, R)


def _Junction(profile, edge, tol):
    """The junction time for ``tol`` on a side's profile: the innermost time beyond which the
    criterion stays below ``_JUNCTION_MARGIN tol`` (``edge``, the move's end, without a tail)."""
    if profile is None:
        return edge
    times, crit = profile
    bad = np.nonzero(crit > _JUNCTION_MARGIN * tol)[0]
    if not bad.size:
        return edge
    return float(times[min(bad[-1] + 1, times.size - 1)])


def _Inside(problem, sol, tail, side):
    """``(times, z - z_eq)`` at (at most 400) collocated nodes of the tail on ``side``."""
    ref, grid, it = problem.ref, sol.grid, sol.it
    eq = problem.start if side == "pre" else problem.end
    mask = grid.times <= ref.t0 if side == "pre" else grid.times >= ref.tf
    idx = np.nonzero(mask)[0]
    if idx.size > 400:
        idx = idx[np.unique(np.linspace(0, idx.size - 1, 400).astype(int))]
    return grid.times[idx], it.z[:, idx] - eq.z[:, None]


def _ToleranceTable(problem, sol, tails):
    """Rows ``{"tolerance", "window", "collocated_window", "samples"}`` for :data:`TOLERANCES`
    (module docstring): the default window, the collocated span and the predicted collocation
    nodes (with exact tails the window beyond the span costs none)."""
    ref, opts = problem.ref, problem.options
    lam_u, mu_s = problem.start.lam_u, problem.end.mu_s
    err, grid = sol.errors, sol.grid
    if err is None and tails is None:  # a uniform grid on the (solve) window
        extend = (grid.times[sol.ia] - grid.times[0], grid.times[-1] - grid.times[sol.ib])
        return _UniformTable(ref, lam_u, mu_s, _TimeStep(problem), extend)
    scales = _ScalesOf(problem, sol)
    profiles = None
    if tails is not None:
        profiles = [_JunctionProfile("pre", tails[0], problem, scales,
                                     _Inside(problem, sol, tails[0], "pre")),
                    _JunctionProfile("post", tails[1], problem, scales,
                                     _Inside(problem, sol, tails[1], "post"))]
    rows = []
    windows = [_DefaultWindow(ref, lam_u, mu_s, tol) for tol in TOLERANCES]
    breaks, step = (_DistinctBreaks(ref), _TimeStep(problem)) if err is None else (None, None)
    if tails is not None:
        pre, post = tails
        need_pre = _Needed(pre, [pre.t_join - w[0] for w in windows], scales, TOLERANCES)
        need_post = _Needed(post, [w[1] - post.t_join for w in windows], scales, TOLERANCES)
    for k, tol in enumerate(TOLERANCES):
        win = windows[k]
        if tails is not None:
            win = (min(win[0], pre.t_join - need_pre[k]), max(win[1], post.t_join + need_post[k]))
            lo = max(win[0], _Junction(profiles[0], ref.t0, tol))
            hi = min(win[1], _Junction(profiles[1], ref.tf, tol))
        else:
            lo, hi = win
            if opts.method == "min_energy":  # the solve window, as much longer as this one
                lo -= grid.times[sol.ia] - grid.times[0]
                hi += grid.times[-1] - grid.times[sol.ib]
        if err is None:  # exact tails on a uniform grid
            count = _UniformCount(lo, hi, breaks, step)
        else:
            rho = _PredictedDensities(grid, err, tol)  # one for both
            count = _PredictedNodes(grid, err, tol, lo, hi, rho) + _Extension(
                grid, err, tol, lo, hi, lam_u, mu_s, rho)
        rows.append({"tolerance": tol, "window": [float(win[0]), float(win[1])],
                     "collocated_window": [float(lo), float(hi)], "samples": int(count)})
    return rows


def _Needed(tail, lengths, scales, tols):
    """For each ``(length, tol)``: the distance from the junction the closed form needs to decay
    to ``tol`` (at least ``length``; ``length`` when the window ends inside the collocated
    span); the deviations at all lengths in one evaluation."""
    _, s_u, s_x = scales
    out = list(lengths)
    ahead = [k for k, L in enumerate(lengths) if L > 0]
    if not ahead:
        return out
    dev = _Deviation(tail, [lengths[k] for k in ahead], s_x, s_u)
    for j, k in enumerate(ahead):
        if not dev[j] <= tols[k]:
            out[k] = _DecayedDistance(tail, s_x, s_u, tols[k], lengths[k])
    return out


def _Extension(grid, err, tol, lo, hi, lam_u, mu_s, rho=None):
    """Nodes predicted outside the span of ``grid``: the density of its end intervals, decaying
    like the slowest mode's error ``exp(-rate d / 4)`` away from them (``rho``:
    :func:`~drake_stableinv.inversion.mesh._PredictedDensities` for ``tol``, if computed)."""
    if rho is None:
        rho = _PredictedDensities(grid, err, tol)
    count = 0.0
    for length, r, rate in ((grid.times[0] - lo, rho[0], lam_u), (hi - grid.times[-1], rho[-1],
                                                                  mu_s)):
        if length > 0:
            count += r * (length if not np.isfinite(rate) else
                          4.0 / rate * (1.0 - math.exp(-rate * length / 4.0)))
    return math.ceil(count)
