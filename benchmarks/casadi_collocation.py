"""The CasADi peer of issue 17: the same minimum-energy exact-tracking program as
:mod:`benchmarks.collocation`, posed with CasADi (SX expressions, exact Hessian) and solved by
IPOPT with MUMPS, as a controls researcher would write it.

On a window ``[t_a, t_b]`` with ``N`` uniform knots (thesis (OCP I) (3.23)-(3.24)):

    minimize    sum_k w_k |u_k|^2 / (t_b - t_a)      (trapezoidal rule of int |u|^2 dt)
    subject to  Hermite-Simpson collocation of xdot = f(x, u) between the knots (compressed form,
                first-order-hold input, as Drake's DirectCollocation),
                x(t_a) = x_eq,
                C q_k = y_d(t_k)                      for every knot with t_k >= t_a + T_free.

The plant's equations come from the plant itself: its ``MassMatrix(q)``, ``BiasTerm(q, v)`` and
``InputMatrix()`` evaluated on Drake ``Expression`` s (the plants are scalar-generic) and
translated to CasADi ``SX`` node by node (:func:`ToCasadi`), so that
``xdot = [v; M(q)^-1 (B u - c(q, v))]`` is the plant's to round-off (checked by
:func:`CheckDynamics`).  The solve time is that of a second call of the already built IPOPT
solver from the same (rigid) initial guess: building the expressions, their derivatives and the
solver (``setup_s``) is excluded, as a user solving the same problem repeatedly would amortize it.

A MultibodyPlant does not give CasADi its equations this way; for the cart-pole they are written
in closed form from the plant's parameters (:mod:`benchmarks.cart_pole`) and passed as
``dynamics``, checked against the plant the same way.
"""

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.symbolic import Expression, MakeVectorVariable
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.inversion.codegen import _Emit

__all__ = ["CasadiAvailable", "CasadiResult", "SolveMinEnergyCasadi", "ToCasadi", "CheckDynamics",
           "RunCasadi", "CasadiRatios", "CASADI_MISSING"]

#: Why the CasADi cases are missing when the optional package is not installed.
CASADI_MISSING = ("casadi is not installed (the optional benchmark dependency: "
                  "pip install 'drake-stableinv[bench]' or pip install casadi)")
#: Solves shorter than this [s] are timed best of SHORT_REPEATS (as the other baselines).
SHORT_S = 2.0
SHORT_REPEATS = 3


def CasadiAvailable() -> bool:
    """Whether the optional ``casadi`` package (the ``bench`` extra) is installed."""
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


class _CasadiMath:
    """The ``math`` functions of a generated straight-line program, on CasADi SX."""

    def __init__(self, ca):
        self.sin, self.cos, self.tan = ca.sin, ca.cos, ca.tan
        self.asin, self.acos, self.atan, self.atan2 = ca.asin, ca.acos, ca.atan, ca.atan2
        self.exp, self.log, self.sqrt = ca.exp, ca.log, ca.sqrt
        self.sinh, self.cosh, self.tanh = ca.sinh, ca.cosh, ca.tanh
        self.pow = ca.power
        self.ceil, self.floor = ca.ceil, ca.floor


def ToCasadi(expressions, variables, symbols):
    """Drake ``Expression`` s as CasADi ``SX``, common subexpressions shared.

    Parameters
    ----------
    expressions : sequence of Expression or float
    variables : sequence of pydrake.symbolic.Variable
        The free variables of ``expressions``.
    symbols : casadi.SX
        Column of the same length: what each variable becomes.

    Returns
    -------
    list of casadi.SX
    """
    import casadi as ca

    from drake_stableinv.inversion.codegen import _ToScalar

    index = {v.get_id(): i for i, v in enumerate(variables)}
    lines, outs = _Emit([e if isinstance(e, Expression) else Expression(e) for e in expressions],
                        index)
    body = "\n".join(f"    {name} = {_ToScalar(code)}" for name, code in lines)
    src = f"def _f(X):\n{body}\n    return [{', '.join(_ToScalar(o) for o in outs)}]\n"
    namespace = {"math": _CasadiMath(ca), "abs": ca.fabs, "_fmin": ca.fmin, "_fmax": ca.fmax}
    exec(compile(src, "<casadi program>", "exec"), namespace)  # noqa: S102
    return namespace["_f"]([symbols[i] for i in range(symbols.shape[0])])


