"""All benchmarks of issues 9 and 17: the stable-inversion engine against trajectory optimization
(Drake's and CasADi's), against one closed-loop simulation, its scaling, and the Ch. 7 planning
solvers.

::

    python benchmarks/run.py [--quick | --tiny] [--json PATH] [--markdown PATH] [--closed-loop]
                             [--robot flexible-joint|two-link|cart-pole ...]
                             [--only inverse|collocation|casadi|planning ...]

For the flexible-joint robot (Ch. 5, reference (5.34): 0 -> 2 rad on [1, 2] s) and the two-link
flexible arm (Ch. 6, cycloidal move of both tips from the straight arm by 0.5 rad on [0, 1] s),
the same rest-to-rest move on the same window ``[t_a, t_b]`` (the stable inverse's default window
for tolerance 1e-8, currently [-2.01, 15.16] s and [-6.40, 6.98] s) and the same plant object;
and for Drake's MultibodyPlant cart-pole (:mod:`benchmarks.cart_pole`: the shipped SDF, the pole
upright, output the cart position [m], the cart moved by 0.5 m on [0, 2] s, window
[-4.16, 6.16] s) the inverse and CasADi parts (no Drake collocation; the closed-loop simulation
with an LQR around ``x_d``, ``runge_kutta3`` at 1e-6):

- **Our inverse**: ``ComputeStableInverse`` with ``method`` ``"auto"`` and each of ``"sweep"``,
  ``"min_energy"``, ``"linear"`` (the exact inverse of the linearization, not of the nonlinear
  plant) at ``N/32 ... 8N`` samples (``N`` from the engine's default time step).  Best of ``k``
  warm calls, at least 5 for calls under 0.2 s (the first call on a plant also compiles its
  symbolic equations: reported as ``inverse_first_call_s`` in ``ratios``).  ``"min_energy"`` is run with
  ``reference_dynamics="auto"`` (the mechanical construction, as the other methods use; its own
  default is the general ``"system"`` construction, not measured here).  Besides these uniform
  grids, the default call (``tolerance`` only: the error-controlled mesh and the closed-form
  tails) on the same window at each of ``Settings.tolerances``: rows with ``mesh ==
  "adaptive"``, replayed like the others and taking part in every comparison at equal accuracy.
- **Trajectory optimization**: ``DirectCollocation`` + SNOPT and + IPOPT (and, in the full run,
  ``DirectTranscription``) on the thesis's minimum-energy exact-tracking problem (OCP I)
  (:mod:`benchmarks.collocation`) at growing numbers of knots, while a solve is expected to
  finish within the budget (60 s; IPOPT is stopped there, SNOPT 7.4 has no time limit, so a
  size is skipped when the power law through the previous two solves predicts more; solves
  under 2 s are timed best of 3, like our short calls).  Every
  solve is a case, failures included (``success``, ``converged`` and the solver's ``status``);
  skipped sizes are listed in ``collocation_skipped``.
- **CasADi** (issue 17; the optional ``bench`` extra, skipped with the reason when ``casadi`` is
  not installed): the same program posed with CasADi SX expressions and an exact Hessian,
  IPOPT + MUMPS (:mod:`benchmarks.casadi_collocation`), at ``casadi_knots``; the solve time is
  that of a second ``solve()`` on the already built solver (best of 3 under 2 s), the building
  (``setup_s``) excluded.  ``ratios[robot].casadi_over_inverse_coarsest`` / ``_finest``: its
  least / most accurate solve within the budget over our cheapest ``auto`` inverse at least as
  accurate (:func:`benchmarks.casadi_collocation.CasadiRatios`).  Each such pair (CasADi's solve
  and our up to three cheapest runs as accurate) is then timed again in turns in one loop
  (``..._paired_coarsest`` / ``_finest``, :func:`PairedCasadiRatios`): minutes apart the
  machine's speed can drift by 2x; the goal ``casadi_5x`` is judged on the paired ratios.
- **Accuracy, measured the same way for all**: the input (our cubic-Hermite ``u_d``, or the
  collocation's first-order hold) replayed open loop through a fresh copy of the plant from the
  solution's own initial state ``x(t_a)`` with Drake's ``runge_kutta5`` at accuracy 1e-10 (1e-8
  in ``--tiny``); ``max |y - y_d|`` on a uniform 5 ms grid over the window (50 ms in ``--tiny``);
  ``||u||_L2 = sqrt(int |u|^2 dt)`` on a 1 ms grid.  ``auto`` is replayed at every size (for the
  comparison at equal accuracy), the other methods at the base size.  The cart-pole is open-loop
  unstable (an error grows like ``e^(4.65 t)``): its inputs are replayed with an LQR
  ``u = u_d - K (x - x_d)`` around the solution's own ``x_d`` (:mod:`benchmarks.cart_pole`;
  ``replay`` in the report).  The two thesis robots have free
  rigid-body modes (open loop the joint angles integrate any input error twice), so
  ``--closed-loop`` also replays the base-size inverses and every collocation in closed loop
  with the thesis's PD gains (5.41) / (6.70) around the solution's own ``x(t)`` (Approach II).
- **Ratio to one closed-loop simulation** (per robot): the inverse (``auto``, ``N``) against one
  Drake simulation of the tracking loop over the window (flexible joint: PD (5.41), ``radau3`` at
  1e-6, the Ch. 5 experiment's settings; arm: PD (6.69)-(6.70), ``runge_kutta3`` at 1e-6, the
  Ch. 6 experiment's), best of ``k``, measured alternately in one process.
- **Collocation over inverse at equal or better accuracy** (per robot): for every collocation
  solve that succeeded within the budget, its time over the fastest ``auto`` inverse whose
  replay error is no larger; the smallest such ratio (the best collocation set-up), with the
  pair it comes from (:func:`Ratios`).
- **Scaling**: the exponent ``p`` of ``time ~ N^p`` fitted (least squares on logs) over N, 2N,
  4N, 8N (full; the sizes run in the other modes) and, for collocation, over the solves that
  succeeded within the budget; of the wall time (``scaling_exponent``, the goal) and of the
  process CPU time (``scaling_exponent_cpu_per_robot``: less sensitive to a loaded machine).
- **Planning (Ch. 7)**: ``PlanTrajectory`` with SNOPT and with IPOPT from the same start; time,
  CPU time, evaluations of the closed form, and the optimum each reaches.

Writes the markdown tables to stdout (and ``--markdown PATH``), progress to stderr, and a JSON
object (``--json PATH``) with ``cases`` (list of ``{"robot", "method", "N", "time_s",
"replay_max_error", "u_l2", ...}``), ``replay`` (per robot: how it is replayed), ``ratios`` (per
robot: ``inverse_over_simulation``, ``collocation_over_inverse``, ...), ``scaling_exponent`` (per
method: the largest over the robots; per robot in ``scaling_exponent_per_robot``),
``collocation_skipped``, ``planning`` and ``goals``.  Sizes at which the engine raises (e.g.
``PreviewWindowError`` at coarse steps on the fixed window) are cases with ``success`` False and
the error as ``status``; for ``"auto"`` such a size is retried with the decay tolerance
``COARSE_TOLERANCE`` (status ``ok (tolerance 1e-06)``), as a user who needs only that grid's
accuracy would do; so is every method whose a-posteriori error estimate exceeds what the default
tolerance promises (``AccuracyError``), with a tolerance of the estimate / 100.  ``--quick`` (a few
minutes) uses ``N/32 ... N`` and collocations up to 800 / 480 knots; ``--tiny`` (the smoke test,
under a minute) ``N/8, N/4``, one collocation size, and a 50 ms slice for the simulation.
"""

import argparse
import dataclasses
import functools
import importlib.metadata
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource  # noqa: E402

import drake_stableinv as dsi  # noqa: E402
from benchmarks.cart_pole import (  # noqa: E402
    AddLqrLoop,
    CartPoleParams,
    CasadiCartPole,
    LqrGain,
    LqrTrackingDiagram,
    MakeCartPole,
)
from benchmarks.casadi_collocation import CasadiRatios, RunCasadi  # noqa: E402
from benchmarks.collocation import SolveMinEnergyCollocation, SolverAvailable  # noqa: E402
from drake_stableinv.chapters.ch5 import (  # noqa: E402
    FlexibleJointGains,
    MakeStartContext,
    MakeTrackingDiagram,
)
from drake_stableinv.chapters.ch6 import (  # noqa: E402
    MakeTrackingDiagram as MakeTwoLinkTrackingDiagram,
)
from drake_stableinv.chapters.ch6 import TwoLinkGains  # noqa: E402
from drake_stableinv.exceptions import (  # noqa: E402
    AccuracyError,
    PreviewWindowError,
    StableInversionError,
)
from drake_stableinv.robots.flexible_arm import FlexibleArm, TwoLinkParams  # noqa: E402
from drake_stableinv.robots.flexible_joint import FlexibleJointPlant, ThesisReference  # noqa: E402
from drake_stableinv.simulation import SimulateDiagram  # noqa: E402
from drake_stableinv.trajectories import Cycloidal  # noqa: E402

