"""The trajectory-optimization baseline of issue 9: minimum-energy exact tracking by Drake's
``DirectCollocation`` (or ``DirectTranscription``) with SNOPT or IPOPT.

What a user without a stable-inversion engine would pose for a feedforward of a flexible,
non-minimum-phase robot is the thesis's (OCP I) (3.23)-(3.24): on a window ``[t_a, t_b]`` with
``N`` uniform knots ``t_k``,

    minimize    sum_k w_k |u_k|^2                 (trapezoidal rule of  int |u|^2 dt)
    subject to  the plant's dynamics (Hermite-Simpson collocation of DirectCollocation, or the
                explicit Euler steps of DirectTranscription),
                x(t_a) = x_eq                      (at rest: (3.24)'s x(t~0) = 0),
                C q_k = y_d(t_k)                   for every knot with t_k >= t_a + T_free,

the final state free.  ``x(t_a)`` is fixed at the start equilibrium: with it free, the optimizer
starts the unactuated modes with energy that costs nothing (measured for the flexible joint at 200
knots: the platform starts at 14.8 m/s).  The short *free* interval ``[t_a, t_a + T_free]`` of
(OCP I) (``t~0 < t-bar0``, default 1 s) lets the input steer the state from rest onto the stable
inverse's pre-actuation state; on the stable inverse's own window (which starts where that
state has decayed to the tolerance) it hardly matters: for the flexible joint at 200 knots,
``T_free = 0`` and ``1 s`` give the same replay error and input norm to three digits (measured).
The output is linear in the state for both robots (``y = C q``, ``C`` from
``plant.OutputMatrix()``), so the tracking constraints are linear equalities on the knot states.
Only ``y_k`` is constrained, not ``C v_k = ydot_d(t_k)`` as well: for relative degree 2 the
velocity conditions together with the output rows of the Hermite-Simpson defects would be
``2 (N - 1)`` conditions on the ``N`` inputs.  The cost is one quadratic cost per knot (constant
Hessian) rather than ``AddRunningCost`` (which multiplies by the time-step variables); the time
steps are fixed (``minimum = maximum``), so the program is a quadratic cost under nonlinear
equality constraints.  Costs are scaled to O(1) (divided by the window length); angles [rad],
torques [N m] and deflections are all O(1) or smaller, so no further variable scaling is applied.

Solvers: SNOPT (Drake's 7.4 wheel; no time limit) and IPOPT (limited-memory Hessian: Drake
provides no second derivatives; ``max_wall_time`` = the caller's budget), both at optimality /
feasibility tolerance ``1e-6``, matched to the accuracy the knot counts reach: for the flexible
joint, 1e-6 and 1e-8 give the same replay error to three digits at 400 and 800 knots, and 1e-6
and 1e-7 at 1600 knots (1.04e-6 rad), while IPOPT takes 5-10x longer at 1e-8 (2.2 s vs 11.2 s
at 400 knots, 1.6 s vs 16 s at 800; measured on 2 loaded cores).

Initial guess: the rigid move (each knot at the rest configuration of the desired output, its
velocity from ``ydot_d``; ``u = 0``), which needs no knowledge of the inverse.

The plant is the very object the stable inverse is computed for: DirectCollocation converts it to
AutoDiffXd and evaluates its Python ``DoCalcTimeDerivatives`` at every knot and midpoint.
"""

import os
import re
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.planning import DirectCollocation, DirectTranscription
from pydrake.solvers import IpoptSolver, SnoptSolver, SolverOptions
from pydrake.trajectories import PiecewisePolynomial

__all__ = ["CollocationResult", "SolveMinEnergyCollocation", "SolverAvailable", "TRANSCRIPTIONS"]

TRANSCRIPTIONS = ("collocation", "transcription")