def _Dynamics(plant):
    """CasADi ``Function`` ``f(x, u) -> xdot`` of a mechanical plant (``[q, v]`` state)."""
    import casadi as ca

    nq = plant.num_positions()
    sym = plant.ToSymbolic()
    q, v = MakeVectorVariable(nq, "q"), MakeVectorVariable(nq, "v")
    M = np.asarray(sym.MassMatrix(np.array([Expression(a) for a in q])), dtype=object)
    c = np.asarray(sym.BiasTerm(np.array([Expression(a) for a in q]),
                                np.array([Expression(a) for a in v])), dtype=object)
    B = np.asarray(plant.InputMatrix(), dtype=float)
    m = B.shape[1]
    x = ca.SX.sym("x", 2 * nq)
    u = ca.SX.sym("u", m)
    vals = ToCasadi(list(M.ravel()) + list(c.ravel()), list(q) + list(v), x)
    M_sx = ca.reshape(ca.vertcat(*vals[: nq * nq]), nq, nq).T  # row-major -> CasADi's columns
    c_sx = ca.vertcat(*vals[nq * nq:])
    acc = ca.solve(M_sx, ca.mtimes(ca.DM(B), u) - c_sx)
    return ca.Function("f", [x, u], [ca.vertcat(x[nq:], acc)]), nq, m


def CheckDynamics(plant, context, num_points: int = 20, seed: int = 0, *, dynamics=None,
                  input_port="u", spread=0.3) -> float:
    """Largest relative difference of the CasADi dynamics from the plant's own
    (``EvalTimeDerivatives``) at random states and inputs near the context's state.

    ``dynamics``: ``(f, n_q, m)`` (e.g. :func:`benchmarks.cart_pole.CasadiCartPole`), default
    the plant's own equations (:func:`_Dynamics`); ``input_port``: the plant's input (name or
    index); ``spread``: the standard deviation of the states around the context's [rad, m, /s],
    and of the inputs."""
    f, nq, m = _Dynamics(plant) if dynamics is None else dynamics
    port = (plant.GetInputPort(input_port) if isinstance(input_port, str)
            else plant.get_input_port(int(input_port)))
    rng = np.random.default_rng(seed)
    ctx = context.Clone()
    x0 = context.get_continuous_state_vector().CopyToVector()
    worst = 0.0
    for _ in range(num_points):
        x = x0 + spread * rng.standard_normal(2 * nq)
        u = (spread / 0.3) * rng.standard_normal(m)
        ctx.SetContinuousState(x)
        port.FixValue(ctx, u)
        ref = plant.EvalTimeDerivatives(ctx).CopyToVector()
        ours = np.asarray(f(x, u)).ravel()
        worst = max(worst, float(np.abs(ours - ref).max() / (1.0 + np.abs(ref).max())))
    return worst


