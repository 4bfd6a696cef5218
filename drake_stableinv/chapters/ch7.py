"""Thesis Chapter 7 end to end: optimal motion planning and tracking of the flexible space robot.

The experiment behind ``drake-stableinv run space-robot`` and ``diagrams/space_robot_motion.py``:

1. Planning (Definition 10, Sec. 7.5.2): the tip trajectory (7.35) minimizing (7.32) under
   (7.33)-(7.34), with SNOPT or IPOPT.  By default (``planning_model="exact"``) the program runs
   on the exact model's nonlinear inverse (:func:`drake_stableinv.planning.PlanExactTrajectory`,
   with a decoupling margin), its optimum is the move inverted and tracked, and the Table 7.1
   analog evaluates the exact optimum, the linear plan (and the shortest duration of its shape
   with an inverse), ``p*`` and the sinusoid on the exact model
   (:mod:`drake_stableinv.chapters._ch7_exact`).  With ``planning_model="linear"``
   (``--planning-model linear``, the thesis's method) it runs on the closed-form linear stable
   inverse (Sec. 7.4, :mod:`drake_stableinv.planning`), and the thesis's ``p*``, ``tf*`` (7.64)
   and the sinusoid (7.70) are evaluated on that model.
2. The nonlinear stable inverse of the planned move on the *exact* zero-momentum reduction, in
   the tip coordinates ``s = [y, q]``
   (:class:`~drake_stableinv.robots.space_robot.TipCoordinatePlant`), by
   :func:`drake_stableinv.ComputeStableInverse` (a registered nonlinear
   method: ``"sweep"``, else ``"min_energy"``).  The engine monitors the decoupling matrix
   (relative degree).  When the planned move has no inverse, the duration is continued with the
   same shape ``p`` to the shortest move that has one (``min_feasible_tf_minus_t0``, bracket
   ``min_feasible_bracket``), and the inverse and tracking of that move are reported, labelled.
   The inverse is verified outside the chart it was computed in: the zero-momentum model and the
   full plant at the nodes, and ``u_d`` alone driving the zero-momentum model over 1 s windows.
3. Tracking: the full free-floating 18-state plant from rest with the joint PD law (6.69) / (7.69)

       u = u_d - K_p (theta - theta_d) - K_d (thetadot - thetadot_d),

   ``theta_d`` from the inverse (inverse kinematics of ``(y_d, q_d)``), with the baseline PD alone
   around the rigid inverse kinematics of ``y_d`` (``q = 0``, no feedforward).  Reported: the tip
   error on a uniform grid, the spacecraft's final pose against the planned one (the zero-momentum
   integral along the inverse), and the drift of linear and angular momentum.

Choices (parameters; DESIGN.md section 4): modes (7.2) with ``k = (1, 0.01)`` multiplying the
bracket; hub offset ``(h, d) = (1.5, 0) m``; linearization point ``theta = (25, 45) deg``,
``theta0 = 30 deg``; exact kinematics (velocities (6.9)-(6.10)) and the output (7.16)-(7.17)
(``output="thesis"``, the issue's output); gains ``K_p = 50 N m/rad``, ``K_d = 50 N m s/rad`` per
joint (collocated joint PD is passive, so any positive gains keep the loop stable); the spacecraft
starts at rest at pose (0, 0, 0).
"""

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from drake_stableinv.chapters._ch7_exact import (
    ExactPlanningReport,
    InvertExactPlan,
    SampledConstraintCheck,
)
from drake_stableinv.chapters._ch7_figures import (
    DrawFeedforward,
    DrawPlannedMotion,
    DrawPlannedTip,
    DrawTracking,
)
from drake_stableinv.chapters._ch7_inverse import (
    Configuration,
    DecouplingAlongInverse,
    DesiredJointTrajectory,
    InverseWithDurationContinuation,
)
from drake_stableinv.chapters._ch7_report import (
    ConstraintCheck,
    EigenvaluePairs,
    PlanningReport,
    SearchReport,
)
from drake_stableinv.chapters._ch7_tracking import (
    TRACKING_ACCURACY,
    MomentumDrift,
    PlannedSpacecraftMotion,
    ReplayOpenLoop,
    RigidJointTrajectory,
    SimulateTracking,
    VerifyInverse,
)
from drake_stableinv.exceptions import RelativeDegreeError, StableInversionError
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.planning import (
    THESIS_P_STAR,
    THESIS_TF_STAR_MINUS_T0,
    EvaluateTrajectory,
    LinearInverseModel,
    NormalizedCoefficients,
    PlanningProblem,
    PlanningResult,
    PlanTrajectory,
    SinusoidCoefficients,
)
from drake_stableinv.planning.exact import PlanExactTrajectory
from drake_stableinv.robots.space_robot import (
    InverseKinematics,
    ReducedLinearization,
    SpaceRobotParams,
    ThesisLinearZeroDynamics,
    TipCoordinatePlant,
    TipPosition,
)
from drake_stableinv.trajectories import PROFILES
from drake_stableinv.visualization import AnimateArm, SpaceRobotTipPathFromOutput