@dataclass
class CollocationResult:
    """Solution of the minimum-energy exact-tracking program.

    Attributes
    ----------
    solver : str
        ``"snopt"`` or ``"ipopt"``.
    transcription : str
        ``"collocation"`` (DirectCollocation) or ``"transcription"`` (DirectTranscription).
    num_knots : int
    success : bool
        Drake's ``is_success()`` (SNOPT info 1-3, IPOPT "Success" or "Solved to acceptable
        level").
    converged : bool
        Converged to the requested tolerances: SNOPT info 1, IPOPT "Success" (``success`` also
        accepts SNOPT's "requested accuracy could not be achieved" and IPOPT's "acceptable
        point").
    status : str
        Drake's ``SolutionResult`` (and the solver's own code).
    time_s : float
        Wall time of ``Solve`` [s] (program construction excluded; see ``setup_s``).
    cpu_s : float
        Process CPU time of ``Solve`` [s] (less sensitive to the machine's load).
    setup_s : float
        Wall time of building the program [s].
    iterations : int or None
        IPOPT's iteration count (None for SNOPT, whose Drake wrapper does not report it).
    evaluations : int
        Evaluations of the program's functions (counted by a callback at every evaluation point).
    times : (N,) ndarray
        Knot times [s].
    x : (n, N) ndarray
    u : (m, N) ndarray
    u_traj, x_traj : PiecewisePolynomial
        The solution's input (first-order hold; zero-order hold for DirectTranscription) and state
        (cubic Hermite; first-order hold for DirectTranscription).
    max_output_residual : float
        ``max_k |C q_k - y_d(t_k)|`` at the solution [rad].
    info : dict
    """

    solver: str
    transcription: str
    num_knots: int
    success: bool
    converged: bool
    status: str
    time_s: float
    cpu_s: float
    setup_s: float
    iterations: int | None
    evaluations: int
    times: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_traj: PiecewisePolynomial
    x_traj: PiecewisePolynomial
    max_output_residual: float
    info: dict = field(default_factory=dict)

    @property
    def initial_state(self) -> np.ndarray:
        """``x(t_a)`` of the solution, ``(n,)``."""
        return self.x[:, 0].copy()

    def MakeFeedforwardSource(self):
        """A ``TrajectorySource`` of the input (duck-types ``StableInverseResult``)."""
        from pydrake.systems.primitives import TrajectorySource

        return TrajectorySource(self.u_traj)

    def MakeDesiredStateSource(self):
        """A ``TrajectorySource`` of the state trajectory."""
        from pydrake.systems.primitives import TrajectorySource

        return TrajectorySource(self.x_traj)

    @property
    def u_d(self):
        return self.u_traj

    @property
    def x_d(self):
        return self.x_traj


def SolverAvailable(name: str) -> bool:
    """Whether ``"snopt"`` / ``"ipopt"`` is available and enabled in this Drake build."""
    s = _Solver(name)
    return bool(s.available() and s.enabled())


def _Solver(name):
    name = str(name).lower()
    if name == "snopt":
        return SnoptSolver()
    if name == "ipopt":
        return IpoptSolver()
    raise ValueError(f"unknown solver {name!r}; valid: ['snopt', 'ipopt']")