@dataclass
class CasadiResult:
    """Solution of the CasADi program (duck-types the ``u_d`` / ``x_d`` of a stable inverse).

    Attributes
    ----------
    num_knots : int
    success : bool
        IPOPT's ``success`` (``Solve_Succeeded`` or ``Solved_To_Acceptable_Level``).
    converged : bool
        ``Solve_Succeeded``.
    status : str
    time_s, cpu_s : float
        Wall and process CPU time of the timed solve after the first (best of ``repeats``) [s].
    first_solve_s : float
        The first solve [s] (IPOPT's own set-up on first use).
    setup_s : float
        Building the expressions, the NLP and the solver [s].
    iterations : int
    times : (N,) ndarray
    x : (n, N) ndarray
    u : (m, N) ndarray
    u_d, x_d : PiecewisePolynomial
        First-order-hold input, cubic-Hermite state (the knot derivatives from the dynamics).
    max_output_residual : float
    info : dict
    """

    num_knots: int
    success: bool
    converged: bool
    status: str
    time_s: float
    cpu_s: float
    first_solve_s: float
    setup_s: float
    iterations: int
    times: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_d: PiecewisePolynomial
    x_d: PiecewisePolynomial
    max_output_residual: float
    info: dict = field(default_factory=dict)
    #: ``solve()``: the same solve again on the built solver (the paired re-timing of
    #: :mod:`benchmarks.run` repeats it next to our inverse); returns CasADi's solution dict.
    solve: object = None
    #: ``trajectories(solution dict) -> (u_d, x_d)``: the Drake trajectories of a solve, as
    #: ``u_d`` / ``x_d`` above are made.
    trajectories: object = None


