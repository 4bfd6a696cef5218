"""One solve on one grid: Newton from a starting iterate, with continuation in the amplitude.

The nonlinear driver (:mod:`drake_stableinv.inversion.nonlinear`) solves the collocated reference
dynamics on a window by :func:`_SolveAttempt`: the moves of amplitude ``j / k``, ``j = 1 .. k``
(:class:`ScaledReference`), each by Newton iterations (:mod:`drake_stableinv.inversion.newton`)
from the last solutions (the first from a blend of the two equilibria or a warm start), with ``k``
from the ``continuation`` option; :func:`_SolveStep` is one such Newton solve, also used by the
refinement of an error-controlled grid (:mod:`drake_stableinv.inversion.adaptive`).
"""

from dataclasses import dataclass, field

import numpy as np

from drake_stableinv.exceptions import ConvergenceError
from drake_stableinv.inversion.collocation import (
    _Blend,
    _Evaluate,
    _Grid,
    _Iterate,
    _TrapezoidWeights,
)
from drake_stableinv.inversion.equilibria import _FindEquilibrium
from drake_stableinv.inversion.newton import _Cost, _Monitor, _Newton, _RaiseDecoupling
from drake_stableinv.inversion.options import NonlinearOptions
from drake_stableinv.inversion.reference_dynamics import ReferenceDynamics, ReferenceEvaluation
from drake_stableinv.inversion.sweep import SplitBoundaryRows
from drake_stableinv.trajectories import Reference

__all__ = ["ScaledReference"]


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



@dataclass
class _Equilibrium:
    """An equilibrium ``z`` of the reference dynamics at rest and its zero dynamics."""

    z: np.ndarray
    ev: ReferenceEvaluation  # with Jacobians
    eig: np.ndarray  # eigenvalues of the zero dynamics
    lam_u: float  # slowest unstable rate (inf: none)
    mu_s: float  # slowest stable rate |Re| (inf: none)
    #: ``(ev, C_u)``: the boundary rows (A.9) of ``ev`` (:func:`_StableRows`), kept with the
    #: equilibrium, which the calls from the same context to the same output share
    #: (``_reuse._ReusedSetup``); valid only while ``ev`` is still this equilibrium's evaluation
    stable_rows: tuple | None = field(default=None, repr=False, compare=False)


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
    #: ``(ev, C_u)``: the boundary rows (A.9) at the end equilibrium ``ev`` last asked for
    #: (:func:`_StableRows`; recomputed when ``ev`` is another evaluation)
    stable_rows: tuple | None = None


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
    mesh: dict | None = None  # how the grid was made (adaptive.py)
    errors: object = None  # the error estimates on an error-controlled grid (mesh._MeshError)


# --------------------------------------------------------------------------------------------
# one window: continuation in the amplitude, Newton at each step
# --------------------------------------------------------------------------------------------


def _SolveAttempt(problem, solve_win, ret_win, make_grid, guess=None):
    """Solve on the window ``solve_win`` (``ret_win`` inside it is returned), on the grid
    ``make_grid(reference)`` of each continuation step, with the numbers of continuation steps of
    the options in turn (one step from ``guess``, a function ``times -> z``, if given)."""
    steps_list = [1] if guess is not None else problem.options.continuation_steps
    last_err = None
    for steps in steps_list:
        try:
            return _SolveWithContinuation(problem, solve_win, ret_win, make_grid, steps, guess)
        except ConvergenceError as err:
            last_err = err
    tried = "" if len(steps_list) == 1 else f" (also tried {steps_list[1:]} continuation steps)"
    raise ConvergenceError(str(last_err) + tried, history=last_err.history,
                           time=last_err.time, state=last_err.state) from last_err


def _Indices(grid, ret_win):
    """``(ia, ib)``: the nodes of ``grid`` at the ends of the returned window."""
    t_a, t_b = ret_win
    ia = int(np.searchsorted(grid.times, t_a - 1e-12 * max(1.0, abs(t_a))))
    ib = int(np.searchsorted(grid.times, t_b + 1e-12 * max(1.0, abs(t_b)))) - 1
    return ia, ib