def SolveMinEnergyCollocation(plant, context, reference, window, num_knots, *, rest_map,
                              output_matrix=None, input_port="u", initial_state="rest",
                              solver="snopt", transcription="collocation", free_time=1.0,
                              tolerance=1e-6, max_iterations=3000, time_limit=60.0,
                              initial_guess=None, solver_options=None) -> CollocationResult:
    """Minimum-energy exact tracking of ``reference`` by direct collocation (module docstring).

    Parameters
    ----------
    plant : System
        A mechanical plant with state ``[q, v]``, convertible to AutoDiffXd.
    context : Context
        A context of ``plant`` at the start equilibrium: its state is ``x(t_a)``.
    reference : drake_stableinv.trajectories.Reference
    window : (t_a, t_b)
        [s].
    num_knots : int
        ``N >= 3``.
    output_matrix : (n_y, n_q) ndarray, optional
        ``C`` of ``y = C q``; default ``plant.OutputMatrix()``.
    input_port : str or int
        The input port (name or index).
    initial_state : {"rest", "free"}
        ``"rest"``: ``x(t_a)`` is the context's state, with the free interval ``T_free``
        ((OCP I)); ``"free"``: ``x(t_a)`` free and the output constrained at every knot.
    rest_map : (n_q, n_y) ndarray
        ``q = rest_map @ y`` is the rest configuration with output ``y`` (the rigid initial
        guess: flexible coordinates zero).
    solver : {"snopt", "ipopt"}
    free_time : float
        ``T_free`` [s]: no output constraint on ``[t_a, t_a + T_free)``.
    transcription : {"collocation", "transcription"}
        ``DirectCollocation`` (Hermite-Simpson, first-order-hold input) or
        ``DirectTranscription`` (explicit Euler, zero-order hold).
    tolerance : float
        Optimality / feasibility tolerance of the solver.
    max_iterations : int
        SNOPT major iterations / IPOPT iterations.
    time_limit : float
        IPOPT's wall-time limit [s] (``max_wall_time``); SNOPT 7.4 of the Drake wheel has none
        (the callers skip larger sizes once a solve exceeds the budget).
    initial_guess : (x_traj, u_traj), optional
        Override of the rigid guess (``PiecewisePolynomial``s on the window's time).
    solver_options : dict, optional
        Extra solver options ``{name: value}`` (override the ones above).

    Returns
    -------
    CollocationResult
    """
    if transcription not in TRANSCRIPTIONS:
        raise ValueError(f"transcription must be one of {TRANSCRIPTIONS}, got {transcription!r}")
    if num_knots < 3:
        raise ValueError(f"num_knots must be >= 3, got {num_knots}")
    drake_solver = _Solver(solver)
    if not (drake_solver.available() and drake_solver.enabled()):
        raise RuntimeError(f"{solver} is not available in this Drake build")
    t_a, t_b = float(window[0]), float(window[1])
    h = (t_b - t_a) / (num_knots - 1)
    if initial_state not in ("rest", "free"):
        raise ValueError(f"initial_state must be 'rest' or 'free', got {initial_state!r}")
    u_port = (plant.GetInputPort(input_port) if isinstance(input_port, str)
              else plant.get_input_port(int(input_port)))
    C = np.atleast_2d(plant.OutputMatrix() if output_matrix is None else output_matrix)
    ny, nq = C.shape
    n = 2 * nq
    m = u_port.size()
    G = np.asarray(rest_map, dtype=float).reshape(nq, ny)

    tic = time.perf_counter()
    ctx = context.Clone()
    if transcription == "collocation":
        trajopt = DirectCollocation(plant, ctx, num_knots, h, h, input_port_index=u_port.get_index())
    else:
        trajopt = DirectTranscription(plant, ctx, num_knots, DirectTranscription.TimeStep(h),
                                      input_port_index=u_port.get_index())
    prog = trajopt.prog()
    times = t_a + h * np.arange(num_knots)
    Y = reference.Derivatives(times, 1)  # (2, ny, N): y_d and ydot_d (for the guess)
    A_out = np.hstack([C, np.zeros((ny, nq))])
    w = np.full(num_knots, h)
    w[0] = w[-1] = h / 2
    if transcription == "transcription":
        w = np.full(num_knots, h)
        w[-1] = 0.0  # zero-order hold: u_(N-1) is unused
    # scale the cost to O(1): the weights only scale the problem
    w = w / (t_b - t_a)
    first = 0
    if initial_state == "rest":
        x_eq = context.get_continuous_state_vector().CopyToVector()
        prog.AddBoundingBoxConstraint(x_eq, x_eq, trajopt.initial_state())
        first = int(np.searchsorted(times, t_a + free_time - 1e-9 * h))
    for k in range(num_knots):
        xk = trajopt.state(k)
        if k >= first:
            prog.AddLinearEqualityConstraint(A_out, Y[0, :, k], xk)
        if w[k] > 0:
            prog.AddQuadraticCost(2.0 * w[k] * np.eye(m), np.zeros(m), trajopt.input(k),
                                  is_convex=True)
        else:
            prog.AddBoundingBoxConstraint(0.0, 0.0, trajopt.input(k))

    if initial_guess is None:
        q_g = G @ Y[0]
        v_g = G @ Y[1]
        x_guess = PiecewisePolynomial.FirstOrderHold(times, np.vstack([q_g, v_g]))
        u_guess = PiecewisePolynomial.FirstOrderHold(times, np.zeros((m, num_knots)))
    else:
        x_guess, u_guess = initial_guess
    if transcription == "collocation":
        # the program's time runs from 0
        u_guess = u_guess.Clone()
        x_guess = x_guess.Clone()
        u_guess.shiftRight(-t_a)
        x_guess.shiftRight(-t_a)
        trajopt.SetInitialTrajectory(u_guess, x_guess)
    else:
        for k in range(num_knots):
            prog.SetInitialGuess(trajopt.state(k), x_guess.value(times[k]).ravel())
            prog.SetInitialGuess(trajopt.input(k), u_guess.value(times[k]).ravel())

    count = [0]
    x_all = prog.decision_variables()[:1]

    def _Count(_):
        count[0] += 1

    prog.AddVisualizationCallback(_Count, x_all)

    options = SolverOptions()
    sid = drake_solver.solver_id()
    log_path = None
    if solver == "snopt":
        options.SetOption(sid, "Major optimality tolerance", tolerance)
        options.SetOption(sid, "Major feasibility tolerance", tolerance)
        options.SetOption(sid, "Major iterations limit", int(max_iterations))
        options.SetOption(sid, "Iterations limit", int(50 * max_iterations + 10000))
        options.SetOption(sid, "Superbasics limit", int(prog.num_vars() + 10))
    else:
        fd, log_path = tempfile.mkstemp(prefix="ipopt_", suffix=".log")
        os.close(fd)
        options.SetOption(sid, "tol", tolerance)
        options.SetOption(sid, "constr_viol_tol", tolerance)
        options.SetOption(sid, "max_iter", int(max_iterations))
        options.SetOption(sid, "hessian_approximation", "limited-memory")  # no Hessians in Drake
        options.SetOption(sid, "max_wall_time", float(time_limit))
        options.SetOption(sid, "print_level", 0)
        options.SetOption(sid, "output_file", log_path)
        options.SetOption(sid, "file_print_level", 3)
    for key, value in (solver_options or {}).items():
        options.SetOption(sid, key, value)
    setup = time.perf_counter() - tic

    tic, cpu = time.perf_counter(), time.process_time()
    result = drake_solver.Solve(prog, None, options)
    elapsed, cpu = time.perf_counter() - tic, time.process_time() - cpu

    iterations = None
    if log_path is not None:
        try:
            with open(log_path, encoding="utf-8", errors="replace") as f:
                match = re.search(r"Number of Iterations\.+:\s*(\d+)", f.read())
            iterations = int(match.group(1)) if match else None
        finally:
            os.unlink(log_path)
    details = result.get_solver_details()
    if solver == "snopt":
        status = f"{result.get_solution_result().name} (SNOPT info {int(details.info)})"
        converged = bool(result.is_success()) and int(details.info) == 1
    else:
        text = details.ConvertStatusToString()
        status = f"{result.get_solution_result().name} (IPOPT {text})"
        converged = bool(result.is_success()) and text == "Success"
    x = trajopt.GetStateSamples(result)
    u = trajopt.GetInputSamples(result)
    if transcription == "collocation":
        # the program's time starts at 0: shift to the window
        u_traj = trajopt.ReconstructInputTrajectory(result)
        x_traj = trajopt.ReconstructStateTrajectory(result)
        u_traj.shiftRight(t_a)
        x_traj.shiftRight(t_a)
    else:
        u_traj = PiecewisePolynomial.ZeroOrderHold(times, u)
        x_traj = PiecewisePolynomial.FirstOrderHold(times, x)
    residual = float(np.abs(C @ x[:nq, first:] - Y[0][:, first:]).max())
    return CollocationResult(
        solver=solver, transcription=transcription, num_knots=int(num_knots),
        success=bool(result.is_success()), converged=converged, status=status, time_s=elapsed,
        cpu_s=cpu, setup_s=setup,
        iterations=iterations, evaluations=int(count[0]), times=times, x=x, u=u, u_traj=u_traj,
        x_traj=x_traj, max_output_residual=residual,
        info={"num_vars": int(prog.num_vars()), "time_step": h,
              "free_time": float(free_time) if first else 0.0, "initial_state": initial_state,
              "cost": float(result.get_optimal_cost()), "n": n})