def SolveMinEnergyCasadi(plant, context, reference, window, num_knots, *, rest_map,
                         output_matrix=None, free_time=1.0, tolerance=1e-6,
                         max_iterations=3000, time_limit=60.0, repeats=1,
                         repeat_below_s=math.inf, dynamics=None) -> CasadiResult:
    """Minimum-energy exact tracking of ``reference`` with CasADi + IPOPT (module docstring).

    Parameters
    ----------
    plant : System
        A mechanical plant (``num_positions``, ``MassMatrix``, ``BiasTerm``, ``InputMatrix``,
        ``OutputMatrix``; state ``[q, v]``) that converts to ``Expression``.
    context : Context
        At the start equilibrium: its state is ``x(t_a)``.
    reference : drake_stableinv.trajectories.Reference
    window : (t_a, t_b)
        [s].
    num_knots : int
        ``N >= 3``.
    rest_map : (n_q, n_y) ndarray
        ``q = q_eq + rest_map @ (y - C q_eq)`` at rest (the rigid initial guess; ``q_eq`` the
        context's configuration, zero for the Ch. 5 and Ch. 6 robots).
    output_matrix : (n_y, n_q) ndarray, optional
        ``C`` of ``y = C q``; default ``plant.OutputMatrix()``.
    free_time : float
        ``T_free`` [s]: no output constraint on ``[t_a, t_a + T_free)``.
    tolerance : float
        IPOPT's ``tol`` and ``constr_viol_tol``.
    max_iterations : int
    time_limit : float
        IPOPT's ``max_wall_time`` [s].
    repeats : int
        Timed solves after the first (each from the same initial guess), while the best is
        under ``repeat_below_s`` [s] (at least one); ``time_s`` and ``cpu_s`` are the best of
        them, the solution is the last one's.
    repeat_below_s : float
    dynamics : (casadi.Function, int, int), optional
        ``(f(x, u) -> xdot, n_q, m)`` for a plant whose equations CasADi cannot take from the
        plant itself (e.g. a MultibodyPlant: :func:`benchmarks.cart_pole.CasadiCartPole`);
        default :func:`_Dynamics` (``plant.ToSymbolic()``'s ``MassMatrix`` and ``BiasTerm``).

    Returns
    -------
    CasadiResult
    """
    import casadi as ca

    if num_knots < 3:
        raise ValueError(f"num_knots must be >= 3, got {num_knots}")
    tic = time.perf_counter()
    t_a, t_b = float(window[0]), float(window[1])
    N = int(num_knots)
    h = (t_b - t_a) / (N - 1)
    times = t_a + h * np.arange(N)
    f, nq, m = _Dynamics(plant) if dynamics is None else dynamics
    n = 2 * nq
    C = np.atleast_2d(plant.OutputMatrix() if output_matrix is None else output_matrix)
    G = np.asarray(rest_map, dtype=float).reshape(nq, C.shape[0])
    X = ca.SX.sym("X", n, N)
    U = ca.SX.sym("U", m, N)
    F = f.map(N)(X, U)
    Xk, Xk1, Fk, Fk1 = X[:, :-1], X[:, 1:], F[:, :-1], F[:, 1:]
    Xc = 0.5 * (Xk + Xk1) + (h / 8.0) * (Fk - Fk1)
    Uc = 0.5 * (U[:, :-1] + U[:, 1:])
    Fc = f.map(N - 1)(Xc, Uc)
    defects = Xk1 - Xk - (h / 6.0) * (Fk + 4.0 * Fc + Fk1)
    x_eq = context.get_continuous_state_vector().CopyToVector()
    first = int(np.searchsorted(times, t_a + free_time - 1e-9 * h))
    Y = reference.Derivatives(times, 1)
    outputs = ca.mtimes(ca.DM(C), X[:nq, first:]) - ca.DM(Y[0][:, first:])
    w = np.full(N, h)
    w[0] = w[-1] = h / 2
    w = w / (t_b - t_a)
    cost = ca.sum2(ca.DM(w[None, :]) * ca.sum1(U * U))
    g = ca.vertcat(ca.vec(defects), X[:, 0] - ca.DM(x_eq), ca.vec(outputs))
    nlp = {"x": ca.vertcat(ca.vec(X), ca.vec(U)), "f": cost, "g": g}
    solver = ca.nlpsol("solver", "ipopt", nlp, {
        "ipopt.tol": tolerance, "ipopt.constr_viol_tol": tolerance,
        "ipopt.max_iter": int(max_iterations), "ipopt.max_wall_time": float(time_limit),
        "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
        "ipopt.linear_solver": "mumps"})
    setup = time.perf_counter() - tic
    q_eq = x_eq[:nq]
    q_rest = q_eq[:, None] + G @ (Y[0] - (C @ q_eq)[:, None])  # G @ Y[0] where q_eq = 0
    x0 = np.concatenate([np.vstack([q_rest, G @ Y[1]]).ravel(order="F"), np.zeros(m * N)])
    zeros = np.zeros(g.shape[0])
    tic = time.perf_counter()
    solver(x0=x0, lbg=zeros, ubg=zeros)
    first_solve = time.perf_counter() - tic
    elapsed = cpu = math.inf
    calls = 0
    while calls < 1 or (calls < repeats and elapsed < repeat_below_s):
        calls += 1
        tic, cpu0 = time.perf_counter(), time.process_time()
        sol = solver(x0=x0, lbg=zeros, ubg=zeros)
        elapsed = min(elapsed, time.perf_counter() - tic)
        cpu = min(cpu, time.process_time() - cpu0)
    stats = solver.stats()

    def arrays(solution):
        z = np.asarray(solution["x"]).ravel()
        x = z[: n * N].reshape(N, n).T
        u = z[n * N:].reshape(N, m).T
        return x, u, np.asarray(f.map(N)(x, u))

    def trajectories(solution):
        x, u, xdot = arrays(solution)
        return (PiecewisePolynomial.FirstOrderHold(times, u),
                PiecewisePolynomial.CubicHermite(times, x, xdot))

    x, u, xdot = arrays(sol)
    residual = float(np.abs(C @ x[:nq, first:] - Y[0][:, first:]).max())
    status = str(stats.get("return_status"))
    return CasadiResult(
        num_knots=N, success=bool(stats.get("success")),
        converged=status == "Solve_Succeeded", status=status, time_s=elapsed, cpu_s=cpu,
        first_solve_s=first_solve, setup_s=setup, iterations=int(stats.get("iter_count", -1)),
        times=times, x=x, u=u, u_d=PiecewisePolynomial.FirstOrderHold(times, u),
        x_d=PiecewisePolynomial.CubicHermite(times, x, xdot),
        max_output_residual=residual,
        info={"num_vars": int(nlp["x"].shape[0]), "time_step": h,
              "free_time": float(free_time) if first else 0.0,
              "cost": float(sol["f"]), "n": n, "transcription": "hermite-simpson",
              "expressions": "SX", "hessian": "exact"},
        solve=lambda: solver(x0=x0, lbg=zeros, ubg=zeros), trajectories=trajectories)


