"""Optimal tip-trajectory planning for the flexible space robot (thesis Sec. 7.5, Definition 10).

The outer stage of the two-stage problem (7.24): over the tip trajectories (7.35), minimize the
cost (7.32) subject to (7.33)-(7.34), both evaluated on the closed-form linear stable inverse of
:mod:`drake_stableinv.planning.linear_inverse`.  The program: ``MathematicalProgram`` over
``(p, T)`` with the linear equality on ``sum p``, solved by SNOPT (default) or IPOPT; gradients in
``p`` are exact, in ``T`` by central differences of the closed form.
"""

import time as _time
from dataclasses import dataclass, field

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

from drake_stableinv.exceptions import SolverUnavailableError
from drake_stableinv.planning.linear_inverse import (
    THESIS_TF_STAR_MINUS_T0,
    EvaluateTrajectory,
    LinearInverseModel,
    NormalizedCoefficients,
    PlanningProblem,
    SeriesReference,
    SinusoidCoefficients,
    TrajectoryEvaluation,
)
from drake_stableinv.robots.space_robot import SpaceRobotParams

__all__ = [
    "PlanningResult",
    "PlanTrajectory",
    "SolverAvailable",
]


def SolverAvailable(name: str) -> bool:
    """Whether ``"snopt"`` or ``"ipopt"`` is available and enabled in this Drake build.

    Parameters
    ----------
    name : {"snopt", "ipopt"}
        Case-insensitive.

    Returns
    -------
    bool

    Raises
    ------
    ValueError
        Another name.
    """
    solver = _MakeSolver(name, check=False)
    return bool(solver.available() and solver.enabled())


def _MakeSolver(name, check=True):
    name = str(name).lower()
    if name == "snopt":
        solver = SnoptSolver()
    elif name == "ipopt":
        solver = IpoptSolver()
    else:
        raise ValueError(f"unknown solver {name!r}; valid: ['snopt', 'ipopt']")
    if check and not (solver.available() and solver.enabled()):
        raise SolverUnavailableError(
            f"the {name.upper()} solver is not available in this Drake build "
            f"(available={solver.available()}, enabled={solver.enabled()})")
    return solver


@dataclass
class PlanningResult:
    """The planned trajectory, the solver's result and the constraint residuals.

    Attributes
    ----------
    reference : SeriesReference
        The planned ``y_d`` (7.35).
    evaluation : TrajectoryEvaluation
        Cost terms, norms, maxima and residuals at the optimum.
    solver : str
    success : bool
        The solver reported success and the optimum is feasible (residuals <= 1e-6).
    solver_result : pydrake.solvers.MathematicalProgramResult
    solution_status : str
    initial : TrajectoryEvaluation
        The starting point.
    runtime_s : float
        Wall time of the solve [s].
    cpu_s : float
        Process CPU time of the solve [s] (independent of the machine's load).
    num_evaluations : int
        Closed-form basis evaluations (durations) during the solve.
    """

    reference: SeriesReference
    evaluation: TrajectoryEvaluation
    solver: str
    success: bool
    solver_result: object = field(repr=False)
    solution_status: str
    initial: TrajectoryEvaluation
    runtime_s: float
    num_evaluations: int
    cpu_s: float = 0.0

    @property
    def tf_minus_t0(self) -> float:
        """The planned duration ``T = tf - t0`` [s]."""
        return self.evaluation.tf_minus_t0

    @property
    def p(self) -> np.ndarray:
        """The planned coefficients ``(n, 2)`` of (7.35)."""
        return self.evaluation.p

    @property
    def cost(self) -> float:
        """The cost (7.32) at the optimum."""
        return self.evaluation.cost


def _ValueAndGradient(x):
    """``(value, dvalue/dx_input)`` of an AutoDiff or float vector."""
    x = np.asarray(x)
    if x.dtype == object:
        return ExtractValue(x).reshape(-1), ExtractGradient(x)
    return x.astype(float), None


