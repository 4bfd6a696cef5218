"""Ch. 7 trajectory planning on the exact model (Definition 10 with the exact inner stage).

The program of :mod:`drake_stableinv.planning.space_robot` with the closed-form linear inverse
replaced by the nonlinear stable inverse of the exact zero-momentum reduction
(:mod:`drake_stableinv.planning.exact_inverse`): over ``theta = (p, T)`` of (7.35), ``sum p = [1,
1]``, minimize (7.32) subject to (7.33)-(7.34) at the collocation nodes and the decoupling margin
``sigma_min(beta(r(t))) / sigma_min(beta(r_start)) >= margin`` (the vector relative degree kept
along the move), on ``MathematicalProgram`` with SNOPT or IPOPT.

- Gradients: the implicit-function theorem on the converged collocation system (one sparse LU,
  one solve per variable), not differences of whole inverses.
- Warm starts: every evaluation starts Newton from the ``z`` of the nearest converged evaluation
  (the grid's structure is fixed, its nodes move with ``T``); the first from the engine's inverse
  (:func:`drake_stableinv.chapters.ch7.NonlinearInverse` with amplitude continuation).
- Failed evaluations (no inverse: Newton fails or the relative degree is lost) never abort the
  run: the program sees the first-order model of the nearest converged evaluation with every
  decoupling-margin row at ``-1`` (violated), so the solver's line search steps back.
- Constraint rows: every node's ``u``, ``q`` and margin rows (their extrema move with the
  shape), the spacecraft-rate rows above ``0.3`` of their bound at the start; a new round adds
  the rows above ``0.9`` at the solution, until the solution satisfies every row.
"""

import time as _time
from dataclasses import dataclass, field

import numpy as np
from pydrake.autodiffutils import InitializeAutoDiff
from pydrake.solvers import MathematicalProgram, SolverOptions

from drake_stableinv.exceptions import StableInversionError
from drake_stableinv.planning.exact_inverse import (
    EvaluateExactMove,
    ExactGrid,
    InitialZ,
    MoveEvaluation,
)
from drake_stableinv.planning.linear_inverse import (
    NormalizedCoefficients,
    PlanningProblem,
    SeriesReference,
    SinusoidCoefficients,
)
from drake_stableinv.planning.space_robot import _MakeSolver, _ValueAndGradient
from drake_stableinv.robots.space_robot import SpaceRobotParams

#: The margin rows reported at a move without an inverse (the bound is 1): a violation the
#: solver's merit function cannot accept, so that its line search steps back.
_FAILED = -100.0
_T_SCALE = 10.0

__all__ = [
    "ExactPlanningResult",
    "PlanExactTrajectory",
    "EXACT_DURATION_BOUNDS",
]

#: Bounds on ``T = tf - t0`` [s] of the exact planning (the closed form's are (2, 60)): below 8 s
#: the thesis's moves have no inverse on the exact model, above 30 s the cost only grows.
EXACT_DURATION_BOUNDS = (8.0, 30.0)


@dataclass
class ExactPlanningResult:
    """The move planned on the exact model.

    Attributes
    ----------
    reference : SeriesReference
        The planned ``y_d`` (7.35).
    evaluation : MoveEvaluation
        Cost terms, norms, maxima, decoupling margin at the optimum (its exact inverse).
    solver : str
    success : bool
        The solver reported success and every constraint row holds at the optimum.
    solution_status : str
    initial : MoveEvaluation
        The starting point.
    start_inverse : StableInverseResult
        The engine's inverse of the starting move (the grid's windows come from it).
    grid : ExactGrid
    margin : float
        The decoupling margin imposed.
    bound_fraction : float
        The bounds (7.33)-(7.34) were imposed as this fraction of ``eps``.
    runtime_s, cpu_s : float
        Wall and process CPU time of the whole planning, start inverse included [s].
    start_runtime_s : float
        Wall time of the start inverse [s].
    num_evaluations : int
        Exact inverses solved (Newton from a warm start) during the optimization.
    num_failed : int
        Of those, the ones without an inverse (handled by the step-back model).
    rounds : int
        Constraint-exchange rounds.
    solver_result : pydrake.solvers.MathematicalProgramResult
    """

    reference: SeriesReference
    evaluation: MoveEvaluation
    solver: str
    success: bool
    solution_status: str
    initial: MoveEvaluation
    start_inverse: object = field(repr=False)
    grid: ExactGrid = field(repr=False)
    margin: float = 0.1
    bound_fraction: float = 1.0
    runtime_s: float = 0.0
    cpu_s: float = 0.0
    start_runtime_s: float = 0.0
    num_evaluations: int = 0
    num_failed: int = 0
    rounds: int = 0
    solver_result: object = field(default=None, repr=False)

    @property
    def tf_minus_t0(self) -> float:
        """The planned duration ``T = tf - t0`` [s]."""
        return float(self.evaluation.theta[-1])

    @property
    def p(self) -> np.ndarray:
        """The planned coefficients ``(n, 2)`` of (7.35), ``sum p = [1, 1]``."""
        return self.reference.p

    @property
    def cost(self) -> float:
        """The cost (7.32) at the optimum."""
        return self.evaluation.cost