def RunCasadi(robot, knots, window, cases, skipped, replay, *, budget_s=60.0, tolerance=1e-6,
              progress=print, recalls=None):
    """CasADi + IPOPT at each of ``knots`` on ``robot`` (a :class:`benchmarks.run.Robot`), one
    row per solve appended to ``cases`` (``kind`` ``"casadi"``, method ``"casadi+ipopt"``).

    Parameters
    ----------
    robot : benchmarks.run.Robot
        Its ``casadi_model`` (``None``: the plant's own equations, :func:`_Dynamics`; else a
        callable returning ``(f, n_q, m)``), ``output_matrix`` and ``input_port`` are used.
    knots : sequence of int
    window : (t_a, t_b)
        [s], the window of our inverse.
    cases, skipped : list
        The report's rows and its skipped sizes (``{"robot", "method", "N", "reason"}``): all
        sizes when casadi is not installed (:data:`CASADI_MISSING`), the rest once a solve took
        longer than ``budget_s``.
    replay : callable(u_traj, x0, x_traj) -> (max_error, runtime_s, u_l2)
        The accuracy measurement shared with the other methods (``benchmarks.run.Replay`` on
        the window, ``x_traj`` for a robot replayed around its state, and the input's L2 norm).
    budget_s : float
        IPOPT's wall-time limit [s].
    tolerance : float
        IPOPT's ``tol`` and ``constr_viol_tol``.
    progress : callable(str)
    recalls : dict, optional
        Filled with ``id(row) -> (solve, trajectories)`` (:attr:`CasadiResult.solve`,
        :attr:`CasadiResult.trajectories`) for every row appended.
    """
    name = "casadi+ipopt"
    if not knots:
        return
    if not CasadiAvailable():
        skipped.append({"robot": robot.name, "method": name, "N": list(knots),
                        "reason": CASADI_MISSING})
        progress(f"[{robot.name}] {name}: skipped ({CASADI_MISSING})")
        return
    model = getattr(robot, "casadi_model", None)
    dynamics = None if model is None else model()
    check = CheckDynamics(robot.plant, robot.context, num_points=5, dynamics=dynamics,
                          input_port=getattr(robot, "input_port", "u"))
    for i, N in enumerate(knots):
        # short solves best of SHORT_REPEATS, like the other baselines
        sol = SolveMinEnergyCasadi(robot.plant, robot.context, robot.reference, window, N,
                                   rest_map=robot.rest_map,
                                   output_matrix=getattr(robot, "output_matrix", None),
                                   tolerance=tolerance, time_limit=budget_s,
                                   repeats=SHORT_REPEATS, repeat_below_s=SHORT_S,
                                   dynamics=dynamics)
        err, replay_s, u_l2 = replay(sol.u_d, sol.x[:, 0], sol.x_d)
        cases.append({
            "robot": robot.name, "kind": "casadi", "method": name, "N": int(N),
            "time_s": sol.time_s, "cpu_s": sol.cpu_s, "first_solve_s": sol.first_solve_s,
            "setup_s": sol.setup_s, "iterations": sol.iterations, "evaluations": None,
            "replay_max_error": err, "u_l2": u_l2, "success": sol.success,
            "converged": sol.converged, "status": sol.status,
            "within_budget": sol.time_s <= budget_s, "num_vars": sol.info["num_vars"],
            "time_step": sol.info["time_step"], "cost": sol.info["cost"],
            "output_residual": sol.max_output_residual, "dynamics_check": check,
            "replay_s": replay_s})
        if recalls is not None:
            recalls[id(cases[-1])] = (sol.solve, sol.trajectories)
        progress(f"[{robot.name}] {name:13s} N = {N:5d}  solve {sol.time_s:7.3f} s (set-up "
                 f"{sol.setup_s:.2f} s)  {sol.status}  iterations {sol.iterations}  replay "
                 f"{err:.2e}")
        if sol.time_s > budget_s and i + 1 < len(knots):
            skipped.append({"robot": robot.name, "method": name, "N": list(knots[i + 1:]),
                            "reason": f"the previous solve took {sol.time_s:.1f} s > budget "
                            f"{budget_s:.0f} s"})
            break