class _Objective:
    """Cost and sampled constraints of the program, with a cache of the closed form and its
    T-derivative (fourth-order central differences of the closed form, step ``1e-3 T``)."""

    def __init__(self, model: LinearInverseModel, rows: np.ndarray):
        self.model = model
        self.rows = np.asarray(rows, dtype=int)
        self.count = 0
        self._cache = {}

    def Data(self, T):
        key = float(T)
        if key not in self._cache:
            if len(self._cache) > 16:
                self._cache.clear()
            m = self.model
            h = 1e-3 * key
            # constraint k is the same sample (fixed tau, or fixed offset from t0 / tf) at T + d
            B = {d: m.Basis(key + d * h) for d in (-2, -1, 1, 2)}
            S, Qu, Qq = m.Basis(key)

            def D(i):
                return (8.0 * (B[1][i] - B[-1][i]) - (B[2][i] - B[-2][i])) / (12.0 * h)

            self._cache[key] = (S, Qu, Qq, D(0), D(1), D(2))
            self.count += 1
        return self._cache[key]

    def Cost(self, x):
        val, dx = _ValueAndGradient(x)
        prob = self.model.problem
        T, c = val[-1], val[:-1]
        _, Qu, Qq, _, dQu, dQq = self.Data(T)
        J, grad = prob.w_t * T, np.zeros(val.size)
        grad[-1] = prob.w_t
        for w, Q, dQ in ((prob.w_u, Qu, dQu), (prob.w_q, Qq, dQq)):
            nrm = np.sqrt(max(c @ Q @ c, 1e-300))
            J += w * nrm
            grad[:-1] += w * (Q @ c) / nrm
            grad[-1] += w * (c @ dQ @ c) / (2 * nrm)
        if dx is None:
            return J
        return InitializeAutoDiff(np.array([J]), grad[None, :] @ dx)[0, 0]

    def Constraints(self, x):
        val, dx = _ValueAndGradient(x)
        T, c = val[-1], val[:-1]
        S, _, _, dS, _, _ = self.Data(T)
        Sn = _Normalized(self.model, S)[self.rows]
        g = Sn @ c
        if dx is None:
            return g
        JT = (_Normalized(self.model, dS)[self.rows] @ c)[:, None]
        return InitializeAutoDiff(g, np.hstack([Sn, JT]) @ dx).reshape(-1)


def _Normalized(model, S):
    """Signals ``(9, K, 2n)`` divided by their bounds, as rows ``(9 K, 2n)``."""
    return (S / model.scales[:, None, None]).reshape(-1, S.shape[-1])


def _AllConstraints(model, T, c):
    S, _, _ = model.Basis(T)
    return _Normalized(model, S) @ c