__all__ = ["Robot", "MakeRobot", "ROBOTS", "METHODS", "Replay", "Run", "main"]

ROBOTS = ("flexible-joint", "two-link", "cart-pole")
#: Our methods; options passed to ComputeStableInverse for each.
METHODS = {
    "auto": {},
    "sweep": {},
    "min_energy": {"reference_dynamics": "auto"},
    "linear": {},
}
SECTIONS = ("inverse", "collocation", "casadi", "planning")

REPLAY_ACCURACY = 1e-11
REPLAY_PERIOD = 5e-3
L2_PERIOD = 1e-3
CL_ACCURACY = 1e-6
COLLOCATION_BUDGET_S = 60.0
#: Decay tolerance of ``"auto"`` on grids too coarse for the default 1e-8 (see the inverse loop).
COARSE_TOLERANCE = 1e-6
#: Optimality / feasibility tolerance of the collocation solvers (see benchmarks.collocation).
COLLOCATION_TOLERANCE = 1e-6
#: Inverse calls shorter than this [s] are timed best of at least SHORT_REPEATS.
SHORT_S = 0.2
SHORT_REPEATS = 5
#: The paired re-timing of the CasADi race (:func:`PairedCasadiRatios`): seconds per pair,
#: rounds at least / at most, and our candidates per pair.
PAIRED_TARGET_S = 8.0
PAIRED_MIN_ROUNDS = 5
PAIRED_MAX_ROUNDS = 25
PAIRED_CANDIDATES = 3
#: Best of this many calls for each part of :func:`PairedBudget` (process CPU time).
BUDGET_REPEATS = 9
#: The goal's factor: CasADi's solve over ours.
CASADI_FACTOR = 5.0
#: Collocation solves shorter than this [s] are timed best of COLLOCATION_REPEATS.
COLLOCATION_SHORT_S = 2.0
COLLOCATION_REPEATS = 3


# ------------------------------------------------------------------------------------------
# the two robots
# ------------------------------------------------------------------------------------------


@dataclass
class Robot:
    """One benchmark robot: the plant object shared by all methods, and how to simulate it.

    Attributes
    ----------
    name : str
    plant : System
        The plant object every method uses (inverse and collocation).
    context : Context
        Start equilibrium (state, ``u = 0``).
    reference : Reference
    rest_map : (n_q, n_y) ndarray
        ``q = rest_map @ y`` at rest (the collocation's rigid initial guess).
    make_plant : callable
        A fresh plant with the same parameters (a System belongs to one Diagram).
    tracking_diagram : callable(solution) -> (diagram, loggers)
        The closed loop with the thesis's PD gains around ``solution.u_d``, ``solution.x_d``.
    cl_integrator : str
        Integrator of the closed-loop simulation (the timing reference).
    cl_replay_integrator : str, cl_replay_accuracy : float
        Integrator and accuracy of the closed-loop replay (accuracy measurement).
    input_port : str
        The plant's input (``"u"``; a MultibodyPlant diagram's ``"actuation"``).
    output_matrix : (n_y, n_q) ndarray or None
        ``C`` of ``y = C q`` for the CasADi program (None: ``plant.OutputMatrix()``).
    casadi_model : callable or None
        ``() -> (f, n_q, m)``: the CasADi dynamics (None: from the plant's own symbolic
        equations, :func:`benchmarks.casadi_collocation._Dynamics`).
    replay_gain : (m, n) ndarray or None
        For an open-loop unstable plant: :func:`Replay` closes ``u = u_d - K (x - x_d)`` with
        this ``K`` around the solution's own ``x_d`` (None: open loop).
    replay_accuracy_scale : float
        :func:`Replay`'s integrator accuracy is the settings' times this (the cart-pole: 0.01;
        at 1e-10 the kinks of a first-order-hold input of 800 knots or more cost it up to
        1.6e-7 m of its replay error, at 1e-12 it is within 2e-9 m of its value at 1e-13).
    """

    name: str
    plant: object
    context: object
    reference: object
    rest_map: np.ndarray
    make_plant: object
    tracking_diagram: object
    cl_integrator: str
    cl_replay_integrator: str
    cl_replay_accuracy: float
    input_port: str = "u"
    output_matrix: np.ndarray = None
    casadi_model: object = None
    replay_gain: np.ndarray = None
    replay_accuracy_scale: float = 1.0


def MakeRobot(name: str) -> Robot:
    """The benchmark case ``name`` (``"flexible-joint"``, ``"two-link"`` or ``"cart-pole"``)."""
    if name == "flexible-joint":
        plant = FlexibleJointPlant()
        context = MakeStartContext(plant, 0.0)

        def tracking(solution):
            td = MakeTrackingDiagram(FlexibleJointPlant(), solution, FlexibleJointGains())
            return td.diagram, td.loggers

        rest = np.array([[0.0], [0.0], [1.0], [1.0], [0.0]])  # theta_l = theta_r = y
        return Robot(name, plant, context, ThesisReference(), rest,
                     FlexibleJointPlant, tracking, "radau3", "radau3", CL_ACCURACY)
    if name == "two-link":
        params = TwoLinkParams().ToArmParams()
        plant = FlexibleArm(params)
        context = plant.CreateDefaultContext()
        plant.GetInputPort("u").FixValue(context, np.zeros(2))
        nq = params.num_positions
        S = np.zeros((2, nq))
        S[0, 0] = S[1, 1] = 1.0

        def tracking(solution):  # PD (6.69) with the thesis's gains (6.70)
            td = MakeTwoLinkTrackingDiagram(FlexibleArm(params), solution, TwoLinkGains())
            return td.diagram, td.loggers

        rest = S.T.copy()  # theta = y, flexible coordinates 0
        return Robot(name, plant, context, Cycloidal(0.0, 1.0, [0.0, 0.0], [0.5, 0.5]), rest,
                     lambda: FlexibleArm(params), tracking, "runge_kutta3", "runge_kutta5", 1e-10)
    if name == "cart-pole":
        diagram, mbp, context = MakeCartPole()
        params = CartPoleParams.FromPlant(mbp)
        C = np.zeros((1, 2))
        C[0, params.x_index] = 1.0
        K = LqrGain(diagram, context)
        return Robot(name, diagram, context, Cycloidal(0.0, 2.0, [0.0], [0.5]), C.T.copy(),
                     lambda: MakeCartPole()[0], lambda solution: LqrTrackingDiagram(solution, K),
                     "runge_kutta3", "runge_kutta5", 1e-10, input_port="actuation",
                     output_matrix=C, casadi_model=lambda: CasadiCartPole(params), replay_gain=K,
                     replay_accuracy_scale=0.01)
    raise ValueError(f"unknown robot {name!r}; valid: {list(ROBOTS)}")


# ------------------------------------------------------------------------------------------
# measurements
# ------------------------------------------------------------------------------------------


def _L2(u_traj, window):
    t = np.arange(window[0], window[1] + 0.5 * L2_PERIOD, L2_PERIOD)
    t = t[t <= window[1]]
    sq = np.sum(np.atleast_2d(u_traj.vector_values(t)) ** 2, axis=0)
    return float(math.sqrt(max(0.0, float(np.trapezoid(sq, t)))))


def Replay(robot: Robot, u_traj, x0, window, accuracy=REPLAY_ACCURACY, period=REPLAY_PERIOD,
           x_traj=None):
    """Open-loop replay of ``u_traj`` from ``x0`` at ``t_a`` (module docstring); for a robot with a
    ``replay_gain`` ``K`` (the open-loop unstable cart-pole) ``u = u_d - K (x - x_d)`` around the
    solution's own ``x_traj``.  The integrator's accuracy is ``accuracy`` times the robot's
    ``replay_accuracy_scale``.

    Returns
    -------
    (max_error, runtime_s) : (float, float)
        ``max |y - y_d|`` over the window on the 5 ms grid [rad; m for the cart-pole] (``inf``
        when the simulation fails or diverges; None in the JSON), and the simulation's wall
        time [s].

    Raises
    ------
    ValueError
        ``x_traj`` missing for a robot with a ``replay_gain``.
    """
    t_a, t_b = window
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", robot.make_plant())
    if robot.replay_gain is None:
        src = b.AddNamedSystem("u", TrajectorySource(u_traj))
        b.Connect(src.get_output_port(), plant.GetInputPort(robot.input_port))
    elif x_traj is None:
        raise ValueError(f"{robot.name} is open-loop unstable: its replay needs the solution's "
                         "state trajectory (x_traj) for the stabilizing feedback")
    else:
        AddLqrLoop(b, plant, robot.replay_gain, u_traj, x_traj)
    loggers = {"y": LogVectorOutput(plant.GetOutputPort("y"), b, period)}
    diagram = b.Build()
    tic = time.perf_counter()
    try:  # SimulateDiagram also logs the part of the window before t = 0
        log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b, initial_state=x0,
                              accuracy=accuracy * robot.replay_accuracy_scale,
                              integrator="runge_kutta5", max_step=0.01)
    except RuntimeError as exc:  # e.g. the integrator's step size collapsed: a diverged replay
        _Progress(f"[{robot.name}] replay failed: {exc}")
        return math.inf, time.perf_counter() - tic
    elapsed = log.runtime_s
    t, y = log.times, log.data["y"]
    err = float(np.abs(y - robot.reference.value(t)).max())
    if not math.isfinite(err):
        err = math.inf
    return err, elapsed