def CasadiRatios(robot_name, cases, budget_s=60.0):
    """CasADi's solve time over our inverse's at equal or better replay accuracy.

    For the coarsest (largest replay error) and the finest (smallest) CasADi solve that
    succeeded within ``budget_s``: our cheapest ``auto`` inverse whose replay error is no larger
    (among the replayed sizes), and the ratio of the times.  ``None`` when none of ours is as
    accurate (then the ``..._reference`` entry says so).

    Returns
    -------
    dict
        ``casadi_over_inverse_coarsest``, ``casadi_over_inverse_finest`` (float or None; of the
        wall times), ``casadi_over_inverse_cpu_coarsest`` / ``_finest`` (the same pairs' process
        CPU times: less sensitive to a loaded machine), and ``casadi_reference_coarsest`` /
        ``_finest``: the pairs (``casadi``, ``inverse``: ``N``, ``time_s``, ``cpu_s``,
        ``replay_max_error``; ``casadi`` also ``setup_s``, ``iterations``).
    """
    def replayed(c):
        e = c.get("replay_max_error")
        return e is not None and math.isfinite(e)

    ours = [c for c in cases if c["robot"] == robot_name and c["kind"] == "inverse"
            and c["method"] == "auto" and c.get("success") and replayed(c)]
    theirs = [c for c in cases if c["robot"] == robot_name and c["kind"] == "casadi"
              and c.get("success") and c["time_s"] <= budget_s and replayed(c)]
    out = {}
    for which, pick in (("coarsest", max), ("finest", min)):
        out[f"casadi_over_inverse_{which}"] = None
        out[f"casadi_over_inverse_cpu_{which}"] = None
        out[f"casadi_reference_{which}"] = None
        if not theirs:
            continue
        c = pick(theirs, key=lambda r: r["replay_max_error"])
        ref = {"casadi": {k: c[k] for k in ("N", "time_s", "cpu_s", "setup_s", "iterations",
                                            "replay_max_error")}}
        ok = [r for r in ours if r["replay_max_error"] <= c["replay_max_error"]]
        if ok:
            r = min(ok, key=lambda r: r["time_s"])
            ref["inverse"] = {k: r[k] for k in ("N", "time_s", "cpu_s", "iterations",
                                                "replay_max_error")}
            out[f"casadi_over_inverse_{which}"] = c["time_s"] / r["time_s"]
            out[f"casadi_over_inverse_cpu_{which}"] = c["cpu_s"] / r["cpu_s"]
        else:
            ref["inverse"] = None
            ref["note"] = "no inverse of ours as accurate among the replayed sizes"
        out[f"casadi_reference_{which}"] = ref
    return out


if __name__ == "__main__":  # pragma: no cover - a quick look: the flexible joint at a few sizes
    import sys

    sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent.parent))
    from benchmarks.run import MakeRobot, Replay

    robot = MakeRobot("flexible-joint")
    r0 = __import__("drake_stableinv").ComputeStableInverse(
        robot.plant, robot.reference, context=robot.context, output_port_index="y")
    print("dynamics vs plant:", CheckDynamics(robot.plant, robot.context))
    for N in (100, 400):
        res = SolveMinEnergyCasadi(robot.plant, robot.context, robot.reference, r0.window, N,
                                   rest_map=robot.rest_map)
        err, _ = Replay(robot, res.u_d, res.x[:, 0], r0.window)
        print(N, res.status, f"solve {res.time_s:.3f} s (first {res.first_solve_s:.3f}, setup "
              f"{res.setup_s:.2f}) iterations {res.iterations} replay {err:.2e}"
              f" {math.isfinite(err)}")