if TYPE_CHECKING:
    from matplotlib.figure import Figure

__all__ = [
    "Options",
    "Run",
    "Plot",
    "PlotPlan",
    "Report",
    "Animate",
    "SpaceRobotExperimentParams",
    "SpaceRobotGains",
    "SpaceRobotExperiment",
    "NonlinearInverse",
    "INVERSE_OPTIONS",
]

_ROBOT = "space-robot"
_DEG = np.pi / 180.0

#: Options of the nonlinear inverse in the experiment: window decay 1e-4, Hermite-Simpson step
#: 0.1 s, the relative degree counted as lost when the smallest singular value of the decoupling
#: matrix falls below 1e-3 of its value at the start (the torques needed grow like its inverse) and
#: 4 steps of amplitude continuation per duration (30 Newton iterations per step).
INVERSE_OPTIONS = {"tolerance": 1e-4, "time_step": 0.1, "decoupling_tolerance": 1e-3,
                   "continuation": 4}


@dataclass(frozen=True)
class SpaceRobotExperimentParams(SpaceRobotParams):
    """The robot (:class:`SpaceRobotParams`, thesis symbols) plus the linearization point of the
    planning (a choice the thesis fixes in Sec. 7.4.2 but which changes the answer).

    Attributes
    ----------
    m_x0, i_x0 : float
        Spacecraft mass [kg] and moment of inertia about its mass centre [kg m^2] (100, 150).
    l1, l2, rho1, rho2 : float
        Link lengths [m] (5, 5) and masses per unit length [kg/m] (0.2, 0.2).
    EI1, EI2 : float
        Bending stiffnesses [N m^2] (40, 40).
    m_e1, m_e2, i_b1, i_b2 : float
        Tip masses [kg] (0.1, 0.1) and hub inertias [kg m^2] (20, 20).
    alpha_d : float
        Damping ratio, ``C_i = alpha_d K_i`` [s] (0.025).
    k1, k2 : float
        Constants of the admissible functions (7.2) (1, 0.01).
    h, d : float
        Hub of link 1 in the spacecraft body frame [m] (1.5, 0).
    kinematics : {"exact", "thesis"}
        Velocities (6.9)-(6.10) (default) or (6.11)-(6.14) (see :class:`SpaceRobotParams`).
    theta_lin1, theta_lin2 : float
        Joint angles of the linearization point [rad] (25 deg, 45 deg).
    theta0_lin : float
        Spacecraft attitude of the linearization point [rad] (30 deg).
    output : {"thesis", "exact"}
        The output of the experiment: (7.16)-(7.17) (default here, as the issue specifies) or the
        true tip point of the assumed-modes field (the robot module's default).  Both agree to
        first order, so the planning (linear) does not depend on it; the nonlinear inverse does.
    """

    theta_lin1: float = 25.0 * _DEG
    theta_lin2: float = 45.0 * _DEG
    theta0_lin: float = 30.0 * _DEG
    output: str = "thesis"

    def Robot(self) -> SpaceRobotParams:
        """The robot's parameters alone."""
        names = {f.name for f in dataclasses.fields(SpaceRobotParams)}
        return SpaceRobotParams(**{k: getattr(self, k) for k in names})

    def Problem(self, num_terms: int = 3, t0: float = 10.0) -> PlanningProblem:
        """The planning problem of Sec. 7.5 with this linearization point.

        Parameters
        ----------
        num_terms : int
            Number ``n`` of terms of (7.35).
        t0 : float
            Start of the move [s] (thesis: 10).

        Returns
        -------
        PlanningProblem
            The thesis's weights and bounds (7.63) otherwise.
        """
        return PlanningProblem(num_terms=num_terms, t0=t0,
                               theta_lin=(self.theta_lin1, self.theta_lin2),
                               theta0_lin=self.theta0_lin)