class _Evaluator:
    """Cached exact evaluations, warm-started from the nearest converged one; failures answered
    by the first-order model of that one with the margin rows violated."""

    def __init__(self, params, problem, grid, first, margin, fraction):
        self.params, self.problem, self.grid = params, problem, grid
        self.margin, self.fraction = float(margin), float(fraction)
        self.good = [first]
        self.cache = {}
        self.count = 0
        self.failed = 0

    def Normalized(self, ev):
        """All rows: bounded ones ``/ fraction``, margin rows ``ratio / margin``."""
        g = ev.constraints.copy()
        nb = ev.num_bounded
        g[:nb] /= self.fraction
        g[nb:] /= self.margin
        J = None
        if ev.constraint_jacobian is not None:
            J = ev.constraint_jacobian.copy()
            J[:nb] /= self.fraction
            J[nb:] /= self.margin
        return g, J

    def _Continued(self, near, x, max_pieces=2):
        """The evaluation at ``x``, Newton from ``near``; when that fails, along the segment
        from ``near`` in 2 pieces (each piece warm-started from the last); None if all
        fail."""
        pieces = 1
        while pieces <= max_pieces:
            z, ok = near.z, True
            for k in range(1, pieces + 1):
                th = near.theta + (x - near.theta) * (k / pieces)
                try:
                    ev = EvaluateExactMove(self.params, self.problem, th, self.grid, z,
                                           gradients=k == pieces)
                except StableInversionError:
                    ok = False
                    break
                z = ev.z
            if ok:
                return ev
            pieces *= 2
        return None

    def At(self, x):
        """``(cost, grad, g (all rows, normalized), jac, ok)`` at ``x``."""
        key = tuple(np.round(np.asarray(x, float), 14))
        if key in self.cache:
            return self.cache[key]
        x = np.asarray(x, dtype=float)
        near = min(self.good, key=lambda e: float(np.abs(e.theta - x).max()))
        self.count += 1
        ev = self._Continued(near, x)
        if ev is not None:
            self.good.append(ev)
            if len(self.good) > 30:
                self.good.pop(1)
            g, J = self.Normalized(ev)
            out = (ev.cost, ev.cost_gradient, g, J, True)
        else:
            self.failed += 1
            dx = x - near.theta
            g, J = self.Normalized(near)
            g = g + J @ dx
            g[near.num_bounded:] = _FAILED
            out = (near.cost + near.cost_gradient @ dx, near.cost_gradient, g, J, False)
        if len(self.cache) > 200:
            self.cache.clear()
        self.cache[key] = out
        return out


def _StartInverse(params, problem, p, T, max_duration, progress):
    """The engine's inverse of the starting move, lengthened by 1.25 until it exists."""
    from drake_stableinv.chapters.ch7 import INVERSE_OPTIONS, NonlinearInverse  # no cycle

    while True:
        ref = problem.Reference(params, T, p)
        try:
            return NonlinearInverse(params, ref, **INVERSE_OPTIONS), T
        except StableInversionError as err:
            progress(f"start move tf - t0 = {T:.4g} s has no inverse ({type(err).__name__})")
            if T * 1.25 > max_duration:
                raise
            T *= 1.25