def ClosedLoop(robot: Robot, solution, window, *, replay: bool, span=None):
    """One closed-loop simulation over the window from the solution's ``x(t_a)``.

    ``replay=False``: the timing reference (``cl_integrator`` at 1e-6); ``replay=True``: the
    accuracy measurement (``cl_replay_integrator``, ``cl_replay_accuracy``).  ``span``: simulate
    this ``(start, end)`` instead of the window.  Returns ``(max |y - y_d|, runtime_s)``.
    """
    t_a, t_b = window if span is None else span
    diagram, loggers = robot.tracking_diagram(solution)
    integrator = robot.cl_replay_integrator if replay else robot.cl_integrator
    accuracy = robot.cl_replay_accuracy if replay else CL_ACCURACY
    x0 = solution.x_d.value(t_a).ravel()
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=t_b, initial_state=x0,
                          integrator=integrator, accuracy=accuracy)
    err = float(np.abs(log.data["y"] - robot.reference.value(log.times)).max())
    return err, log.runtime_s


def _InverseCall(robot: Robot, method: str, window, time_step, tolerance=None):
    """The call :func:`TimeInverse` times, as a callable without arguments (the paired re-timing,
    :func:`PairedCasadiRatios`, repeats it); ``time_step`` None: the error-controlled mesh,
    ``tolerance`` None: the engine's default."""
    extra = {} if tolerance is None else {"tolerance": tolerance}
    if time_step is not None:  # None: the default call's error-controlled mesh
        extra["time_step"] = time_step
    return functools.partial(dsi.ComputeStableInverse, robot.plant, robot.reference,
                             context=robot.context, output_port_index="y", method=method,
                             window=window, **METHODS[method], **extra)


def TimeInverse(robot: Robot, method: str, window, time_step, repeats: int, tolerance=None,
                short_repeats=True):
    """Best-of-``repeats`` wall and process CPU times [s] of ``ComputeStableInverse``, and the
    last result: ``(wall_s, cpu_s, result, calls)``; ``tolerance`` None is the engine's default.

    With ``short_repeats``, calls under :data:`SHORT_S` are repeated to at least
    :data:`SHORT_REPEATS` (a few ms of load would otherwise decide the comparison at the
    coarsest accuracy)."""
    best, best_cpu, result = np.inf, np.inf, None
    call = _InverseCall(robot, method, window, time_step, tolerance)
    calls = 0
    while calls < repeats or (short_repeats and best < SHORT_S and calls < SHORT_REPEATS):
        calls += 1
        tic, cpu = time.perf_counter(), time.process_time()
        new = call()
        best = min(best, time.perf_counter() - tic)
        best_cpu = min(best_cpu, time.process_time() - cpu)
        # replaced after the clock stops: freeing the previous result's trajectories (Drake
        # polynomials, ~5 us per sample) is not part of this call
        result = new
    return best, best_cpu, result, calls


def FitExponent(sizes, times):
    """Least-squares slope of ``log time`` against ``log N`` (None for fewer than 2 points)."""
    sizes = np.asarray(sizes, dtype=float)
    times = np.asarray(times, dtype=float)
    ok = np.isfinite(times) & (times > 0)
    if np.count_nonzero(ok) < 2 or np.unique(sizes[ok]).size < 2:
        return None
    return float(np.polyfit(np.log(sizes[ok]), np.log(times[ok]), 1)[0])


@dataclass(frozen=True)
class Settings:
    """Sizes, repeats and accuracies of a run.

    Attributes
    ----------
    label : str
    factors : tuple of float
        Multiples of the default number of samples ``N`` at which every method runs.
    fit_factors : tuple of float
        The subset of ``factors`` used to fit the scaling exponent (the issue's N, 2N, 4N, 8N).
    repeats_base, repeats_scaling : int
        Best-of-k at the base size (1 or the largest factor; also the closed-loop simulation)
        and at the other sizes.
    knots : dict
        ``robot -> {(transcription, solver): knot counts}`` of the trajectory optimization.
    replay_all_sizes : bool
        Replay ``auto`` at every size (for the comparison at equal accuracy); every method is
        replayed at the base size.
    replay_accuracy : float
        Target accuracy of the open-loop replay's ``runge_kutta5``.
    replay_period : float
        The uniform grid of the replay's output error [s].
    closed_loop_replay : bool
        Also replay the base-size inverses and the collocations in closed loop.
    simulation_span : str
        ``"window"``, or ``"slice"`` (``[t0, t0 + 0.05 s]``: the smoke test only).
    planning_repeats : int
    budget_s : float
        A collocation solve "finishes within" this [s] (IPOPT's wall-time limit; larger knot
        counts are skipped once a solve is predicted to exceed it).
    casadi_knots : dict
        ``robot -> knot counts`` of the CasADi + IPOPT peer (:mod:`benchmarks.casadi_collocation`).
    tolerances : tuple of float
        The default call (error-controlled mesh, no ``time_step``) on the common window at each
        of these ``tolerance`` values, replayed: rows with ``mesh == "adaptive"``.
    paired_target_s : float
        Seconds per pair of the CasADi race's paired re-timing (:func:`PairedCasadiRatios`).
    """

    label: str
    factors: tuple
    fit_factors: tuple
    repeats_base: int
    repeats_scaling: int
    knots: dict
    replay_all_sizes: bool
    replay_accuracy: float
    replay_period: float
    closed_loop_replay: bool
    simulation_span: str
    planning_repeats: int
    budget_s: float = COLLOCATION_BUDGET_S
    casadi_knots: dict = dataclasses.field(default_factory=dict)
    tolerances: tuple = ()
    paired_target_s: float = PAIRED_TARGET_S


FULL = Settings(
    "full", (1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1, 2, 4, 8), (1, 2, 4, 8), 3, 3,
    {"flexible-joint": {("collocation", "snopt"): (100, 200, 400, 800, 1600),
                        ("collocation", "ipopt"): (100, 200, 400, 800, 1600, 3200),
                        ("transcription", "snopt"): (400, 800)},
     "two-link": {("collocation", "snopt"): (60, 120, 240, 480, 960),
                  ("collocation", "ipopt"): (60, 120, 240, 480, 960, 1920),
                  ("transcription", "ipopt"): (240, 480)}},
    True, 1e-10, REPLAY_PERIOD, False, "window", 2,
    casadi_knots={"flexible-joint": (100, 200, 400, 800, 1600), "two-link": (60, 120, 240),
                  "cart-pole": (100, 200, 400, 800, 1600)},
    tolerances=(1e-2, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8))
QUICK = Settings(
    "quick", (1 / 32, 1 / 16, 1 / 8, 1 / 4, 1 / 2, 1), (1 / 4, 1 / 2, 1), 3, 2,
    {"flexible-joint": {("collocation", "snopt"): (100, 200, 400),
                        ("collocation", "ipopt"): (100, 200, 400, 800)},
     "two-link": {("collocation", "snopt"): (60, 120, 240),
                  ("collocation", "ipopt"): (60, 120, 240, 480)}},
    True, 1e-10, REPLAY_PERIOD, False, "window", 1,
    casadi_knots={"flexible-joint": (100, 400, 800), "two-link": (60, 120),
                  "cart-pole": (100, 400, 800)},
    tolerances=(1e-2, 1e-4, 1e-6, 1e-8))
TINY = Settings(
    "tiny", (1 / 8, 1 / 4), (1 / 8, 1 / 4), 1, 1,
    {"flexible-joint": {("collocation", "snopt"): (100,), ("collocation", "ipopt"): (100,)},
     "two-link": {("collocation", "ipopt"): (120,)}},
    False, 1e-8, 0.05, False, "slice", 1,
    casadi_knots={"flexible-joint": (100,), "cart-pole": (100,)}, tolerances=(1e-2,),
    paired_target_s=0.5)