@dataclass(frozen=True)
class SpaceRobotGains:
    """Joint PD gains of (6.69) / (7.69) (the ``--gains`` object).

    Attributes
    ----------
    Kp : float or (2,) tuple
        [N m / rad] (50, 50): a positive number (both joints) or a pair; stored as a pair.
    Kd : float or (2,) tuple
        [N m s / rad] (50, 50): as ``Kp``.

    Raises
    ------
    ValueError
        A gain that is not positive and finite (the message names it).
    """

    Kp: tuple = (50.0, 50.0)
    Kd: tuple = (50.0, 50.0)

    def __post_init__(self):
        for name in ("Kp", "Kd"):
            v = tuple(float(x) for x in np.broadcast_to(np.asarray(getattr(self, name), float), 2))
            if min(v) <= 0 or not np.all(np.isfinite(v)):
                raise ValueError(f"gains: {name} must be positive and finite, got {v}")
            object.__setattr__(self, name, v)

    def Matrix(self) -> np.ndarray:
        """``K = [diag(Kp), diag(Kd)]``, ``(2, 4)``, acting on ``[theta, thetadot]``."""
        return np.hstack([np.diag(self.Kp), np.diag(self.Kd)])


@dataclass(frozen=True)
class Options:
    """Everything a run needs; the defaults are the command line's.

    Attributes
    ----------
    params : SpaceRobotExperimentParams
        Robot and linearization point (``--set NAME=VALUE``).
    reference : dict or None
        The ``--reference`` object: ``{"profile": "thesis"}`` (default, None: the planned move;
        only ``t0`` may be given) or a profile of :data:`drake_stableinv.trajectories.PROFILES`
        with optional ``t0``, ``tf``, ``y0``, ``yf`` (default: the planned duration and the
        thesis's end points).
    gains : SpaceRobotGains
        Joint PD gains (``--gains``).
    start_time : float or None
        Start of the simulations [s] (default: the start of the inverse's window).
    solver : {"snopt", "ipopt"}
        Planning solver (``--solver``).
    terms : int
        Number ``n`` of terms of (7.35) (``--terms``), >= 1.
    plan_only : bool
        Stop after planning (``--plan-only``).
    planning_model : {"exact", "linear"}
        ``--planning-model``: plan on the exact model's nonlinear inverse (the default,
        :func:`drake_stableinv.planning.PlanExactTrajectory`, which also evaluates the Table 7.1
        moves on the exact model) or on the closed-form linear inverse (the thesis's method,
        Sec. 7.4).
    """

    params: SpaceRobotExperimentParams = SpaceRobotExperimentParams()
    reference: dict | None = None
    gains: SpaceRobotGains = SpaceRobotGains()
    start_time: float | None = None
    solver: str = "snopt"
    terms: int = 3
    plan_only: bool = False
    planning_model: str = "exact"


# --------------------------------------------------------------------------------------------
# Nonlinear inverse on the exact reduced model
# --------------------------------------------------------------------------------------------


def NonlinearInverse(robot: SpaceRobotParams, reference, *, method: str | None = None,
                     tolerance: float = 1e-5, time_step: float = 0.05, **options):
    """Stable inverse of ``reference`` (tip positions) on the exact zero-momentum reduction.

    Parameters
    ----------
    robot : SpaceRobotParams
    reference : Reference
        The tip trajectory (2 outputs) [m].
    method : str, optional
        A registered nonlinear method (default ``"sweep"``, else ``"min_energy"``).
    tolerance : float
        Decay at the window ends.
    time_step : float
        Collocation step [s] (Hermite-Simpson).
    **options
        Further keyword options of :func:`drake_stableinv.ComputeStableInverse` (e.g.
        ``decoupling_tolerance``, ``continuation``, ``initial_guess``: see
        :data:`INVERSE_OPTIONS`).

    Returns
    -------
    StableInverseResult
        ``x_d`` in the tip coordinates ``[y, q, ydot, qdot]`` of :class:`TipCoordinatePlant`.

    Raises
    ------
    StableInversionError
        The inversion fails (its subclasses
        :class:`ConvergenceError`, :class:`RelativeDegreeError`; the latter with the arm
        configuration where the relative degree was lost in its message).
    """
    if method is None:
        method = "sweep"
    plant = TipCoordinatePlant(robot)
    ctx = plant.CreateDefaultContext()
    x0 = np.zeros(12)
    x0[:2] = reference.y0
    ctx.SetContinuousState(x0)
    plant.get_input_port(0).FixValue(ctx, np.zeros(2))
    try:
        return ComputeStableInverse(plant, reference, context=ctx, method=method,
                                    tolerance=tolerance, time_step=time_step,
                                    reference_dynamics="system", **options)
    except RelativeDegreeError as err:
        config = Configuration(robot, err.state)
        if config is None:
            raise
        raise RelativeDegreeError(
            f"{err} -- arm configuration there: theta = {_Fmt(config['theta_deg'])} deg, q = "
            f"{_Fmt(config['q'])}, decoupling ratio sigma_min(beta) / start = "
            f"{config['decoupling_ratio']:.3g}", time=err.time, state=err.state) from err


