"""The result of a nonlinear inverse from its solution, and the independent checks of it.

The collocated part is returned as cubic-Hermite ``PiecewisePolynomial`` pieces with the exact
derivatives at the nodes (one piece per smooth segment of the reference, the one-sided values at
its breaks); closed-form tails (:mod:`drake_stableinv.inversion.tails`) are joined before and
after it.  The Drake system itself then checks the result: its dynamics at ``(x_d, u_d)``
against the derivative of ``x_d`` and its output against ``y_d``.
"""

import numpy as np

from drake_stableinv.inversion._effort import CheckEffortLimits
from drake_stableinv.inversion.adaptive import _TailScales
from drake_stableinv.inversion.evaluation import _SharedEvaluator
from drake_stableinv.inversion.mechanical_view import MechanicalView
from drake_stableinv.inversion.mesh import _NodeRates
from drake_stableinv.inversion.result import StableInverseResult, _LazyHermite
from drake_stableinv.inversion.tails import _ModelDerivatives, _TailPieces
from drake_stableinv.inversion.verification import VerifySystemInverse

__all__ = []


def _Assemble(system, context, u_port, y_port, problem, sol, report, tails=None, window=None):
    """The result on the returned window, checked through the Drake system; with ``tails = (pre,
    post)`` (closed forms, :mod:`~drake_stableinv.inversion.tails`) the collocated part is joined
    to their polynomial pieces on ``window``."""
    rd, grid, it = problem.rd, sol.grid, sol.it
    sl = slice(sol.ia, sol.ib + 1)
    times = grid.times[sl]
    x = it.nodes.x[:, sl]
    uR = it.nodes.u[:, sl]
    uL = it.left.u[:, sl]
    u = uR.copy()
    u[:, -1] = uL[:, -1]
    xdR, udR, xdL, udL = _NodeRates(rd, grid, it, sl, getattr(sol, "errors", None))
    segs = sorted({sol.ia, sol.ib} | {s for s in grid.seg if sol.ia <= s <= sol.ib})
    segs = [s - sol.ia for s in segs]
    # x_d, u_d as their samples (built on first access: result.StableInverseResult) unless the
    # tails are joined to them or the build could fail (then it fails here, as it always did)
    x_d = _Hermite(times, segs, x, x, xdR, xdL)
    u_d = _Hermite(times, segs, uR, uL, udR, udL)
    if tails is not None or not x_d.Buildable():
        x_d, u_d = x_d.Build(), u_d.Build()
    info = {"nu_d": None}
    gamma = problem.gamma
    if gamma is not None:
        gR = gamma[0](x)
        gx = gamma[1](x)
        nuR, nuL = uR - gR, uL - gR
        nudR = udR - np.einsum("kab,bk->ak", gx, xdR)
        nudL = udL - np.einsum("kab,bk->ak", gx, xdL)
        info["nu_d"] = _Hermite(times, segs, nuR, nuL, nudR, nudL).Build()
    # a MultibodyPlant clamps its actuation at the effort limits: refused by name, before the
    # checks would find the saturated plant disagreeing with the model
    CheckEffortLimits(system, u_port, times, np.maximum(np.abs(uR), np.abs(uL)))
    dyn, y_res = _IndependentChecks(system, context, u_port, y_port, problem, grid, it, sl,
                                    x, uR, xdR)
    info["collocation_defect"] = float(np.abs(it.D).max()) if it.D.size else 0.0
    info["output_residual"] = y_res
    samples = (times.copy(), x.copy(), u)
    if tails is not None:
        xdot_scale = max(float(np.abs(xdR).max()), 1e-300)
        trajs, samples, tail_info, tail_dyn = _JoinTails(
            system, context, u_port, y_port, problem, sol, tails, window, (x_d, u_d, info["nu_d"]),
            samples, xdot_scale)
        x_d, u_d, info["nu_d"] = trajs
        info["tails"] = tail_info
        dyn = max(dyn, tail_dyn)
    times, x, u = samples
    return VerifySystemInverse(StableInverseResult(
        u_d=u_d,
        x_d=x_d,
        window=(float(times[0]), float(times[-1])),
        method=problem.options.method,
        iterations=0,
        history=[],
        residual=dyn,
        times=times,
        x_samples=x,
        u_samples=u,
        reference=problem.ref,
        zero_dynamics=report,
        info=info,
    ), system, context, u_port, y_port, problem.options.tolerance, view=_ViewOf(rd))


def _ViewOf(rd):
    """The MechanicalView a reference dynamics was built on (a MultibodyPlant's) when the inverse
    used its compiled fast path, or None (``fast_path="none"``: checked through the system one
    sample at a time, as it was solved)."""
    model = getattr(rd, "model", None)
    if not isinstance(model, MechanicalView) or getattr(rd, "fast_path", "none") == "none":
        return None
    return model