def _Progress(msg):
    print(msg, file=sys.stderr, flush=True)


def RunInverse(robot: Robot, settings: Settings, cases: list, progress=_Progress,
               recalls=None) -> dict:
    """Our inverse at every size and method, and the closed-loop simulation, side by side.

    Appends one row per (method, size) to ``cases``; returns the timing record of the robot.
    ``recalls`` (a dict) gets ``id(row) -> call`` (:func:`_InverseCall`) for every ``auto`` row.
    """
    probe_tic = time.perf_counter()
    # the uniform grid's default step: the base of the scaling study in N
    probe = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                     output_port_index="y", method="auto", mesh="uniform")
    cold = time.perf_counter() - probe_tic  # includes compiling the model's symbolic equations
    window = tuple(float(t) for t in probe.window)
    h0 = float(probe.info["time_step"])
    n0 = int(probe.times.size)
    progress(f"[{robot.name}] window [{window[0]:.3f}, {window[1]:.3f}] s, default step "
             f"{h0:.3g} s (N = {n0}), first call {cold:.2f} s")
    # The timing reference: our inverse at the base size and one closed-loop simulation,
    # alternately, best of k (the machine's load changes slowly: side by side is fair).
    base = 1 if 1 in settings.factors else max(settings.factors)
    inv_best, inv_cpu, sim_best, sim_err = np.inf, np.inf, np.inf, None
    result = base_tolerance = None
    span = window
    if settings.simulation_span == "slice":
        span = (robot.reference.t0, robot.reference.t0 + 0.05)
    for _ in range(settings.repeats_base):
        # one call per turn: best of k against the simulation's best of k
        # retried like every other size where the grid is too coarse for the default tolerance
        # (the cart-pole at the --tiny base size); the tolerance found is kept for the next turns
        t_inv, c_inv, result, _, base_tolerance = _TimeWithRetry(
            robot, "auto", window, h0 / base, 1, short_repeats=False, tolerance=base_tolerance)
        inv_best, inv_cpu = min(inv_best, t_inv), min(inv_cpu, c_inv)
        sim_err, t_sim = ClosedLoop(robot, result, window, replay=False, span=span)
        sim_best = min(sim_best, t_sim)
    progress(f"[{robot.name}] auto {inv_best:.3f} s vs one closed-loop simulation "
             f"{sim_best:.3f} s (ratio {inv_best / sim_best:.3f})")
    timing = {"inverse_s": inv_best, "inverse_first_call_s": cold, "simulation_s": sim_best,
              "simulation_integrator": robot.cl_integrator, "simulation_accuracy": CL_ACCURACY,
              "simulation_max_error": sim_err, "simulation_span": list(span),
              "window": list(window), "default_time_step": h0,
              "default_N": n0, "base_N": int(result.times.size), "base_factor": base}
    rows = {}
    for method in METHODS:
        for f in settings.factors:
            k = settings.repeats_base if f == base else settings.repeats_scaling
            tic = time.perf_counter()
            tolerance = None
            try:
                if method == "auto" and f == base:
                    t, cpu, res, tolerance = inv_best, inv_cpu, result, base_tolerance
                else:
                    t, cpu, res, k, tolerance = _TimeWithRetry(robot, method, window, h0 / f, k)
            except StableInversionError as exc:  # a result too: recorded, not hidden
                if f == base:
                    raise
                row = {"robot": robot.name, "kind": "inverse", "method": method, "used": None,
                       "N": int(round((window[1] - window[0]) * f / h0)) + 1,
                       "factor": float(f), "time_s": time.perf_counter() - tic, "repeats": 1,
                       "iterations": None, "evaluations": None, "replay_max_error": None,
                       "u_l2": None, "time_step": float(h0 / f), "success": False,
                       "status": f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}"}
                cases.append(row)
                progress(f"[{robot.name}] {method:10s} step {h0 / f:.3g} s: {row['status']}")
                continue
            err = replay_s = None
            if f == base or (settings.replay_all_sizes and method == "auto"):
                err, replay_s = Replay(robot, res.u_d, res.x_d.value(window[0]).ravel(), window,
                                       settings.replay_accuracy, settings.replay_period,
                                       x_traj=res.x_d)
            row = {"robot": robot.name, "kind": "inverse", "method": method, "used": res.method,
                   "N": int(res.times.size), "factor": float(f), "time_s": float(t),
                   "cpu_s": float(cpu), "repeats": k, "iterations": int(res.iterations), "evaluations": None,
                   "replay_max_error": err, "u_l2": _L2(res.u_d, window),
                   "time_step": float(h0 / f), "success": True, "tolerance": tolerance,
                   "status": "ok" if tolerance is None else f"ok (tolerance {tolerance:g})",
                   "fast_path": res.info.get("fast_path"), "replay_s": replay_s}
            if settings.closed_loop_replay and f == base:
                same = (robot.cl_replay_integrator == robot.cl_integrator
                        and robot.cl_replay_accuracy == CL_ACCURACY)
                row["replay_closed_loop_max_error"] = (
                    sim_err if same and method == "auto"
                    else ClosedLoop(robot, res, window, replay=True)[0])
            cases.append(row)
            rows[(method, f)] = row
            if recalls is not None and method == "auto":
                recalls[id(row)] = _InverseCall(robot, method, window, h0 / f, tolerance)
            rep = "not replayed" if err is None else f"replay {err:.2e} ({replay_s:.2f} s)"
            progress(f"[{robot.name}] {method:10s} N = {row['N']:6d}  {t:7.3f} s  {rep}  "
                     f"u_L2 {row['u_l2']:.4f}")
    timing["base_rows"] = {m: rows[(m, base)] for m in METHODS}
    for tol in settings.tolerances:
        cases.append(_DefaultCallRow(robot, settings, window, tol, progress))
        if recalls is not None and cases[-1]["success"]:
            recalls[id(cases[-1])] = _InverseCall(robot, "auto", window, None, tol)
    return timing


def _DefaultCallRow(robot: Robot, settings: Settings, window, tolerance, progress) -> dict:
    """The default call at ``tolerance`` (error-controlled mesh: no ``time_step``) on the common
    ``window``, best of :func:`TimeInverse`'s repeats, replayed like the uniform sizes."""
    row = {"robot": robot.name, "kind": "inverse", "method": "auto", "mesh": "adaptive",
           "factor": None, "tolerance": float(tolerance), "evaluations": None}
    try:
        t, cpu, res, k = TimeInverse(robot, "auto", window, None, settings.repeats_scaling,
                                     tolerance)
    except StableInversionError as exc:  # a result too: recorded, not hidden
        row.update(used=None, N=None, time_s=None, repeats=1, iterations=None,
                   replay_max_error=None, u_l2=None, success=False,
                   status=f"{type(exc).__name__}: {str(exc).splitlines()[0][:160]}")
        progress(f"[{robot.name}] auto (tolerance {tolerance:g}): {row['status']}")
        return row
    err, replay_s = Replay(robot, res.u_d, res.x_d.value(window[0]).ravel(), window,
                           settings.replay_accuracy, settings.replay_period, x_traj=res.x_d)
    mesh = res.info.get("mesh") or {}
    row.update(used=res.method, N=int(res.times.size), collocated_nodes=mesh.get("nodes"),
               time_s=float(t), cpu_s=float(cpu), repeats=k, iterations=int(res.iterations),
               replay_max_error=err, replay_s=replay_s, u_l2=_L2(res.u_d, window),
               success=True, status=f"ok (tolerance {tolerance:g}, adaptive mesh)",
               fast_path=res.info.get("fast_path"))
    progress(f"[{robot.name}] auto (tolerance {tolerance:g}, adaptive) N = {row['N']:6d} "
             f"({row['collocated_nodes']} collocated)  {t:7.4f} s  replay {err:.2e}")
    return row


def _TimeWithRetry(robot, method, window, time_step, repeats, *, short_repeats=True,
                   tolerance=None):
    """:func:`TimeInverse` at the default tolerance, retried with a looser one where the grid is
    too coarse for it: ``(wall_s, cpu_s, result, calls, tolerance or None)``.

    A coarse grid decays a little slower than the continuous zero dynamics, so on the fixed
    window the 1e-8 decay check fails (``PreviewWindowError``: ``"auto"`` is retried with
    :data:`COARSE_TOLERANCE`), and its a-posteriori error estimate exceeds what the tolerance
    promises (``AccuracyError``: retried with the estimate / 100, AccuracyError's bound being
    1000 x the tolerance); at the accuracy such a grid gives a user would ask for that.  Both
    can happen in turn (at most two retries).  ``tolerance``: the first attempt's (None: the
    default); ``short_repeats`` as in :func:`TimeInverse`."""
    for attempt in range(3):
        try:
            t, cpu, res, k = TimeInverse(robot, method, window, time_step, repeats, tolerance,
                                         short_repeats=short_repeats)
            return t, cpu, res, k, tolerance
        except (PreviewWindowError, AccuracyError) as exc:
            if attempt == 2 or (method != "auto" and isinstance(exc, PreviewWindowError)):
                raise
            tolerance = max(tolerance or 0.0, COARSE_TOLERANCE)
            if isinstance(exc, AccuracyError):
                tolerance = max(tolerance, exc.error_estimate / 100.0)
    raise AssertionError("unreachable")  # pragma: no cover