def _Fmt(v):
    """``[a, b, ...]`` with 4 significant digits."""
    return "[" + ", ".join(f"{float(a):.4g}" for a in np.ravel(v)) + "]"


# --------------------------------------------------------------------------------------------
# The experiment
# --------------------------------------------------------------------------------------------


@dataclass
class SpaceRobotExperiment:
    """Everything one run computes (the report and the figures are made from it).

    Attributes
    ----------
    params : SpaceRobotExperimentParams
    problem : PlanningProblem
    plan : PlanningResult
    thesis_eval, sinusoid_eval : TrajectoryEvaluation
        The thesis's ``p*``, ``tf*`` (7.64) and the sinusoid (7.70) on the planning model.
    model : LinearInverseModel
        The closed-form linear inverse of the planning.
    gains : SpaceRobotGains
    reference : Reference or None
        The move that was to be inverted (planned or given).
    reference_spec : dict
        Its report object.
    plan_only : bool
        The run stopped after planning.
    inverse : StableInverseResult or None
        The nonlinear inverse of the reported move.
    inverse_reference : Reference or None
        The reported move (the planned one, or the shortest feasible one of its shape).
    inverse_error : str or None
        Why the planned move has no inverse.
    min_feasible : float or None
        The shortest duration with an inverse found [s].
    attempts : list
        One record per attempted duration (``dataclasses.asdict`` gives the report's rows).
    tracking, baseline : dict or None
        Tracking results with feedforward + PD and with PD alone.
    sim : dict or None
        The simulated signals (times, tip, state, torques; planned spacecraft motion).
    decoupling : dict or None
        ``min_ratio`` and ``time`` of ``sigma_min`` of the decoupling matrix along the inverse
        relative to its start.
    verification : dict or None
        The residuals of the inverse on the reduced model and the full plant, and
        ``open_loop_replay``.
    inverse_options : dict
        The options of the nonlinear inverse used.
    min_feasible_bracket : list or None
        ``[longest failed duration below min_feasible, min_feasible]`` [s] (warm-started
        failures only, when there are any).
    planning_model : {"linear", "exact"}
    exact_plan : ExactPlanningResult or None
        The plan on the exact model (``planning_model="exact"``; ``plan`` is then the linear
        plan of the comparison).
    exact_table : list or None
        The Table 7.1 analog on the exact model (one dict per move).
    """

    params: SpaceRobotExperimentParams
    problem: PlanningProblem
    plan: PlanningResult
    thesis_eval: object
    sinusoid_eval: object
    model: LinearInverseModel
    gains: SpaceRobotGains
    reference: object                     # the move that was inverted (planned or given)
    reference_spec: dict
    plan_only: bool = False
    inverse: object = None                # StableInverseResult of the reported move
    inverse_reference: object = None
    inverse_error: str | None = None
    min_feasible: float | None = None
    attempts: list = field(default_factory=list)
    tracking: dict | None = None
    baseline: dict | None = None
    sim: dict | None = None
    decoupling: dict | None = None
    verification: dict | None = None
    inverse_options: dict = field(default_factory=dict)
    min_feasible_bracket: list | None = None
    planning_model: str = "linear"
    exact_plan: object = None
    exact_table: list | None = None

    @property
    def planned_reference(self):
        """The planned move of the run's planning model."""
        return self.exact_plan.reference if self.exact_plan is not None else self.plan.reference