def _JoinTails(system, context, u_port, y_port, problem, sol, tails, window, trajs, samples, xdot_scale):
    """The trajectories and samples with the tail pieces before and after them, the tails' info,
    and their dynamics residual through the Drake system (relative to ``xdot_scale``)."""
    pre, post = tails
    t_a, t_b = window
    _, s_u, s_x = _TailScales(problem, sol)
    tol = problem.options.tolerance
    before = _TailPieces(pre, t_a, s_x, s_u, tol, problem.gamma)
    after = _TailPieces(post, t_b, s_x, s_u, tol, problem.gamma)
    out = []
    for k, middle in enumerate(trajs):
        if middle is None:
            out.append(None)
            continue
        traj = before[k] if before is not None else middle
        if before is not None:
            traj.ConcatenateInTime(middle)
        if after is not None:
            traj.ConcatenateInTime(after[k])
        out.append(traj)
    times, x, u = samples
    if before is not None:
        times = np.concatenate([before[3][:-1], times])
        x = np.concatenate([before[4][:, :-1], x], axis=1)
        u = np.concatenate([before[5][:, :-1], u], axis=1)
    if after is not None:
        times = np.concatenate([times, after[3][1:]])
        x = np.concatenate([x, after[4][:, 1:]], axis=1)
        u = np.concatenate([u, after[5][:, 1:]], axis=1)
    # the system at the tail samples: its xdot against the closed form's; through the Drake
    # system itself (its batch hook, else one sample at a time) where the inverse was solved
    # without a fast path, else batched through the model the reference dynamics compiled
    # (checked against the system on the collocated nodes, the junctions among them) and
    # through the Drake system at the window end of each tail
    dyn = 0.0
    checker = _SharedEvaluator(system, context, u_port, y_port)
    sides = [(p, end) for p, end in ((before, 0), (after, -1)) if p is not None]
    model = [None if checker.has_batch else _ModelDerivatives(problem.rd, p[4], p[5])
             for p, _ in sides]
    # the window ends of the batched sides through the system, both in one call (one sample at
    # a time, each on its own: the same values as one call per side)
    ends = [k for k, fx in enumerate(model) if fx is not None]
    if ends:
        at = checker.PerSampleDerivatives(
            np.concatenate([sides[k][0][4][:, [sides[k][1]]] for k in ends], axis=1),
            np.concatenate([sides[k][0][5][:, [sides[k][1]]] for k in ends], axis=1))
    for k, ((pieces, end), fx) in enumerate(zip(sides, model, strict=True)):
        xs, us, xdot = pieces[4], pieces[5], pieces[6]
        if fx is None:
            fx = checker.Derivatives(xs, us)
        else:
            fx_end = at[:, [ends.index(k)]]
            dyn = max(dyn, float(np.abs(fx_end - xdot[:, [end]]).max()) / xdot_scale)
        dyn = max(dyn, float(np.abs(fx - xdot).max()) / xdot_scale)
    # the tails are the linearization: their residual is that of the junction criterion
    if dyn > max(1e-6, 10.0 * tol):
        raise ValueError(
            "the closed-form tails disagree with the system's dynamics (relative residual "
            f"{dyn:.3g}): the zero dynamics is not linear enough where they start")
    info = {
        "kind": "exact",
        "junctions": [float(pre.t_join), float(post.t_join)],
        "pieces": [0 if before is None else int(before[3].size - 1),
                   0 if after is None else int(after[3].size - 1)],
        "residual": dyn,
    }
    return tuple(out), (times, x, u), info, dyn


def _Hermite(times, segs, values_r, values_l, dR, dL):
    """The cubic-Hermite trajectory of right / left values and derivatives, one piece per smooth
    segment (``segs``: indices of its boundaries), as its samples (a
    :class:`~drake_stableinv.inversion.result._LazyHermite`: ``.Build()`` makes the
    ``PiecewisePolynomial``)."""
    return _LazyHermite(times, segs, values_r, values_l, dR, dL)


#: Nodes checked one sample at a time, equally spaced in the arc length of the trajectory.
_SPREAD_NODES = 16


def _CheckNodes(x, u):
    """The nodes checked through the Drake system one sample at a time: :data:`_SPREAD_NODES`
    equally spaced in the arc length of ``(x, u)`` (each component scaled by its range: the
    nodes go where the trajectory moves, not to the tails at rest) and those where a component
    of ``x (n, K)`` or ``u (m, K)`` is largest or smallest; a model that disagrees with the
    system does so as a function of the state and input, and, agreeing at the start equilibrium,
    where they have moved.  In increasing order."""
    K = x.shape[1]
    if K <= _SPREAD_NODES:
        return np.arange(K)
    xu = np.concatenate([x, u])
    span = xu.max(axis=1) - xu.min(axis=1)
    scale = np.maximum(span, max(1e-12 * float(span.max()), 1e-300))
    steps = np.sqrt(((np.diff(xu, axis=1) / scale[:, None]) ** 2).sum(axis=0))
    arc = np.concatenate([[0.0], np.cumsum(steps)])
    spread = np.searchsorted(arc, np.linspace(0.0, arc[-1], _SPREAD_NODES))
    return np.unique(np.concatenate([np.minimum(spread, K - 1), [0, K - 1],
                                     np.argmax(xu, axis=1), np.argmin(xu, axis=1)]))


def _IndependentChecks(system, context, u_port, y_port, problem, grid, it, sl, x, uR, xdR):
    """``(dynamics residual, output residual)`` through the Drake system on the nodes (without a
    batch hook on those of :func:`_CheckNodes`): its xdot at ``(x_d, u_d)`` against the derivative
    of ``x_d``, its output against ``y_d``; a ``ValueError`` where they disagree."""
    rd, ref, p = problem.rd, problem.ref, problem.rd.max_order
    K = x.shape[1]
    checker = _SharedEvaluator(system, context, u_port, y_port)
    sub = _CheckNodes(x, uR)
    idx = np.arange(K) if checker.has_batch else sub
    idy = np.arange(K) if checker.has_output_batch else sub
    # what goes through the system one sample at a time, both at the same nodes in one loop
    fx, y = checker.Samples(x[:, sub], uR[:, sub], not checker.has_batch,
                            not checker.has_output_batch)
    if fx is None:
        fx = checker.Derivatives(x, uR)
    if y is None:
        y = checker.Output(x, uR)
    xdot_scale = max(float(np.abs(xdR).max()), 1e-300)
    dyn = float(np.abs(fx - xdR[:, idx]).max()) / xdot_scale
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