def PredictTime(done, num_knots):
    """Predicted solve time at ``num_knots`` from the previous solves ``[(N, time_s), ...]``.

    Power law through the last two (exponent clipped to [1, 4]); from one solve, quadratic.
    None before the first solve.
    """
    if not done:
        return None
    n1, t1 = done[-1]
    p = 2.0
    if len(done) >= 2:
        n0, t0 = done[-2]
        if t0 > 0 and t1 > 0 and n1 != n0:
            p = float(np.clip(math.log(t1 / t0) / math.log(n1 / n0), 1.0, 4.0))
    return t1 * (num_knots / n1) ** p


def CollocationName(transcription: str, solver: str) -> str:
    """The ``method`` label of a trajectory optimization, e.g. ``"dircol+snopt"``."""
    return ("dircol" if transcription == "collocation" else "dirtran") + "+" + solver


def RunCollocation(robot: Robot, settings: Settings, window, cases: list, skipped: list,
                   progress=_Progress):
    """DirectCollocation / DirectTranscription with SNOPT / IPOPT, growing the knots while a solve
    is expected to finish within the budget.

    Every solve is a row of ``cases`` (failures included: ``success`` False and the solver's
    ``status``); sizes not attempted go to ``skipped`` with the reason.
    """
    for (transcription, solver), knots in settings.knots.get(robot.name, {}).items():
        name = CollocationName(transcription, solver)
        if not SolverAvailable(solver):
            skipped.append({"robot": robot.name, "method": name, "N": list(knots),
                            "reason": f"{solver} not available in this Drake build"})
            continue
        done = []
        for i, N in enumerate(knots):
            predicted = PredictTime(done, N)
            reason = None
            if done and done[-1][1] > settings.budget_s:
                reason = (f"the previous solve took {done[-1][1]:.1f} s > budget "
                          f"{settings.budget_s:.0f} s")
            elif (solver == "snopt" and predicted is not None
                  and predicted > settings.budget_s):
                # SNOPT 7.4 has no time limit; IPOPT stops itself at the budget
                reason = (f"predicted {predicted:.0f} s > budget {settings.budget_s:.0f} s "
                          f"(power law through the previous sizes)")
            if reason is not None:
                skipped.append({"robot": robot.name, "method": name, "N": list(knots[i:]),
                                "reason": reason})
                progress(f"[{robot.name}] {name} N >= {N}: skipped ({reason})")
                break
            solve = functools.partial(
                SolveMinEnergyCollocation, robot.plant, robot.context, robot.reference, window, N,
                rest_map=robot.rest_map, solver=solver, transcription=transcription,
                tolerance=COLLOCATION_TOLERANCE, time_limit=settings.budget_s)
            sol = solve()
            repeats = 1
            if sol.success and sol.time_s < COLLOCATION_SHORT_S:
                # short solves: best of COLLOCATION_REPEATS, as our inverse's (same solve again)
                for _ in range(COLLOCATION_REPEATS - 1):
                    again = solve()
                    repeats += 1
                    if again.success and again.time_s < sol.time_s:
                        sol = again
            done.append((N, sol.time_s))
            err, replay_s = Replay(robot, sol.u_traj, sol.initial_state, window,
                                   settings.replay_accuracy, settings.replay_period,
                                   x_traj=sol.x_d)
            row = {"robot": robot.name, "kind": "collocation", "method": name, "N": int(N),
                   "time_s": sol.time_s, "cpu_s": sol.cpu_s, "repeats": repeats,
                   "iterations": sol.iterations,
                   "evaluations": sol.evaluations, "replay_max_error": err,
                   "u_l2": _L2(sol.u_traj, window), "success": sol.success,
                   "converged": sol.converged, "status": sol.status,
                   "within_budget": sol.time_s <= settings.budget_s,
                   "setup_s": sol.setup_s, "num_vars": sol.info["num_vars"],
                   "time_step": sol.info["time_step"], "cost": sol.info["cost"],
                   "output_residual": sol.max_output_residual,
                   "predicted_s": predicted, "replay_s": replay_s}
            if settings.closed_loop_replay and sol.success:
                row["replay_closed_loop_max_error"] = ClosedLoop(robot, sol, window, replay=True)[0]
            cases.append(row)
            progress(f"[{robot.name}] {name:13s} N = {N:5d}  {sol.time_s:7.2f} s  "
                     f"{sol.status}  evals {sol.evaluations}  replay {err:.2e} ({replay_s:.2f} s)"
                     f"  u_L2 {row['u_l2']:.4f}")


def _RunCasadi(robot: Robot, settings: Settings, window, cases: list, skipped: list, progress,
               recalls=None):
    """The CasADi + IPOPT peer (:func:`benchmarks.casadi_collocation.RunCasadi`) at the
    settings' knots, replayed as every other input (``recalls`` as in :func:`RunInverse`)."""
    def measure(u_traj, x0, x_traj=None):
        err, replay_s = Replay(robot, u_traj, x0, window, settings.replay_accuracy,
                               settings.replay_period, x_traj=x_traj)
        return err, replay_s, _L2(u_traj, window)

    RunCasadi(robot, settings.casadi_knots.get(robot.name, ()), window, cases, skipped, measure,
              budget_s=settings.budget_s, tolerance=COLLOCATION_TOLERANCE, progress=progress,
              recalls=recalls)


def PairedCasadiRatios(robot_name, cases, recalls, ratios, *, target_s=None, progress=_Progress):
    """CasADi's coarsest and finest solve and our cheapest runs as accurate timed again, in
    turns, in one loop: ``ratios[..._reference_{which}]["paired"]`` and
    ``ratios["casadi_over_inverse_paired_{which}"]`` (``_cpu_``: process CPU).

    The unpaired ratios (:func:`benchmarks.casadi_collocation.CasadiRatios`) compare solves
    timed minutes apart, and the machine's speed drifts by up to 2x over minutes (other
    processes, frequency): here each round times CasADi's solve (``solve()`` on its built
    solver) and then each of our candidates (the same calls as their rows: the
    :data:`PAIRED_CANDIDATES` cheapest ``auto`` runs at least as accurate, within 2x of the
    cheapest), best of :data:`PAIRED_MIN_ROUNDS` .. :data:`PAIRED_MAX_ROUNDS` rounds (as many as
    fit in ``target_s`` [s], default :data:`PAIRED_TARGET_S`).  The accuracy of each is its
    row's replay error (the calls are deterministic).  ``with_trajectories_s``: each with the
    Drake trajectories of its answer (ours: the first read of ``u_d`` and ``x_d``, which a
    result may build only then; CasADi's: its arrays made into ``PiecewisePolynomial``, as
    :func:`~benchmarks.casadi_collocation.SolveMinEnergyCasadi` makes them); their ratio is
    ``..._paired_with_trajectories_{which}``."""
    target_s = PAIRED_TARGET_S if target_s is None else target_s
    for which in ("coarsest", "finest"):
        ref = ratios.get(f"casadi_reference_{which}")
        if not ref or ref.get("inverse") is None:
            continue
        theirs = [c for c in cases if c["robot"] == robot_name and c["kind"] == "casadi"
                  and c["N"] == ref["casadi"]["N"] and id(c) in recalls]
        bound = ref["casadi"]["replay_max_error"]
        ours = sorted((c for c in cases if c["robot"] == robot_name and c["kind"] == "inverse"
                       and c["method"] == "auto" and c.get("success") and id(c) in recalls
                       and c.get("replay_max_error") is not None
                       and math.isfinite(c["replay_max_error"])
                       and c["replay_max_error"] <= bound), key=lambda c: c["time_s"])
        if not theirs or not ours:
            continue
        ours = [c for c in ours[:PAIRED_CANDIDATES] if c["time_s"] <= 2.0 * ours[0]["time_s"]]
        entries = [theirs[0]] + ours
        per_round = sum(c["time_s"] for c in entries)
        rounds = int(np.clip(target_s // max(per_round, 1e-9), PAIRED_MIN_ROUNDS,
                             PAIRED_MAX_ROUNDS))
        wall = [math.inf] * len(entries)
        cpu = [math.inf] * len(entries)
        whole = [math.inf] * len(entries)  # with the Drake trajectories of the answer
        kept = None
        for _ in range(rounds):
            for j, c in enumerate(entries):
                call, trajectories = recalls[id(c)] if j == 0 else (recalls[id(c)], None)
                tic, cpu0 = time.perf_counter(), time.process_time()
                out = call()
                done = time.perf_counter()
                wall[j] = min(wall[j], done - tic)
                cpu[j] = min(cpu[j], time.process_time() - cpu0)
                if j:  # a result of ours may build its trajectories on first read
                    out.u_d, out.x_d  # noqa: B018
                else:  # CasADi's, built from its arrays as the benchmark does
                    out = (out, trajectories(out))
                whole[j] = min(whole[j], time.perf_counter() - tic)
                kept = out  # freed after the clock stops, as in TimeInverse
        del kept
        best = 1 + int(np.argmin(wall[1:]))
        r = entries[best]
        ref["paired"] = {
            "rounds": rounds, "candidates": len(ours),
            "casadi": {"N": theirs[0]["N"], "time_s": wall[0], "cpu_s": cpu[0],
                       "with_trajectories_s": whole[0]},
            "inverse": {"N": r["N"], "mesh": r.get("mesh") or "uniform",
                        "tolerance": r.get("tolerance"), "time_s": wall[best],
                        "cpu_s": cpu[best], "with_trajectories_s": whole[best],
                        "replay_max_error": r["replay_max_error"]}}
        ref["paired"]["budget"] = PairedBudget(recalls[id(r)], r["iterations"], cpu[0])
        ratios[f"casadi_over_inverse_paired_{which}"] = wall[0] / wall[best]
        ratios[f"casadi_over_inverse_paired_cpu_{which}"] = cpu[0] / cpu[best]
        ratios[f"casadi_over_inverse_paired_with_trajectories_{which}"] = whole[0] / whole[best]
        progress(f"[{robot_name}] paired ({which}): CasADi N = {theirs[0]['N']} "
                 f"{wall[0]:.4f} s, ours N = {r['N']} ({ref['paired']['inverse']['mesh']}) "
                 f"{wall[best]:.4f} s: {wall[0] / wall[best]:.2f}x ({rounds} rounds)")