def Run(options: Options = Options(), progress=None) -> SpaceRobotExperiment:
    """Plan, invert and track (see the module docstring).

    Parameters
    ----------
    options : Options
        What to run (default: the thesis's experiment with SNOPT).
    progress : callable(str), optional
        Receives progress lines.

    Returns
    -------
    SpaceRobotExperiment

    Raises
    ------
    ValueError
        ``terms < 1``, params not :class:`SpaceRobotExperimentParams`, unknown reference keys or
        profile, or keys other than ``t0`` with the thesis profile.
    SolverUnavailableError
        The planning solver is not available.
    """
    progress = progress or (lambda m: None)
    if int(options.terms) < 1:
        raise ValueError(f"--terms must be >= 1, got {options.terms}")
    if options.planning_model not in ("linear", "exact"):
        raise ValueError(f"unknown planning model {options.planning_model!r}; valid: "
                         "['exact', 'linear']")
    if not isinstance(options.params, SpaceRobotExperimentParams):
        raise ValueError("space-robot: params must be SpaceRobotExperimentParams")
    spec = {} if options.reference is None else dict(options.reference)
    unknown = set(spec) - {"profile", "t0", "tf", "y0", "yf"}
    if unknown:
        raise ValueError(f"unknown reference keys {sorted(unknown)}; valid keys: "
                         "['profile', 't0', 'tf', 'y0', 'yf']")
    profile = spec.get("profile", "thesis")
    if profile not in ("thesis", *PROFILES):
        raise ValueError(f"unknown reference profile {profile!r}; valid: "
                         f"{['thesis', *sorted(PROFILES)]}")
    if profile == "thesis" and set(spec) - {"profile", "t0"}:
        raise ValueError("space-robot: the thesis reference is the planned move; only 't0' may be "
                         "given with profile 'thesis'")
    exp = _Plan(options, spec, progress)
    if options.plan_only or exp.reference is None:
        return exp
    exp.inverse_options = dict(INVERSE_OPTIONS)
    if profile == "thesis" and exp.exact_plan is not None:
        InvertExactPlan(exp, NonlinearInverse, progress)
    elif profile == "thesis":
        _InvertPlanned(exp, progress)
    else:
        try:
            exp.inverse = NonlinearInverse(exp.params.Robot(), exp.reference,
                                           **exp.inverse_options)
            exp.inverse_reference = exp.reference
        except StableInversionError as err:
            exp.inverse_error = str(err)
    if exp.inverse is not None:
        _Track(exp, options.start_time, profile == "thesis", progress)
    return exp


def _Plan(options, spec, progress):
    """The experiment after planning, with the move to invert (``spec``: the checked reference)."""
    params, num_terms, solver = options.params, int(options.terms), options.solver
    robot = params.Robot()
    profile = spec.get("profile", "thesis")
    problem = params.Problem(num_terms=num_terms, t0=float(spec.get("t0", 10.0)))
    progress("closed-form linear stable inverse (Sec. 7.4)")
    model = LinearInverseModel(robot, problem)
    progress(f"planning with {solver.upper()} (Definition 10)")
    plan = PlanTrajectory(robot, problem, solver=solver, model=model)
    progress(f"planned: tf - t0 = {plan.tf_minus_t0:.6g} s, J = {plan.cost:.6g} "
             f"({plan.solution_status}, {plan.runtime_s:.2f} s)")
    exact_plan = None
    if options.planning_model == "exact":
        progress(f"planning on the exact model with {solver.upper()}")
        exact_plan = PlanExactTrajectory(robot, problem, solver=solver, progress=progress)
        progress(f"planned (exact model): tf - t0 = {exact_plan.tf_minus_t0:.6g} s, J = "
                 f"{exact_plan.cost:.6g} ({exact_plan.solution_status}, "
                 f"{exact_plan.runtime_s:.1f} s)")
    thesis_eval = EvaluateTrajectory(robot, problem, THESIS_TF_STAR_MINUS_T0,
                                     NormalizedCoefficients(THESIS_P_STAR), model=model)
    sinus_eval = EvaluateTrajectory(robot, problem, THESIS_TF_STAR_MINUS_T0,
                                    SinusoidCoefficients(num_terms), model=model)
    if profile == "thesis":
        reference = plan.reference if exact_plan is None else exact_plan.reference
        out_spec = reference.to_dict() if reference is not None else {}
        out_spec["profile"] = "thesis"
    else:
        y0, yf = problem.Endpoints(robot)
        cls = PROFILES[profile]
        reference = cls(float(spec.get("t0", problem.t0)),
                        float(spec.get("tf", problem.t0 + plan.tf_minus_t0)),
                        np.asarray(spec.get("y0", y0), float), np.asarray(spec.get("yf", yf), float))
        out_spec = reference.to_dict()
    return SpaceRobotExperiment(params=params, problem=problem, plan=plan, thesis_eval=thesis_eval,
                                sinusoid_eval=sinus_eval, model=model, gains=options.gains,
                                reference=reference, reference_spec=out_spec,
                                plan_only=options.plan_only,
                                planning_model=options.planning_model, exact_plan=exact_plan)