def PlanExactTrajectory(params: SpaceRobotParams | None = None,
                        problem: PlanningProblem | None = None, *, solver: str = "snopt",
                        initial_duration: float = 20.0, initial_p=None, margin: float = 0.1,
                        duration_bounds: tuple = EXACT_DURATION_BOUNDS, time_step: float = 0.1,
                        bound_fraction: float = 0.99, solver_options: dict | None = None,
                        max_rounds: int = 4, progress=None) -> ExactPlanningResult:
    """Solve Definition 10 on the exact model with ``MathematicalProgram`` (module docstring).

    Parameters
    ----------
    params : SpaceRobotParams, optional
        The robot (default: the thesis's, output (7.16)-(7.17) as in the experiment).
    problem : PlanningProblem, optional
        Default: the thesis's problem (Sec. 7.5.1).
    solver : {"snopt", "ipopt"}
    initial_duration : float
        Starting ``T`` [s] (20: the sinusoid has an inverse within the bounds there).
    initial_p : (n, 2) array_like, optional
        Starting coefficients; default the sinusoid (7.70).
    margin : float
        Lower bound of ``sigma_min(beta) / sigma_min(beta_start)`` along the move.
    duration_bounds : (2,) tuple
        Bounds on ``T`` [s].
    time_step : float
        Collocation step [s] of the pre- and post-actuation parts and of the move at the
        longest duration.
    bound_fraction : float
        (7.33)-(7.34) are imposed as ``|.| <= bound_fraction eps`` at the nodes (a margin for
        the peaks between the nodes).
    solver_options : dict, optional
        Extra solver options ``{name: value}``.
    max_rounds : int
        Maximum constraint-exchange rounds.
    progress : callable, optional
        ``progress(message)``.

    Returns
    -------
    ExactPlanningResult

    Raises
    ------
    SolverUnavailableError
        The solver is not available in this Drake build.
    ValueError
        Bad bounds, margin or fraction.
    StableInversionError
        The starting move has no inverse up to the longest duration.
    """
    params = SpaceRobotParams(output="thesis") if params is None else params
    problem = PlanningProblem() if problem is None else problem
    progress = progress or (lambda m: None)
    lo, hi = (float(v) for v in duration_bounds)
    if not 0.0 < lo < hi:
        raise ValueError(f"duration_bounds must satisfy 0 < lo < hi, got {duration_bounds}")
    if not 0.0 < margin < 1.0:
        raise ValueError(f"margin must be in (0, 1), got {margin}")
    if not 0.0 < bound_fraction <= 1.0:
        raise ValueError(f"bound_fraction must be in (0, 1], got {bound_fraction}")
    name = str(solver).lower()
    drake_solver = _MakeSolver(name)
    n = problem.num_terms
    p0 = SinusoidCoefficients(n) if initial_p is None else NormalizedCoefficients(initial_p)
    start = _time.perf_counter()
    cpu_start = _time.process_time()
    progress(f"exact planning: engine inverse of the start move (T = {initial_duration:.4g} s)")
    res0, T0 = _StartInverse(params, problem, p0, float(np.clip(initial_duration, lo, hi)), hi,
                             progress)
    start_rt = _time.perf_counter() - start
    t0 = problem.t0
    pre, post = t0 - res0.window[0], res0.window[1] - t0 - T0
    grid = ExactGrid(t0, pre, post, int(np.ceil(pre / time_step)), int(np.ceil(hi / time_step)),
                     int(np.ceil(post / time_step)))
    x0 = np.concatenate([p0.ravel(), [T0]])
    first = EvaluateExactMove(params, problem, x0, grid, InitialZ(res0, grid.Times(T0)))
    ev = _Evaluator(params, problem, grid, first, margin, bound_fraction)
    g0, _ = ev.Normalized(first)
    nb = first.num_bounded
    # every u, q and margin row (their extrema move with the shape), the vdot rows above 0.3
    nuq = 6 * grid.num_nodes
    rows = set(range(nuq)) | set((nuq + np.nonzero(np.abs(g0[nuq:nb]) >= 0.3)[0]).tolist())
    rows |= set(range(nb, g0.size))
    if not rows:
        rows = {int(np.argmax(np.abs(g0[:nb])))}
    options = SolverOptions()
    sid = drake_solver.solver_id()
    if name == "snopt":
        # the gradients are accurate to ~1e-5 (differences of the residual at the solution)
        options.SetOption(sid, "Major optimality tolerance", 1e-4)
        options.SetOption(sid, "Major feasibility tolerance", 1e-7)
        options.SetOption(sid, "Major iterations limit", 200)
        # short steps: the inverse exists only in a neighbourhood of the converged evaluations
        options.SetOption(sid, "Major step limit", 0.05)
    else:
        options.SetOption(sid, "tol", 1e-5)
        options.SetOption(sid, "constr_viol_tol", 1e-7)
        options.SetOption(sid, "max_iter", 300)
        options.SetOption(sid, "print_level", 0)
    for k, v in (solver_options or {}).items():
        options.SetOption(sid, k, v)
    xs, result, rounds = x0, None, 0
    scale = np.ones(x0.size)
    scale[-1] = _T_SCALE  # the program's variable is T / 10 s (p and T of one magnitude)
    for _ in range(max_rounds):
        rounds += 1
        sel = np.array(sorted(rows))
        bounded = sel < nb
        lb = np.where(bounded, -1.0, 1.0)
        ub = np.where(bounded, 1.0, np.inf)

        def cost(x):
            val, dx = _ValueAndGradient(x)
            J, grad, _, _, _ = ev.At(val * scale)
            if dx is None:
                return J
            return InitializeAutoDiff(np.array([J]), (grad * scale)[None, :] @ dx)[0, 0]

        def constraints(x, sel=sel):
            val, dx = _ValueAndGradient(x)
            _, _, g, jac, _ = ev.At(val * scale)
            if dx is None:
                return g[sel]
            return InitializeAutoDiff(g[sel], (jac[sel] * scale) @ dx).reshape(-1)

        prog = MathematicalProgram()
        c = prog.NewContinuousVariables(2 * n, "p")
        T = prog.NewContinuousVariables(1, "T")
        x = np.concatenate([c, T])
        Aeq = np.zeros((2, 2 * n))
        Aeq[0, 0::2] = Aeq[1, 1::2] = 1.0
        prog.AddLinearEqualityConstraint(Aeq, np.ones(2), c)
        prog.AddBoundingBoxConstraint(lo / _T_SCALE, hi / _T_SCALE, T)
        prog.AddBoundingBoxConstraint(-10.0, 10.0, c)
        prog.AddCost(cost, x, description="J(y_d) (7.32) on the exact inverse")
        prog.AddConstraint(constraints, lb, ub, x,
                           description="(7.33)-(7.34) and decoupling margin on the exact inverse")
        progress(f"exact planning with {name.upper()}: round {rounds}, {sel.size} constraint "
                 f"rows")
        result = drake_solver.Solve(prog, xs / scale, options)
        xs = result.GetSolution(x) * scale
        _, _, g, _, ok = ev.At(xs)
        viol = np.concatenate([np.abs(g[:nb]) > 1.0 + 1e-6, g[nb:] < 1.0 - 1e-6])
        new = set(np.nonzero(np.abs(g[:nb]) >= 0.9)[0].tolist())
        new |= set((nb + np.nonzero(g[nb:] <= 1.5)[0]).tolist())
        new -= rows
        if ok and not viol.any() or not new:
            break
        rows |= new
    final = EvaluateExactMove(params, problem, xs, grid,
                              min(ev.good, key=lambda e: float(np.abs(e.theta - xs).max())).z)
    gN, _ = ev.Normalized(final)
    feasible = bool(np.all(np.abs(gN[:nb]) <= 1.0 + 1e-6) and np.all(gN[nb:] >= 1.0 - 1e-6))
    pN = NormalizedCoefficients(final.theta[:-1].reshape(n, 2))
    ref = problem.Reference(params, float(final.theta[-1]), pN)
    return ExactPlanningResult(
        reference=ref, evaluation=final, solver=name,
        success=bool(result.is_success()) and feasible,
        solution_status=str(result.get_solution_result()), initial=first, start_inverse=res0,
        grid=grid, margin=float(margin), bound_fraction=float(bound_fraction),
        runtime_s=_time.perf_counter() - start, cpu_s=_time.process_time() - cpu_start,
        start_runtime_s=start_rt, num_evaluations=ev.count, num_failed=ev.failed, rounds=rounds,
        solver_result=result)