def PairedBudget(call, iterations, casadi_cpu_s, repeats=BUDGET_REPEATS) -> dict:
    """What the goal ``casadi_5x`` leaves one of our calls, against what that call cannot do
    without (process CPU times [s], each the best of ``repeats`` calls).

    - ``target_cpu_s``: CasADi's paired solve over :data:`CASADI_FACTOR`;
    - ``checks_cpu_s``: the result's checks through the Drake system in the call (its dynamics
      and output at the nodes, ``assembly._IndependentChecks``, and the a-posteriori verification
      between them, ``verification.VerifySystemInverse``), which every call makes and the
      project does not trade for speed (CasADi's solve checks nothing against the plant);
    - ``newton_floor_cpu_s``: ``iterations x (evaluation + factorization)``, the floor of its
      Newton iterations (:func:`benchmarks.bench_fixed_cost.CallFloor`: one evaluation of the
      reference dynamics with its Jacobians and one banded LU solve, on its last Newton problem);
    - ``call_cpu_s``: the whole call (timed with the checks' timers in place);
    - ``floor_over_target``: ``(checks + newton floor) / target``: above 1, no call of this
      engine that makes these iterations and these checks meets the goal here.
    """
    from benchmarks.bench_fixed_cost import CallFloor, CallPhases
    from drake_stableinv.inversion import assembly, verification

    phases = CallPhases(call, repeats, ((assembly, "_IndependentChecks"),
                                        (verification, "VerifySystemInverse")))
    t_eval, t_fact = CallFloor(call, repeats)
    checks = phases.get("assembly._IndependentChecks", 0.0) + phases.get(
        "verification.VerifySystemInverse", 0.0)
    floor = int(iterations) * (t_eval + t_fact)
    target = casadi_cpu_s / CASADI_FACTOR
    return {"target_cpu_s": target, "call_cpu_s": phases["total"], "checks_cpu_s": checks,
            "newton_floor_cpu_s": floor, "iterations": int(iterations),
            "evaluation_cpu_s": t_eval, "factorization_cpu_s": t_fact,
            "checks_over_target": checks / target,
            "floor_over_target": (checks + floor) / target}


def RunPlanning(repeats: int, progress=_Progress) -> dict:
    """SNOPT vs IPOPT on the Ch. 7 planning problem (thesis Definition 10)."""
    try:
        from drake_stableinv.planning.space_robot import (
            LinearInverseModel,
            PlanningProblem,
            PlanTrajectory,
        )
        from drake_stableinv.robots.space_robot import SpaceRobotParams
    except ImportError as err:  # pragma: no cover - depends on the planning module
        return {"skipped": f"drake_stableinv.planning.space_robot: {err}"}
    model = LinearInverseModel(SpaceRobotParams(), PlanningProblem())
    out = {}
    for solver in ("snopt", "ipopt"):
        if not SolverAvailable(solver):
            out[solver] = {"skipped": f"{solver} not available"}
            continue
        best = None
        for _ in range(repeats):
            res = PlanTrajectory(solver=solver, model=model)
            if best is None or res.runtime_s < best.runtime_s:
                best = res
        out[solver] = {"time_s": best.runtime_s, "cpu_s": best.cpu_s,
                       "evaluations": int(best.num_evaluations), "cost": float(best.cost),
                       "tf_minus_t0": float(best.tf_minus_t0), "p": best.p.tolist(),
                       "success": bool(best.success), "status": best.solution_status}
        progress(f"[planning] {solver}: {best.runtime_s:.3f} s, {best.num_evaluations} "
                 f"evaluations, J = {best.cost:.6f}, T = {best.tf_minus_t0:.4f} s")
    if "time_s" in out.get("snopt", {}) and "time_s" in out.get("ipopt", {}):
        out["ipopt_over_snopt_time"] = out["ipopt"]["time_s"] / out["snopt"]["time_s"]
        out["cost_difference"] = abs(out["ipopt"]["cost"] - out["snopt"]["cost"])
        out["p_difference"] = float(np.abs(np.array(out["ipopt"]["p"])
                                           - np.array(out["snopt"]["p"])).max())
    return out


# ------------------------------------------------------------------------------------------
# summaries
# ------------------------------------------------------------------------------------------


def _Replayed(rows):
    return [r for r in rows if r.get("replay_max_error") is not None]


def Ratios(robot_name, timing, cases, budget_s=COLLOCATION_BUDGET_S):
    """Per-robot ratios.

    ``inverse_over_simulation``: our inverse (``auto``, base size) over one closed-loop
    simulation of the window, measured side by side.

    ``collocation_over_inverse``: the best collocation set-up against our inverse *at equal or
    better replay accuracy*: for every collocation solve ``c`` that succeeded within the budget,
    the fastest ``auto`` inverse whose replay error is ``<= c``'s (among the replayed sizes), and
    ``c.time / inverse.time``; the minimum over ``c`` (the pair in ``collocation_reference``).
    None when no collocation solve succeeded, or every one is more accurate than all our runs
    (then ``collocation_more_accurate_than_inverse`` lists them).

    ``most_accurate_collocation_over_inverse``: the same ratio for the most accurate collocation
    solve (``collocation_most_accurate``).

    ``collocation_at_inverse_accuracy_over_inverse``: the fastest collocation reaching the
    base-size inverse's replay error, over its time (None when none reaches it).
    """
    base = timing["base_rows"]["auto"]
    out = {"inverse_s": timing["inverse_s"], "simulation_s": timing["simulation_s"],
           "inverse_over_simulation": timing["inverse_s"] / timing["simulation_s"],
           "inverse_first_call_over_simulation": timing["inverse_first_call_s"]
           / timing["simulation_s"],
           "inverse_N": base["N"], "inverse_replay_max_error": base["replay_max_error"],
           "collocation_over_inverse": None, "collocation_reference": None,
           "collocation_at_inverse_accuracy_over_inverse": None,
           "collocation_most_accurate": None, "most_accurate_collocation_over_inverse": None}
    ours = _Replayed([c for c in cases if c["robot"] == robot_name and c["kind"] == "inverse"
                      and c["method"] == "auto"])
    coll = _Replayed([c for c in cases if c["robot"] == robot_name and c["kind"] == "collocation"
                      and c.get("success") and c["time_s"] <= budget_s])
    if not coll:
        return out
    pairs, unmatched = [], []
    for c in coll:
        ok = [r for r in ours if r["replay_max_error"] <= c["replay_max_error"]]
        if not ok:
            unmatched.append({k: c[k] for k in ("method", "N", "time_s", "replay_max_error")})
            continue
        r = min(ok, key=lambda r: r["time_s"])
        pairs.append((c["time_s"] / r["time_s"], c, r))
    if pairs:
        ratio, c, r = min(pairs, key=lambda p: p[0])
        out["collocation_over_inverse"] = ratio
        out["collocation_reference"] = {
            "collocation": {k: c[k] for k in ("method", "N", "time_s", "replay_max_error",
                                              "u_l2")},
            "inverse": {k: r[k] for k in ("method", "N", "time_s", "replay_max_error", "u_l2")}}
    out["collocation_more_accurate_than_inverse"] = unmatched
    best = min(coll, key=lambda c: c["replay_max_error"])
    out["collocation_most_accurate"] = {k: best[k] for k in ("method", "N", "time_s",
                                                            "replay_max_error")}
    at_best = [p for p in pairs if p[1] is best]
    out["most_accurate_collocation_over_inverse"] = at_best[0][0] if at_best else None
    if at_best:
        out["collocation_most_accurate"]["inverse"] = {
            k: at_best[0][2][k] for k in ("method", "N", "time_s", "replay_max_error")}
    reach = [c for c in coll if c["replay_max_error"] <= base["replay_max_error"]]
    if reach:
        fastest = min(reach, key=lambda c: c["time_s"])
        out["collocation_at_inverse_accuracy_over_inverse"] = (fastest["time_s"]
                                                               / timing["inverse_s"])
    return out