def _InvertPlanned(exp, progress):
    """The inverse of the planned move, else of the shortest feasible move of its shape."""
    robot, problem, plan, opts = exp.params.Robot(), exp.problem, exp.plan, exp.inverse_options
    res, T_used, attempts = InverseWithDurationContinuation(
        robot, problem, plan.p, plan.tf_minus_t0, invert=NonlinearInverse, progress=progress,
        max_duration=3.0 * plan.tf_minus_t0, **opts)
    exp.attempts = attempts
    if not attempts[0].ok:
        exp.inverse_error = attempts[0].error
        exp.min_feasible = T_used
        # warm-started failures bound the result (a cold one may fail where a warm one converges)
        warm = [a.tf_minus_t0 for a in attempts if not a.ok and a.warm_start is not None
                and (T_used is None or a.tf_minus_t0 < T_used)]
        failed = warm or [a.tf_minus_t0 for a in attempts if not a.ok
                          and (T_used is None or a.tf_minus_t0 < T_used)]
        exp.min_feasible_bracket = [max(failed), T_used]
    if res is None:
        return
    exp.inverse = res
    exp.inverse_reference = problem.Reference(robot, T_used, plan.p)
    if not attempts[0].ok and "time_step" in opts:
        # the shortest move is under-resolved by the search's step (its peak u_d grows at half
        # the step): solve it again at half the step, warm-started from the search's inverse
        fine = dict(opts, time_step=0.5 * opts["time_step"])
        progress(f"refining the inverse of tf - t0 = {T_used:.4g} s with time_step = "
                 f"{fine['time_step']:g} s (warm start)")
        try:
            exp.inverse = NonlinearInverse(robot, exp.inverse_reference, initial_guess=res, **fine)
            exp.inverse_options = dict(fine)
        except StableInversionError as err:
            progress(f"refinement failed ({type(err).__name__}); keeping the inverse "
                     f"with time_step = {opts['time_step']:g} s")


def _Track(exp, start_time, planned_move, progress):
    """Verify the inverse, simulate feedforward + joint PD and the PD-alone baseline."""
    robot, res, ref, gains = exp.params.Robot(), exp.inverse, exp.inverse_reference, exp.gains
    progress("verifying the inverse on the reduced model and the full plant")
    exp.verification = VerifyInverse(robot, res, ref)
    exp.verification["open_loop_replay"] = ReplayOpenLoop(robot, res, ref)
    joint, times, r, rd = DesiredJointTrajectory(robot, res)
    planned = PlannedSpacecraftMotion(robot, times, r, rd)
    t_a, t_b = res.window
    t_start = t_a if start_time is None else float(start_time)
    theta_start = np.asarray(exp.problem.theta_initial) if planned_move else \
        InverseKinematics(robot, ref.y0, np.zeros(4))
    progress("simulating the free-floating plant with feedforward + joint PD")
    ts, y, x, u, rt = SimulateTracking(robot, res.u_d, joint, gains, start_time=t_start,
                                       end_time=t_b, theta_start=theta_start)
    progress("simulating the baseline (joint PD alone)")
    rigid = RigidJointTrajectory(robot, ref, t_a, t_b)
    _, yb, xb, ub, rtb = SimulateTracking(robot, None, rigid, gains, start_time=t_start,
                                          end_time=t_b, theta_start=theta_start)
    ratio, t_ratio = DecouplingAlongInverse(robot, times, r)
    exp.decoupling = {"min_ratio": ratio, "time": t_ratio}
    exp.sim = {"times": ts, "y": y, "x": x, "u": u, "planned_spacecraft": planned,
               "planned_times": times, "baseline_y": yb, "baseline_x": xb, "baseline_u": ub}
    yd = ref.value(ts)
    other = "exact" if robot.output == "thesis" else "thesis"
    y_other = TipPosition(dataclasses.replace(robot, output=other), x[3:9])
    y_other_d = TipPosition(dataclasses.replace(robot, output=other),
                            np.vstack([np.interp(ts, times, r[k]) for k in range(6)]))
    exp.tracking = {
        "start_time": float(t_start),
        "max_error": np.abs(y - yd).max(axis=1).tolist(),
        "final_error": np.abs(y[:, -1] - yd[:, -1]).tolist(),
        "output": robot.output,
        f"max_error_{other}_output_vs_inverse": np.abs(y_other - y_other_d).max(axis=1).tolist(),
        "runtime_s": float(rt),
        "momentum_drift": MomentumDrift(robot, x),
        "spacecraft_final": x[:3, -1].tolist(),
        "spacecraft_planned": planned[:, -1].tolist(),
        "spacecraft_max_deviation": np.abs(
            np.vstack([np.interp(ts, times, planned[k]) for k in range(3)]) - x[:3]).max(axis=1)
        .tolist(),
        "max_abs_u": np.abs(u).max(axis=1).tolist(),
        "max_abs_q": np.abs(x[5:9]).max(axis=1).tolist(),
        "gains": {"Kp": list(gains.Kp), "Kd": list(gains.Kd)},
        "integrator_accuracy": TRACKING_ACCURACY,
    }
    exp.baseline = {
        "name": "joint PD alone (rigid inverse kinematics of y_d, no feedforward)",
        "max_error": np.abs(yb - yd).max(axis=1).tolist(),
        "final_error": np.abs(yb[:, -1] - yd[:, -1]).tolist(),
        "spacecraft_final": xb[:3, -1].tolist(),
        "max_abs_u": np.abs(ub).max(axis=1).tolist(),
        "max_abs_q": np.abs(xb[5:9]).max(axis=1).tolist(),
        "momentum_drift": MomentumDrift(robot, xb),
        "runtime_s": float(rtb),
    }