def _SolveWithContinuation(problem, solve_win, ret_win, make_grid, steps, guess=None):
    """The moves of amplitude ``j / steps``, ``j = 1 .. steps``, each from the previous one."""
    rd, ref = problem.rd, problem.ref
    iterations, history, defects, per_step = 0, [], [], []
    z = z_last = None
    z_b, y_b, u_b = problem.start.z, ref.y0, problem.lin.u0
    for j in range(1, steps + 1):
        s = j / steps
        ref_s = ref if j == steps else ScaledReference(ref, s)
        grid = make_grid(ref_s)
        if j == steps:  # the end equilibrium of the full move, found (and checked) before
            z_b, ev_b = problem.end.z, problem.end.ev
        else:
            z_prev = z_b
            z_b, ev_b = _FindEquilibrium(rd, ref_s.yf, y_b, z_b, u_b, problem.context)
            y_b = ref_s.yf
            _CheckEnd(ev_b, problem.monitor, ref_s, problem.context, rd, z_prev, z_b)
            _CheckSplit(problem.start, ev_b, f"{problem.context} (continuation step {j}/{steps})",
                        ConvergenceError)
        u_b = ev_b.u[:, 0]
        x_b = ev_b.x[:, 0]
        z, z_last = _StartingIterate(problem, grid, z, z_last, z_b, guess)
        it, k, hist, dfs = _SolveStep(problem, grid, z, ev_b, z_b, x_b, u_b, j, steps)
        z = it.z
        iterations += k
        history += hist
        defects += dfs
        per_step.append(k)
    ia, ib = _Indices(grid, ret_win)
    return _Solution(grid, it, iterations, history, defects, per_step, x_b, u_b, ia, ib)


def _CheckSplit(start, ev_b, context, error):
    """``error`` unless the zero dynamics at ``ev_b`` has as many stable modes as at the start
    (otherwise the boundary conditions (A.6)-(A.9) do not fix a solution: along the equilibria
    between them an eigenvalue crosses the imaginary axis)."""
    eig_b = np.linalg.eigvals(ev_b.zdot_z[0]) if ev_b.zdot_z[0].size else np.zeros(0)
    ns_a, ns_b = int(np.sum(start.eig.real < 0)), int(np.sum(eig_b.real < 0))
    if ns_a != ns_b:
        raise error(
            f"{context}: the zero dynamics has {ns_a} stable and {start.eig.size - ns_a} unstable "
            f"eigenvalues at the start equilibrium but {ns_b} and {eig_b.size - ns_b} at the end "
            "one: along the equilibria between them an eigenvalue crosses the imaginary axis (not "
            "hyperbolic), and the stable inverse of this move is not defined. Choose another end "
            "point or output")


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
    C_u = _StableRows(problem, ev_b)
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


def _StableRows(problem, ev_b):
    """``C_u`` of (A.9) at the end equilibrium with the evaluation ``ev_b`` (:func:`sweep.
    SplitBoundaryRows` of its zero dynamics), kept on the problem for the next solve at the same
    equilibrium (every solve of the full move and its refinements), and for the full move's end
    equilibrium also on it (``problem.end``), for the next call that reuses it."""
    cached = problem.stable_rows
    if cached is not None and cached[0] is ev_b:
        return cached[1]
    end = problem.end
    kept = end.stable_rows if ev_b is end.ev else None
    if kept is not None and kept[0] is ev_b:  # a previous call's solve at the same equilibrium
        C_u = kept[1]
    else:
        C_u = SplitBoundaryRows(ev_b.zdot_z[0], "stable")
        C_u.setflags(write=False)  # shared by the solves
        if ev_b is end.ev:
            end.stable_rows = (ev_b, C_u)
    problem.stable_rows = (ev_b, C_u)
    return C_u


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