def Goals(ratios, exponents, casadi=False, collocation_robots=None):
    """The issue's three goals (``met`` and the values they are judged on).

    ``collocation_10x``: ``collocation_over_inverse >= 10`` for every robot of
    ``collocation_robots`` (default all; those with collocation sizes configured: not the
    cart-pole) (None: not measurable, so not met).  ``no_slower_than_one_simulation``:
    ``inverse_over_simulation <= 1``.
    ``scaling_exponent_at_most_1_2``: every method of ours.  ``casadi_5x``: CasADi's solve over
    ours at equal or better accuracy >= 5 at its coarsest and its finest accuracy, every robot
    with CasADi cases (not met when none has; absent when the CasADi part did not run); the
    paired ratio (:func:`PairedCasadiRatios`) where there is one, else the unpaired one.
    """
    coll = {name: r.get("collocation_over_inverse") for name, r in ratios.items()
            if collocation_robots is None or name in collocation_robots}
    sim = {name: r["inverse_over_simulation"] for name, r in ratios.items()}
    ours = {m: exponents.get(m) for m in METHODS if exponents.get(m) is not None}
    cas = {name: [_Decisive(r, "coarsest"), _Decisive(r, "finest")]
           for name, r in ratios.items() if r.get("casadi_reference_coarsest") is not None}
    goals = {
        "collocation_10x": {"met": bool(coll) and all(v is not None and v >= 10
                                                      for v in coll.values()),
                            "values": coll},
        "no_slower_than_one_simulation": {"met": bool(sim) and all(v <= 1.0 for v in sim.values()),
                                          "values": sim},
        "scaling_exponent_at_most_1_2": {"met": bool(ours) and all(e <= 1.2 for e in ours.values()),
                                         "values": ours},
    }
    if casadi:
        goals["casadi_5x"] = {"met": bool(cas) and all(v is not None and v >= CASADI_FACTOR
                                                       for pair in cas.values() for v in pair),
                              "values": cas,
                              "floor_over_target": {
                                  name: [_FloorOverTarget(r, "coarsest"),
                                         _FloorOverTarget(r, "finest")]
                                  for name, r in ratios.items()
                                  if r.get("casadi_reference_coarsest") is not None}}
    return goals


def _FloorOverTarget(r, which):
    """``(checks + Newton floor) / (CasADi / 5)`` of the paired call (:func:`PairedBudget`)."""
    budget = ((r.get(f"casadi_reference_{which}") or {}).get("paired") or {}).get("budget")
    return None if budget is None else budget["floor_over_target"]


def _Decisive(r, which):
    """The CasADi ratio the goal is judged on: paired where measured, else unpaired."""
    paired = r.get(f"casadi_over_inverse_paired_{which}")
    return paired if paired is not None else r.get(f"casadi_over_inverse_{which}")


def _F(v, fmt="{:.3g}"):
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "-"
    return fmt.format(v)


def _Paired(p):
    if not p:
        return "-"
    i = p["inverse"]
    c = p["casadi"]
    return (f"{c['time_s']:.4f} / {i['time_s']:.4f} ({i['N']}, {i['mesh']}; with the "
            f"trajectories {c['with_trajectories_s']:.4f} / {i['with_trajectories_s']:.4f}; "
            f"{p['rounds']} rounds{_Budget(p.get('budget'))})")


def _Budget(b):
    if not b:
        return ""
    return (f"; CPU: a fifth of CasADi {b['target_cpu_s'] * 1e3:.2f} ms, our call "
            f"{b['call_cpu_s'] * 1e3:.2f} ms, its checks {b['checks_cpu_s'] * 1e3:.2f} ms + "
            f"Newton floor {b['newton_floor_cpu_s'] * 1e3:.2f} ms = "
            f"{b['floor_over_target']:.2f} x the fifth")


def _CasadiMarkdown(ratios) -> list:
    """The CasADi table: its coarsest and finest solve against our cheapest run as accurate."""
    rows = []
    for name, r in ratios.items():
        for which in ("coarsest", "finest"):
            ref = r.get(f"casadi_reference_{which}")
            if not ref:
                continue
            c, i = ref["casadi"], ref["inverse"]
            ours = "none as accurate" if i is None else (
                f"{i['N']} | {i['time_s']:.4f} | {i['iterations']} | {i['replay_max_error']:.1e}")
            if i is None:
                ours += " | - | - | -"
            rows.append(f"| {name} | {which} | {c['N']} | {c['time_s']:.4f} | {c['setup_s']:.2f} | "
                        f"{c['iterations']} | {c['replay_max_error']:.1e} | {ours} | "
                        f"{_F(r.get(f'casadi_over_inverse_{which}'), '{:.2f}')} | "
                        f"{_F(r.get(f'casadi_over_inverse_cpu_{which}'), '{:.2f}')} | "
                        f"{_Paired(ref.get('paired'))} | "
                        f"{_F(r.get(f'casadi_over_inverse_paired_{which}'), '{:.2f}')} |")
    if not rows:
        return []
    return ["", "| robot | CasADi accuracy | CasADi N | solve [s] | set-up [s] | iterations | "
            "replay error | ours (auto) samples | time [s] | iterations | replay error | "
            "CasADi / ours | (CPU) | paired: CasADi / ours [s] | paired ratio |",
            "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"] + rows