# --------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------


def Report(experiment: SpaceRobotExperiment) -> dict:
    """The report of DESIGN.md section 3 plus ``planning`` (what ``--json`` writes).

    Parameters
    ----------
    experiment : SpaceRobotExperiment

    Returns
    -------
    dict
        ``robot``, ``parameters``, ``reference``, ``model``, the zero-dynamics, open- and
        closed-loop eigenvalues of the linearization at the initial configuration, ``planning``
        (solver, the optimum's cost terms, norms, maxima and residuals, the thesis's ``p*`` and
        the sinusoid on the same model, Table 7.1, the modelling choices); unless ``plan_only``,
        ``inverse`` and, after a simulation, ``tracking`` and ``baseline``.
    """
    exp = experiment
    robot = exp.params.Robot()
    th0 = np.asarray(exp.problem.theta_initial)
    Z0 = ThesisLinearZeroDynamics(robot, th0, 0.0)
    A, B, _ = ReducedLinearization(robot, th0)
    K = exp.gains.Matrix()
    S = np.zeros((4, 12))
    S[0, 0] = S[1, 1] = S[2, 6] = S[3, 7] = 1.0
    report = {
        "robot": _ROBOT,
        "parameters": dataclasses.asdict(exp.params),
        "reference": exp.reference_spec,
        "model": "zero-momentum reduction (exact) of the free-floating robot; eigenvalues of its "
                 "linearization at the initial configuration",
        "zero_dynamics_eigenvalues": EigenvaluePairs(np.linalg.eigvals(Z0.A_q)),
        "open_loop_eigenvalues": EigenvaluePairs(np.linalg.eigvals(A)),
        "closed_loop_eigenvalues": EigenvaluePairs(np.linalg.eigvals(A - B @ K @ S)),
        "planning": _Planning(exp),
    }
    if exp.plan_only:
        return report
    inv = SearchReport(exp) if exp.inverse_error is not None else {}
    if exp.inverse is not None:
        res = exp.inverse
        met = res.Metrics()
        inv.update({
            "method": res.method,
            "iterations": int(res.iterations),
            "window": [float(res.window[0]), float(res.window[1])],
            "u_d_peak": list(met.u_d_peak),
            "u_d_l2": float(met.u_d_l2),
            "preactuation_s": list(met.preactuation_s),
            "postactuation_s": list(met.postactuation_s),
            "runtime_s": float(res.runtime_s),
            "error_estimate": met.error_estimate,
            "tf_minus_t0": float(exp.inverse_reference.tf - exp.inverse_reference.t0),
            "move": ("the planned move" if exp.inverse_error is None else
                     "the shortest feasible move with the planned shape p (the planned one has "
                     "no inverse)"),
            "model": f"exact zero-momentum reduction in tip coordinates, output "
                     f"{'(7.16)-(7.17)' if robot.output == 'thesis' else 'exact tip point'}",
            "options": dict(exp.inverse_options),
            "max_abs_q": np.abs(res.x_samples[2:6]).max(axis=1).tolist(),
            "preview_zeros": res.info.get("preview_zeros"),
            "planning_constraints": (ConstraintCheck(exp.problem, res) if exp.exact_plan is None
                                     else SampledConstraintCheck(exp.problem, res)),
        })
        if exp.verification is not None:
            inv["verification"] = dict(exp.verification)
        if exp.decoupling is not None:
            inv["decoupling_min_ratio"] = exp.decoupling["min_ratio"]
            inv["decoupling_min_time"] = exp.decoupling["time"]
    report["inverse"] = inv
    if exp.tracking is not None:
        report["tracking"] = dict(exp.tracking, move=inv.get("move"))
        report["baseline"] = exp.baseline
    return report