def PlanTrajectory(params: SpaceRobotParams | None = None,
                   problem: PlanningProblem | None = None, *, solver: str = "snopt",
                   initial_duration: float = THESIS_TF_STAR_MINUS_T0, initial_p=None,
                   model: LinearInverseModel | None = None,
                   solver_options: dict | None = None, max_rounds: int = 8) -> PlanningResult:
    """Solve the trajectory-planning problem (Definition 10) with ``MathematicalProgram``.

    The sampled constraints are handled by constraint exchange: each round solves the program
    with the samples whose normalized value ``|g| / eps`` exceeded ``0.5`` at the start or ``0.9``
    at any previous solution (warm-started); it stops when the solution satisfies *all* samples,
    so the result is the optimum of the fully sampled problem.

    Parameters
    ----------
    params : SpaceRobotParams, optional
        Default: the thesis's robot.
    problem : PlanningProblem, optional
        Default: the thesis's problem (Sec. 7.5.1).
    solver : {"snopt", "ipopt"}
    initial_duration : float
        Starting ``T = tf - t0`` [s] (10.6, the thesis's optimum).
    initial_p : (n, 2) array_like, optional
        Starting coefficients; default the sinusoid (7.70).
    model : LinearInverseModel, optional
        Precomputed closed form (must match ``params`` and ``problem``).
    solver_options : dict, optional
        Extra solver options ``{name: value}``.
    max_rounds : int
        Maximum constraint-exchange rounds.

    Returns
    -------
    PlanningResult

    Raises
    ------
    SolverUnavailableError
        The solver is not available in this Drake build.
    """
    params = SpaceRobotParams() if params is None else params
    problem = PlanningProblem() if problem is None else problem
    name = str(solver).lower()
    drake_solver = _MakeSolver(name)
    if model is None or model.params != params or model.problem != problem:
        model = LinearInverseModel(params, problem)
    n = problem.num_terms
    p0 = SinusoidCoefficients(n) if initial_p is None else np.asarray(initial_p, dtype=float)
    p0 = p0.reshape(n, 2)
    T0 = float(np.clip(initial_duration, *problem.duration_bounds))
    options = SolverOptions()
    sid = drake_solver.solver_id()
    if name == "snopt":
        options.SetOption(sid, "Major optimality tolerance", 1e-9)
        options.SetOption(sid, "Major feasibility tolerance", 1e-10)
        options.SetOption(sid, "Major iterations limit", 500)
    else:
        options.SetOption(sid, "tol", 1e-10)
        options.SetOption(sid, "constr_viol_tol", 1e-10)
        options.SetOption(sid, "max_iter", 1000)
        options.SetOption(sid, "print_level", 0)
    for k, v in (solver_options or {}).items():
        options.SetOption(sid, k, v)
    initial = EvaluateTrajectory(params, problem, T0, p0, model=model)
    x0 = np.concatenate([p0.reshape(-1), [T0]])
    g0 = np.abs(_AllConstraints(model, T0, x0[:-1]))
    rows = set(np.nonzero(g0 >= 0.5)[0].tolist())
    if not rows:
        rows = {int(np.argmax(g0))}
    start = _time.perf_counter()
    cpu_start = _time.process_time()
    count = 0
    result = None
    for _ in range(max_rounds):
        obj = _Objective(model, np.array(sorted(rows)))
        prog = MathematicalProgram()
        c = prog.NewContinuousVariables(2 * n, "p")
        T = prog.NewContinuousVariables(1, "T")
        x = np.concatenate([c, T])
        Aeq = np.zeros((2, 2 * n))
        Aeq[0, 0::2] = Aeq[1, 1::2] = 1.0
        prog.AddLinearEqualityConstraint(Aeq, np.ones(2), c)
        prog.AddBoundingBoxConstraint(problem.duration_bounds[0], problem.duration_bounds[1], T)
        prog.AddBoundingBoxConstraint(-10.0, 10.0, c)
        prog.AddCost(obj.Cost, x, description="J(y_d) (7.32)")
        num = len(obj.rows)
        prog.AddConstraint(obj.Constraints, -np.ones(num), np.ones(num), x,
                           description="(7.33)-(7.34) on samples")
        prog.SetInitialGuess(x, x0)
        result = drake_solver.Solve(prog, x0, options)
        count += obj.count
        xs = result.GetSolution(x)
        g = np.abs(_AllConstraints(model, float(xs[-1]), xs[:-1]))
        new = set(np.nonzero(g >= 0.9)[0].tolist()) - rows
        x0 = xs
        if not new and g.max() <= 1.0 + 1e-9:
            break
        rows |= new
    runtime = _time.perf_counter() - start
    cpu = _time.process_time() - cpu_start
    xs = x0
    ps = xs[:-1].reshape(n, 2)
    if abs(ps.sum(axis=0) - 1).max() < 1e-7:
        ps = NormalizedCoefficients(ps)
    Ts = float(xs[-1])
    ev = EvaluateTrajectory(params, problem, Ts, ps, model=model)
    ok = bool(result.is_success()) and ev.feasible
    ref = problem.Reference(params, Ts, ps) if abs(ps.sum(axis=0) - 1).max() < 1e-9 else None
    return PlanningResult(
        reference=ref, evaluation=ev, solver=name, success=ok, solver_result=result,
        solution_status=str(result.get_solution_result()), initial=initial, runtime_s=runtime,
        num_evaluations=count, cpu_s=cpu)