def Markdown(report) -> str:
    """The markdown tables of a report."""
    lines = [f"Benchmark ({report['settings']}, {report['machine']}, load "
             f"{report['load_average']}): `{report['command']}`", ""]
    lines += ["| robot | method | N | time [s] | iterations | evaluations | replay max \\|y - y_d\\| "
              "[rad] (open loop) | closed loop | u L2 | status |",
              "|---|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    for c in report["cases"]:
        status = c.get("status", "")
        if len(status) > 80:
            status = status[:77] + "..."
        if c["kind"] == "collocation" and not c.get("within_budget", True):
            status += " (over budget)"
        method = c["method"] if c.get("used") in (None, c["method"]) else \
            f"{c['method']} ({c['used']})"
        lines.append(
            f"| {c['robot']} | {method} | {_F(c['N'], '{:d}')} | {_F(c['time_s'], '{:.3f}')} | "
            f"{_F(c.get('iterations'), '{:d}')} | {_F(c.get('evaluations'), '{:d}')} | "
            f"{_F(c['replay_max_error'], '{:.2e}')} | "
            f"{_F(c.get('replay_closed_loop_max_error'), '{:.2e}')} | {_F(c['u_l2'], '{:.4f}')} | "
            f"{status} |")
    for s in report.get("collocation_skipped", []):
        lines.append(f"| {s['robot']} | {s['method']} | {', '.join(map(str, s['N']))} | - | - | "
                     f"- | - | - | - | not run: {s['reason']} |")
    for name, mode in report.get("replay", {}).items():
        if mode != "open loop":
            lines.append(f"\n{name}: replayed in {mode}; its output is in m.")
    lines += ["", "| robot | inverse (auto) N, time [s] | one closed-loop simulation [s] | "
              "inverse / simulation | first call / simulation | best collocation vs inverse at "
              "equal or better accuracy | collocation / inverse | most accurate collocation vs "
              "inverse | its ratio |",
              "|---|---:|---:|---:|---:|---|---:|---|---:|"]
    for name, r in report["ratios"].items():
        ref = r.get("collocation_reference")
        if ref:
            c, i = ref["collocation"], ref["inverse"]
            ref_s = (f"{c['method']} N={c['N']} {c['time_s']:.2f} s, {c['replay_max_error']:.1e} "
                     f"vs auto N={i['N']} {i['time_s']:.3f} s, {i['replay_max_error']:.1e}")
        else:
            ref_s = "-"
        best = r.get("collocation_most_accurate") or {}
        best_s = "-"
        if best.get("inverse"):
            i = best["inverse"]
            best_s = (f"{best['method']} N={best['N']} {best['time_s']:.2f} s, "
                      f"{best['replay_max_error']:.1e} vs auto N={i['N']} {i['time_s']:.3f} s, "
                      f"{i['replay_max_error']:.1e}")
        lines.append(
            f"| {name} | {r['inverse_N']}, {r['inverse_s']:.3f} | {r['simulation_s']:.3f} | "
            f"{r['inverse_over_simulation']:.3f} | {r['inverse_first_call_over_simulation']:.3f} | "
            f"{ref_s} | {_F(r.get('collocation_over_inverse'), '{:.1f}')} | {best_s} | "
            f"{_F(r.get('most_accurate_collocation_over_inverse'), '{:.1f}')} |")
    lines += _CasadiMarkdown(report["ratios"])
    methods = list(report["scaling_exponent"])
    lines += ["", "| scaling exponent (time ~ N^p) | " + " | ".join(methods) + " |",
              "|---|" + "---:|" * len(methods)]
    for name, ex in report["scaling_exponent_per_robot"].items():
        lines.append(f"| {name} (wall) | " + " | ".join(_F(ex.get(m), "{:.2f}") for m in methods)
                     + " |")
    for name, ex in report.get("scaling_exponent_cpu_per_robot", {}).items():
        lines.append(f"| {name} (CPU) | " + " | ".join(_F(ex.get(m), "{:.2f}") for m in methods)
                     + " |")
    pl = report.get("planning")
    if pl:
        lines += [""]
        if "skipped" in pl:
            lines.append(f"Planning (Ch. 7): skipped ({pl['skipped']}).")
        else:
            lines += ["| planning (Ch. 7) | time [s] | CPU [s] | evaluations | J | tf - t0 [s] | "
                      "success | status |", "|---|---:|---:|---:|---:|---:|---|---|"]
            for s in ("snopt", "ipopt"):
                d = pl.get(s, {})
                if "time_s" in d:
                    lines.append(f"| {s.upper()} | {d['time_s']:.3f} | {d['cpu_s']:.3f} | "
                                 f"{d['evaluations']} | {d['cost']:.8f} | {d['tf_minus_t0']:.6f} | "
                                 f"{d['success']} | {d['status']} |")
                else:
                    lines.append(f"| {s.upper()} | {d.get('skipped', '-')} |||||||")
            if "cost_difference" in pl:
                lines.append(f"\n|J_IPOPT - J_SNOPT| = {pl['cost_difference']:.1e}, max |p_IPOPT - "
                             f"p_SNOPT| = {pl['p_difference']:.1e}, IPOPT / SNOPT time "
                             f"{pl['ipopt_over_snopt_time']:.2f}")
    g = report["goals"]
    lines += ["", "Goals: " + "; ".join(f"{k}: {'met' if v['met'] else 'MISSED'}"
                                         for k, v in g.items())]
    return "\n".join(lines) + "\n"


def Run(settings: Settings, robots=ROBOTS, sections=SECTIONS, progress=_Progress) -> dict:
    """Run the benchmarks; returns the report dict (see the module docstring)."""
    cases, skipped, ratios, per_robot, per_robot_cpu, replay_modes = [], [], {}, {}, {}, {}
    for name in robots:
        recalls = {}  # id(row) -> its call, for the paired re-timing; freed with the robot
        robot = MakeRobot(name)
        replay_modes[name] = ("open loop" if robot.replay_gain is None else
                              "closed loop: LQR around the solution's own x_d (open-loop unstable)")
        timing = (RunInverse(robot, settings, cases, progress, recalls=recalls)
                  if "inverse" in sections else None)
        window = timing["window"] if timing else None
        if window is None and {"collocation", "casadi"} & set(sections):
            window = dsi.ComputeStableInverse(robot.plant, robot.reference, context=robot.context,
                                              output_port_index="y").window
        if "collocation" in sections:
            RunCollocation(robot, settings, window, cases, skipped, progress)
        if "casadi" in sections:
            _RunCasadi(robot, settings, window, cases, skipped, progress, recalls=recalls)
        if timing is not None:
            ratios[name] = Ratios(name, timing, cases, settings.budget_s)
            ratios[name].update(CasadiRatios(name, cases, settings.budget_s))
            PairedCasadiRatios(name, cases, recalls, ratios[name],
                               target_s=settings.paired_target_s, progress=progress)
            for key in ("window", "simulation_integrator", "simulation_span", "default_N"):
                ratios[name][key] = timing[key]
        ex, ex_cpu = {}, {}
        for method in sorted({c["method"] for c in cases if c["robot"] == name}):
            # ours: the sizes of the fit; collocation: the solves that succeeded within budget
            rows = [c for c in cases if c["robot"] == name and c["method"] == method
                    and c.get("success")
                    and (c["factor"] in settings.fit_factors if c["kind"] == "inverse"
                         else c["time_s"] <= settings.budget_s)]
            ex[method] = FitExponent([c["N"] for c in rows], [c["time_s"] for c in rows])
            ex_cpu[method] = FitExponent([c["N"] for c in rows], [c["cpu_s"] for c in rows])
        per_robot[name] = ex
        per_robot_cpu[name] = ex_cpu
    methods = list(METHODS) + sorted({m for ex in per_robot.values() for m in ex} - set(METHODS))
    exponents = {}
    for m in methods:
        vals = [ex[m] for ex in per_robot.values() if ex.get(m) is not None]
        exponents[m] = max(vals) if vals else None
    report = {
        "benchmark": "issue 9: stable inversion vs trajectory optimization",
        "settings": settings.label,
        "command": "python benchmarks/run.py" + {"full": "", "quick": " --quick",
                                                   "tiny": " --tiny"}[settings.label],
        "machine": f"{os.cpu_count()} cores, {platform.machine()}",
        "load_average": [round(v, 1) for v in os.getloadavg()] if hasattr(os, "getloadavg")
        else None,
        "versions": {"package": dsi.__version__, "drake": importlib.metadata.version("drake"),
                     "python": platform.python_version()},
        "collocation_budget_s": settings.budget_s,
        "collocation_tolerance": COLLOCATION_TOLERANCE,
        "cases": cases,
        "collocation_skipped": skipped,
        "replay": replay_modes,
        "ratios": ratios,
        "scaling_exponent": exponents,
        "scaling_exponent_per_robot": per_robot,
        "scaling_exponent_cpu_per_robot": per_robot_cpu,
        "planning": RunPlanning(settings.planning_repeats, progress) if "planning" in sections
        else None,
    }
    report["goals"] = Goals(ratios, exponents, casadi="casadi" in sections,
                            collocation_robots=[n for n in robots if settings.knots.get(n)])
    return report


def _Json(obj):
    if isinstance(obj, dict):
        return {str(k): _Json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_Json(v) for v in obj]
    if isinstance(obj, np.floating | float):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = parser.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="small sizes (about 2 minutes)")
    size.add_argument("--tiny", action="store_true", help="tiny sizes (the smoke test)")
    parser.add_argument("--json", metavar="PATH", help="write the report object here")
    parser.add_argument("--markdown", metavar="PATH", help="also write the tables here")
    parser.add_argument("--closed-loop", action="store_true",
                        help="also replay the base-size inverses and the collocations in closed "
                        "loop (PD (5.41) / (6.70), the cart-pole's LQR, around the solution's own "
                        "x(t))")
    parser.add_argument("--robot", action="append", choices=ROBOTS,
                        help="only this robot (repeatable; default all three)")
    parser.add_argument("--only", action="append", choices=SECTIONS,
                        help="only this part (repeatable; default all)")
    args = parser.parse_args(argv)
    settings = TINY if args.tiny else QUICK if args.quick else FULL
    if args.closed_loop:
        settings = dataclasses.replace(settings, closed_loop_replay=True)
    tic = time.perf_counter()
    report = Run(settings, tuple(args.robot or ROBOTS), tuple(args.only or SECTIONS))
    report["total_runtime_s"] = time.perf_counter() - tic
    text = Markdown(report)
    sys.stdout.write(text)
    if args.markdown:
        Path(args.markdown).write_text(text, encoding="utf-8")
    if args.json:
        Path(args.json).write_text(json.dumps(_Json(report), indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