def _Planning(exp):
    """The report's ``planning`` object of the run's planning model."""
    if exp.exact_plan is None:
        return dict(PlanningReport(exp), model="linear")
    out = dict(ExactPlanningReport(exp.exact_plan), model="exact")
    out["linear_plan"] = PlanningReport(exp)
    out["table_7_1_analog"] = exp.exact_table
    out["thesis_table_7_1"] = out["linear_plan"].pop("thesis_table_7_1")
    out["choices"] = out["linear_plan"].pop("choices")
    return out


# --------------------------------------------------------------------------------------------
# Figures (7.2-7.5) and the animation
# --------------------------------------------------------------------------------------------


def Plot(experiment: SpaceRobotExperiment) -> "Figure":
    """Figures 7.2-7.5 analogs: planned motion (rigid) snapshots, the planned tip trajectory,
    ``u_d`` of the inverse, planned vs simulated tip (what ``--plot`` writes).

    Parameters
    ----------
    experiment : SpaceRobotExperiment
        A run with a planned reference (a plan-only run leaves the last panel empty).

    Returns
    -------
    matplotlib.figure.Figure
        2 x 2 axes, 110 dpi.
    """
    from matplotlib.figure import Figure  # matplotlib only for the figures

    exp = experiment
    fig = Figure(figsize=(12, 9))
    axes = fig.subplots(2, 2)
    DrawPlannedMotion(axes[0, 0], exp.params.Robot(), exp.planned_reference)
    DrawPlannedTip(axes[0, 1], exp.planned_reference)
    DrawFeedforward(axes[1, 0], exp)
    DrawTracking(axes[1, 1], exp)
    fig.tight_layout()
    fig.set_dpi(110)  # the resolution of the saved figure
    return fig


def PlotPlan(robot: SpaceRobotParams, reference) -> "Figure":
    """Figures 7.2 and 7.3 analogs of a planned move: the rigid arm at five instants (spacecraft
    fixed) and the tip trajectory.

    Parameters
    ----------
    robot : SpaceRobotParams
        The robot.
    reference : SeriesReference
        The planned move (e.g. :attr:`PlanningResult.reference`).

    Returns
    -------
    matplotlib.figure.Figure
        1 x 2 axes, 110 dpi.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 4.5))
    axes = fig.subplots(1, 2)
    DrawPlannedMotion(axes[0], robot, reference)
    DrawPlannedTip(axes[1], reference)
    fig.tight_layout()
    fig.set_dpi(110)  # the resolution of the saved figure
    return fig


def Animate(experiment: SpaceRobotExperiment, meshcat) -> None:
    """Draw the simulated free-floating robot (feedforward + PD) and the desired tip path (on the
    planned spacecraft motion) as ``meshcat``'s animation; nothing without a simulation.

    Parameters
    ----------
    experiment : SpaceRobotExperiment
    meshcat : pydrake.geometry.Meshcat
    """
    sim = experiment.sim
    if sim is None:
        return
    robot = experiment.params.Robot()
    tip = SpaceRobotTipPathFromOutput(robot, experiment.inverse_reference.value(sim["planned_times"]),
                                      sim["planned_spacecraft"])
    AnimateArm(meshcat, sim["times"], sim["x"], robot, desired_tip_path=tip)
