"""Thesis Chapter 7 end to end: optimal motion planning and tracking of the flexible space robot.

The experiment behind ``drake-stableinv run space-robot`` and ``diagrams/space_robot_motion.py``:

1. Planning (Definition 10, Sec. 7.5.2): the tip trajectory (7.35) minimizing (7.32) under
   (7.33)-(7.34) on the closed-form linear stable inverse (Sec. 7.4), with SNOPT or IPOPT
   (:mod:`drake_stableinv.planning.space_robot_planning`); the thesis's ``p*``, ``tf*`` (7.64) and
   the sinusoid (7.70) are evaluated on the same model (Table 7.1 analog).
2. The nonlinear stable inverse of the planned move on the *exact* zero-momentum reduction, in
   the tip coordinates ``s = [y, q]`` (:class:`~drake_stableinv.robots.space_robot.
   TipCoordinatePlant`), by :func:`drake_stableinv.ComputeStableInverse` (a registered nonlinear
   method: ``"sweep"``, else ``"min_energy"``).  The engine monitors the decoupling matrix
   (relative degree).  When the planned move has no inverse (lost relative degree or no
   convergence), the duration is continued upward with the same shape ``p``; the shortest
   duration with an inverse is bracketed and bisected (``min_feasible_tf_minus_t0``), and the
   inverse and tracking of that move are reported, labelled.
3. Tracking: the full free-floating 18-state plant from rest with the joint PD law (6.69) / (7.69)

       u = u_d - K_p (theta - theta_d) - K_d (thetadot - thetadot_d),

   ``theta_d`` from the inverse (inverse kinematics of ``(y_d, q_d)``), with the baseline PD alone
   around the rigid inverse kinematics of ``y_d`` (``q = 0``, no feedforward).  Reported: the tip
   error on a uniform grid, the spacecraft's final pose against the planned one (the zero-momentum
   integral along the inverse), and the drift of linear and angular momentum.

Choices (parameters; DESIGN.md section 4): modes (7.2) with ``k = (1, 0.01)`` multiplying the
bracket; hub offset ``(h, d) = (1.5, 0) m``; linearization point ``theta = (25, 45) deg``,
``theta0 = 30 deg``; gains ``K_p = 50 N m/rad``, ``K_d = 50 N m s/rad`` per joint (collocated joint
PD is passive, so any positive gains keep the loop stable; these give a closed-loop rigid-arm
bandwidth of about 1 rad/s for the ~60 kg m^2 joint inertia); the spacecraft starts at rest at
pose (0, 0, 0).
"""

import argparse
import dataclasses
import importlib
import time as _time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LogVectorOutput, MatrixGain, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.exceptions import (
    ConvergenceError,
    RelativeDegreeError,
    StableInversionError,
)
from drake_stableinv.inversion import ComputeStableInverse
from drake_stableinv.inversion.api import METHODS
from drake_stableinv.planning.space_robot_planning import (
    THESIS_P_STAR,
    THESIS_TABLE_7_1,
    THESIS_TF_STAR_MINUS_T0,
    EvaluateTrajectory,
    LinearInverseModel,
    NormalizedCoefficients,
    PlanningProblem,
    PlanningResult,
    PlanTrajectory,
    SinusoidCoefficients,
)
from drake_stableinv.robots.space_robot import (
    DecouplingMatrix,
    InverseKinematics,
    Momentum,
    ReducedFromTipCoordinates,
    ReducedLinearization,
    SpacecraftRates,
    SpaceRobotParams,
    SpaceRobotPlant,
    ThesisLinearZeroDynamics,
    TipCoordinatePlant,
)
from drake_stableinv.trajectories import PROFILES
from drake_stableinv.visualization import (
    AddMeshcatArguments,
    MaybeAnimate,
    SpaceRobotTipPathFromOutput,
)

__all__ = [
    "PARAMETERS",
    "ROBOT",
    "INVERSE_OPTIONS",
    "SpaceRobotExperimentParams",
    "SpaceRobotGains",
    "SpaceRobotExperiment",
    "InverseAttempt",
    "NonlinearInverse",
    "InverseWithDurationContinuation",
    "DesiredJointTrajectory",
    "DecouplingAlongInverse",
    "PlannedSpacecraftMotion",
    "MakeJointPdDiagram",
    "SimulateTracking",
    "PlanningReport",
    "RunExperiment",
    "MakeReport",
    "PlotExperiment",
    "ExtraArguments",
    "Run",
]

ROBOT = "space-robot"
DEG = np.pi / 180.0

#: Options of the nonlinear inverse in the experiment: window decay 1e-4, Hermite-Simpson step
#: 0.05 s, the relative degree counted as lost when the smallest singular value of the decoupling
#: matrix falls below 1e-3 of its value at the start (the torques needed grow like its inverse),
#: and 4 steps of amplitude continuation per duration.
INVERSE_OPTIONS = {"tolerance": 1e-4, "time_step": 0.05, "decoupling_tolerance": 1e-3,
                   "continuation": 4}


@dataclass(frozen=True)
class SpaceRobotExperimentParams(SpaceRobotParams):
    """The robot (:class:`SpaceRobotParams`, thesis symbols) plus the linearization point of the
    planning (a choice the thesis fixes in Sec. 7.4.2 but which changes the answer).

    Attributes
    ----------
    theta_lin1, theta_lin2 : float
        Joint angles of the linearization point [rad] (25 deg, 45 deg).
    theta0_lin : float
        Spacecraft attitude of the linearization point [rad] (30 deg).
    """

    theta_lin1: float = 25.0 * DEG
    theta_lin2: float = 45.0 * DEG
    theta0_lin: float = 30.0 * DEG

    def Robot(self) -> SpaceRobotParams:
        """The robot's parameters alone."""
        names = {f.name for f in dataclasses.fields(SpaceRobotParams)}
        return SpaceRobotParams(**{k: getattr(self, k) for k in names})

    def Problem(self, num_terms: int = 3, t0: float = 10.0) -> PlanningProblem:
        """The planning problem of Sec. 7.5 with this linearization point."""
        return PlanningProblem(num_terms=num_terms, t0=t0,
                               theta_lin=(self.theta_lin1, self.theta_lin2),
                               theta0_lin=self.theta0_lin)


PARAMETERS = SpaceRobotExperimentParams


@dataclass(frozen=True)
class SpaceRobotGains:
    """Joint PD gains of (6.69) / (7.69).

    Attributes
    ----------
    Kp : (2,) tuple
        [N m / rad] (50, 50).
    Kd : (2,) tuple
        [N m s / rad] (50, 50).
    """

    Kp: tuple = (50.0, 50.0)
    Kd: tuple = (50.0, 50.0)

    def __post_init__(self):
        for name in ("Kp", "Kd"):
            v = tuple(float(x) for x in np.broadcast_to(np.asarray(getattr(self, name), float), 2))
            if min(v) <= 0 or not np.all(np.isfinite(v)):
                raise ValueError(f"gains: {name} must be positive and finite, got {v}")
            object.__setattr__(self, name, v)

    @classmethod
    def FromDict(cls, d):
        """From the CLI's ``--gains`` object ``{"Kp": .., "Kd": ..}`` (numbers or pairs)."""
        if d is None:
            return cls()
        unknown = set(d) - {"Kp", "Kd"}
        if unknown:
            raise ValueError(f"unknown gains {sorted(unknown)}; valid: ['Kd', 'Kp']")
        base = cls()
        return cls(Kp=d.get("Kp", base.Kp), Kd=d.get("Kd", base.Kd))

    def Matrix(self) -> np.ndarray:
        """``K = [diag(Kp), diag(Kd)]``, ``(2, 4)``, acting on ``[theta, thetadot]``."""
        return np.hstack([np.diag(self.Kp), np.diag(self.Kd)])


# --------------------------------------------------------------------------------------------
# Nonlinear inverse on the exact reduced model, with continuation in the duration
# --------------------------------------------------------------------------------------------


def _EnsureNonlinearMethods():
    """Import the engine's nonlinear methods (registering them) if present."""
    if not METHODS:
        try:
            importlib.import_module("drake_stableinv.inversion.nonlinear")
        except ModuleNotFoundError:
            pass
    for name in ("sweep", "min_energy"):
        if name in METHODS:
            return name
    return None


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
        Collocation step [s] (Hermite-Simpson; 0.05 s resolves the fastest zero-dynamics mode,
        ``|lambda| ~ 13`` 1/s, to ~1e-5 relative).

    Returns
    -------
    StableInverseResult
        ``x_d`` in the tip coordinates ``[y, q, ydot, qdot]`` of :class:`TipCoordinatePlant`.
    """
    if method is None:
        method = _EnsureNonlinearMethods()
        if method is None:
            raise StableInversionError("no nonlinear inversion method is registered")
    plant = TipCoordinatePlant(robot)
    ctx = plant.CreateDefaultContext()
    x0 = np.zeros(12)
    x0[:2] = reference.y0
    ctx.SetContinuousState(x0)
    plant.get_input_port(0).FixValue(ctx, np.zeros(2))
    return ComputeStableInverse(plant, reference, context=ctx, method=method, tolerance=tolerance,
                                time_step=time_step, reference_dynamics="system", **options)


@dataclass
class InverseAttempt:
    """One attempt of the nonlinear inverse at a duration ``T`` [s]."""

    tf_minus_t0: float
    ok: bool
    error: str | None = None
    kind: str | None = None  # exception class name
    time: float | None = None  # where the relative degree was lost / the change was largest [s]
    state: list | None = None
    runtime_s: float = 0.0
    decoupling_ratio: float | None = None  # sigma_min(beta) / its start value at ``state``


def InverseWithDurationContinuation(robot: SpaceRobotParams, problem: PlanningProblem, p,
                                    duration: float, *, growth: float = 1.25,
                                    max_duration: float | None = None, bisections: int = 2,
                                    progress=None, **options):
    """The nonlinear inverse of the move ``(duration, p)``, continued in the duration on failure.

    If the move has no inverse, the duration is multiplied by ``growth`` until one exists (up to
    ``max_duration``), then the bracket ``[last failure, first success]`` is bisected
    ``bisections`` times: the shortest duration found with an inverse is used.

    Returns
    -------
    result : StableInverseResult or None
        Inverse of the shortest feasible move found (None if none up to ``max_duration``).
    duration_used : float or None
    attempts : list of InverseAttempt
    """
    progress = progress or (lambda m: None)
    max_duration = max_duration or problem.duration_bounds[1]
    attempts = []
    sigma0 = _SigmaMin(robot, np.concatenate([problem.theta_initial, np.zeros(4)])[:, None])[0]

    def attempt(T):
        ref = problem.Reference(robot, T, p)
        start = _time.perf_counter()
        try:
            res = NonlinearInverse(robot, ref, **options)
            attempts.append(InverseAttempt(T, True, runtime_s=_time.perf_counter() - start))
            progress(f"nonlinear inverse for tf - t0 = {T:.4g} s: converged")
            return res
        except (RelativeDegreeError, ConvergenceError, StableInversionError) as err:
            st = getattr(err, "state", None)
            ratio = None
            if st is not None and np.size(st) == 12 and np.all(np.isfinite(st)):
                try:
                    r, _ = ReducedFromTipCoordinates(robot, np.ravel(st)[:6], np.ravel(st)[6:])
                    ratio = float(_SigmaMin(robot, r[:, None])[0] / sigma0)
                except (ValueError, np.linalg.LinAlgError):
                    ratio = None
            attempts.append(InverseAttempt(
                T, False, error=str(err), kind=type(err).__name__,
                time=getattr(err, "time", None),
                state=None if st is None else [float(v) for v in np.ravel(st)],
                runtime_s=_time.perf_counter() - start, decoupling_ratio=ratio))
            progress(f"nonlinear inverse for tf - t0 = {T:.4g} s failed: {type(err).__name__}")
            return None

    res = attempt(duration)
    if res is not None:
        return res, duration, attempts
    lo, hi, best = duration, None, None
    T = duration
    while T < max_duration:
        T = min(T * growth, max_duration)
        r = attempt(T)
        if r is not None:
            hi, best = T, r
            break
        lo = T
    if best is None:
        return None, None, attempts
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        r = attempt(mid)
        if r is not None:
            hi, best = mid, r
        else:
            lo = mid
    return best, hi, attempts


def _SigmaMin(robot, r):
    """Smallest singular value of the decoupling matrix at each column of ``r (6, K)``."""
    return np.linalg.svd(DecouplingMatrix(robot, r), compute_uv=False)[:, -1]


def DecouplingAlongInverse(robot: SpaceRobotParams, times, r):
    """``(min ratio, time)`` of ``sigma_min(beta(r(t))) / sigma_min(beta(r(t_a)))`` along an
    inverse (the margin to the loss of relative degree)."""
    sig = _SigmaMin(robot, r)
    k = int(np.argmin(sig))
    return float(sig[k] / sig[0]), float(times[k])


def DesiredJointTrajectory(robot: SpaceRobotParams, result, num_samples: int | None = None):
    """``[theta_d; thetadot_d]`` (4) and ``[r_d; rdot_d]`` (12) from an inverse in tip
    coordinates, as cubic-Hermite ``PiecewisePolynomial`` on the inverse's window.

    Returns
    -------
    joint : PiecewisePolynomial (4 rows)
    times : (N,) ndarray
    r, rdot : (6, N) ndarrays
    """
    t_a, t_b = result.window
    n = num_samples or max(2001, int(np.ceil((t_b - t_a) / 0.01)) + 1)
    times = np.linspace(t_a, t_b, n)
    X = np.column_stack([result.x_d.value(t).ravel() for t in times])
    r, rd = ReducedFromTipCoordinates(robot, X[:6], X[6:])
    rdd = np.gradient(rd, times, axis=1)  # only the Hermite slopes of thetadot_d
    joint = PiecewisePolynomial.CubicHermite(times, np.vstack([r[:2], rd[:2]]),
                                             np.vstack([rd[:2], rdd[:2]]))
    return joint, times, r, rd


def PlannedSpacecraftMotion(robot: SpaceRobotParams, times, r, rdot, pose0=(0.0, 0.0, 0.0)):
    """Spacecraft pose ``(x0, y0, theta0)`` (3, N) along ``(r, rdot)`` at zero momentum (the
    integral of ``vdot = J_v(r) rdot``, trapezoid rule on ``times``)."""
    times = np.asarray(times, dtype=float)
    thd = SpacecraftRates(robot, np.zeros(times.size), r, rdot)[2]
    theta0 = pose0[2] + np.concatenate([[0.0], np.cumsum(0.5 * (thd[1:] + thd[:-1]) * np.diff(times))])
    v = SpacecraftRates(robot, theta0, r, rdot)
    out = np.zeros((3, times.size))
    out[2] = theta0
    for k in range(2):
        out[k] = pose0[k] + np.concatenate([[0.0], np.cumsum(0.5 * (v[k, 1:] + v[k, :-1])
                                                             * np.diff(times))])
    return out


# --------------------------------------------------------------------------------------------
# Tracking
# --------------------------------------------------------------------------------------------


def MakeJointPdDiagram(plant, u_d, joint_d, gains: SpaceRobotGains, log_period: float = 0.01):
    """``u = u_d + K (z_d - z)``, ``z = [theta, thetadot]`` measured from the plant's state.

    Parameters
    ----------
    plant : SpaceRobotPlant
    u_d : Trajectory (2 rows) or None
        Feedforward (None: PD alone).
    joint_d : Trajectory (4 rows)
        ``[theta_d; thetadot_d]``.
    gains : SpaceRobotGains

    Returns
    -------
    diagram, loggers : Diagram, dict of VectorLogSink (``y``, ``x``, ``u``)
    """
    K = gains.Matrix()
    S = np.zeros((4, 18))
    S[0, 3] = S[1, 4] = S[2, 12] = S[3, 13] = 1.0
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant)
    zd = builder.AddNamedSystem("joint_d", TrajectorySource(joint_d))
    gd = builder.AddNamedSystem("K_zd", MatrixGain(K))
    gx = builder.AddNamedSystem("K_z", MatrixGain(-K @ S))
    add = builder.AddNamedSystem("feedback", Adder(3 if u_d is not None else 2, 2))
    builder.Connect(zd.get_output_port(), gd.get_input_port())
    builder.Connect(plant.GetOutputPort("state"), gx.get_input_port())
    builder.Connect(gd.get_output_port(), add.get_input_port(0))
    builder.Connect(gx.get_output_port(), add.get_input_port(1))
    if u_d is not None:
        src = builder.AddNamedSystem("u_d", TrajectorySource(u_d))
        builder.Connect(src.get_output_port(), add.get_input_port(2))
    builder.Connect(add.get_output_port(), plant.GetInputPort("u"))
    loggers = {
        "y": LogVectorOutput(plant.GetOutputPort("y"), builder, log_period),
        "x": LogVectorOutput(plant.GetOutputPort("state"), builder, log_period),
        "u": LogVectorOutput(add.get_output_port(), builder, log_period),
    }
    diagram = builder.Build()
    return diagram, loggers


def SimulateTracking(robot: SpaceRobotParams, u_d, joint_d, gains: SpaceRobotGains, *,
                     start_time: float, end_time: float, theta_start, accuracy: float = 1e-7,
                     log_period: float = 0.01):
    """Simulate the full plant from rest (spacecraft at pose 0, undeformed arm at
    ``theta_start``) under the joint PD law; returns ``(times, y, x, u, runtime_s)``."""
    diagram, loggers = MakeJointPdDiagram(SpaceRobotPlant(robot), u_d, joint_d, gains, log_period)
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    ctx.SetTime(start_time)
    x0 = np.zeros(18)
    x0[3:5] = theta_start
    diagram.GetSubsystemByName("plant").GetMyMutableContextFromRoot(ctx).SetContinuousState(x0)
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    sim.Initialize()
    t = _time.perf_counter()
    sim.AdvanceTo(end_time)
    runtime = _time.perf_counter() - t
    logs = {k: v.FindLog(ctx) for k, v in loggers.items()}
    return (logs["y"].sample_times(), logs["y"].data(), logs["x"].data(), logs["u"].data(),
            runtime)


def _RigidJointTrajectory(robot, reference, t_a, t_b, n=4001):
    times = np.linspace(t_a, t_b, n)
    y = reference.value(times)
    th = InverseKinematics(robot, y, np.zeros((4, n)))
    thd = np.gradient(th, times, axis=1)
    thdd = np.gradient(thd, times, axis=1)
    return PiecewisePolynomial.CubicHermite(times, np.vstack([th, thd]), np.vstack([thd, thdd]))


# --------------------------------------------------------------------------------------------
# The experiment
# --------------------------------------------------------------------------------------------


@dataclass
class SpaceRobotExperiment:
    """Everything one run computes (the report and the figures are made from it)."""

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


def PlanningReport(exp: SpaceRobotExperiment) -> dict:
    """The report's ``planning`` object."""
    ev = exp.plan.evaluation

    def short(e):
        return {"tf_minus_t0": e.tf_minus_t0, "p": e.p.tolist(), "cost": e.cost,
                "u_l2": e.u_l2, "q_l2": e.q_l2, "feasible": bool(e.feasible),
                "violations": list(e.violations), "cost_terms": dict(e.cost_terms)}

    return {
        "solver": exp.plan.solver,
        "success": bool(exp.plan.success),
        "solution_status": exp.plan.solution_status,
        "tf_minus_t0": ev.tf_minus_t0,
        "p": ev.p.tolist(),
        "cost": ev.cost,
        "cost_terms": dict(ev.cost_terms),
        "u_l2": ev.u_l2,
        "q_l2": ev.q_l2,
        "max_abs_u": ev.max_abs_u.tolist(),
        "max_abs_q": ev.max_abs_q.tolist(),
        "max_abs_vdot": ev.max_abs_vdot.tolist(),
        "residuals": dict(ev.residuals),
        "runtime_s": exp.plan.runtime_s,
        "cpu_s": exp.plan.cpu_s,
        "thesis_p_star": short(exp.thesis_eval),
        "sinusoid": short(exp.sinusoid_eval),
        "thesis_table_7_1": THESIS_TABLE_7_1,
        "choices": {
            "mode_constants_k": [exp.params.k1, exp.params.k2],
            "hub_offset_h_d_m": [exp.params.h, exp.params.d],
            "linearization_theta_deg": [exp.problem.theta_lin[0] / DEG,
                                        exp.problem.theta_lin[1] / DEG],
            "linearization_theta0_deg": exp.problem.theta0_lin / DEG,
            "kinematics": exp.params.kinematics,
            "output": exp.params.output,
            "num_terms": exp.problem.num_terms,
            "p_star_normalization": "p_1 adjusted so that sum p = [1, 1] (printed sum 0.9999)",
        },
    }


def RunExperiment(params: SpaceRobotExperimentParams | None = None, *, solver: str = "snopt",
                  num_terms: int = 3, plan_only: bool = False, reference_spec=None,
                  gains: SpaceRobotGains | None = None, start_time: float | None = None,
                  progress=None, inverse_options: dict | None = None) -> SpaceRobotExperiment:
    """Plan, invert and track (see the module docstring)."""
    progress = progress or (lambda m: None)
    params = params or SpaceRobotExperimentParams()
    gains = gains or SpaceRobotGains()
    robot = params.Robot()
    spec = {} if reference_spec is None else dict(reference_spec)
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
    problem = params.Problem(num_terms=num_terms, t0=float(spec.get("t0", 10.0)))
    progress("closed-form linear stable inverse (Sec. 7.4)")
    model = LinearInverseModel(robot, problem)
    progress(f"planning with {solver.upper()} (Definition 10)")
    plan = PlanTrajectory(robot, problem, solver=solver, model=model)
    progress(f"planned: tf - t0 = {plan.tf_minus_t0:.6g} s, J = {plan.cost:.6g} "
             f"({plan.solution_status}, {plan.runtime_s:.2f} s)")
    thesis_eval = EvaluateTrajectory(robot, problem, THESIS_TF_STAR_MINUS_T0,
                                     NormalizedCoefficients(THESIS_P_STAR), model=model)
    sinus_eval = EvaluateTrajectory(robot, problem, THESIS_TF_STAR_MINUS_T0,
                                    SinusoidCoefficients(num_terms), model=model)
    if profile == "thesis":
        reference = plan.reference
        out_spec = reference.to_dict() if reference is not None else {}
        out_spec["profile"] = "thesis"
    else:
        y0, yf = problem.Endpoints(robot)
        cls = PROFILES[profile]
        reference = cls(float(spec.get("t0", problem.t0)),
                        float(spec.get("tf", problem.t0 + plan.tf_minus_t0)),
                        np.asarray(spec.get("y0", y0), float), np.asarray(spec.get("yf", yf), float))
        out_spec = reference.to_dict()
    exp = SpaceRobotExperiment(params=params, problem=problem, plan=plan, thesis_eval=thesis_eval,
                               sinusoid_eval=sinus_eval, model=model, gains=gains,
                               reference=reference, reference_spec=out_spec, plan_only=plan_only)
    if plan_only or reference is None:
        return exp
    # ---- nonlinear inverse ----
    opts = dict(INVERSE_OPTIONS if inverse_options is None else inverse_options)
    if profile == "thesis":
        res, T_used, attempts = InverseWithDurationContinuation(
            robot, problem, plan.p, plan.tf_minus_t0, progress=progress,
            max_duration=3.0 * plan.tf_minus_t0, **opts)
        exp.attempts = attempts
        if not attempts[0].ok:
            exp.inverse_error = attempts[0].error
            exp.min_feasible = T_used
        if res is not None:
            exp.inverse = res
            exp.inverse_reference = problem.Reference(robot, T_used, plan.p)
    else:
        try:
            exp.inverse = NonlinearInverse(robot, reference, **opts)
            exp.inverse_reference = reference
        except StableInversionError as err:
            exp.inverse_error = str(err)
    if exp.inverse is None:
        return exp
    # ---- tracking ----
    res = exp.inverse
    ref = exp.inverse_reference
    joint, times, r, rd = DesiredJointTrajectory(robot, res)
    planned = PlannedSpacecraftMotion(robot, times, r, rd)
    t_a, t_b = res.window
    t_start = t_a if start_time is None else float(start_time)
    theta_start = np.asarray(problem.theta_initial) if profile == "thesis" else \
        InverseKinematics(robot, ref.y0, np.zeros(4))
    progress("simulating the free-floating plant with feedforward + joint PD")
    ts, y, x, u, rt = SimulateTracking(robot, res.u_d, joint, gains, start_time=t_start,
                                       end_time=t_b, theta_start=theta_start)
    progress("simulating the baseline (joint PD alone)")
    rigid = _RigidJointTrajectory(robot, ref, t_a, t_b)
    tb_, yb, xb, ub, rtb = SimulateTracking(robot, None, rigid, gains, start_time=t_start,
                                           end_time=t_b, theta_start=theta_start)
    ratio, t_ratio = DecouplingAlongInverse(robot, times, r)
    exp.decoupling = {"min_ratio": ratio, "time": t_ratio}
    exp.sim = {"times": ts, "y": y, "x": x, "u": u, "planned_spacecraft": planned,
               "planned_times": times, "baseline_y": yb, "baseline_x": xb, "baseline_u": ub}
    yd = ref.value(ts)
    h0 = Momentum(robot, x[:9, 0], x[9:, 0])
    drift = max(float(np.abs(Momentum(robot, x[:9, k], x[9:, k]) - h0).max())
                for k in range(0, ts.size, max(1, ts.size // 2000)))
    exp.tracking = {
        "start_time": float(t_start),
        "max_error": np.abs(y - yd).max(axis=1).tolist(),
        "final_error": np.abs(y[:, -1] - yd[:, -1]).tolist(),
        "runtime_s": float(rt),
        "momentum_drift": drift,
        "spacecraft_final": x[:3, -1].tolist(),
        "spacecraft_planned": planned[:, -1].tolist(),
        "spacecraft_max_deviation": np.abs(
            np.vstack([np.interp(ts, times, planned[k]) for k in range(3)]) - x[:3]).max(axis=1)
        .tolist(),
        "max_abs_u": np.abs(u).max(axis=1).tolist(),
        "gains": {"Kp": list(gains.Kp), "Kd": list(gains.Kd)},
    }
    exp.baseline = {
        "name": "joint PD alone (rigid inverse kinematics of y_d, no feedforward)",
        "max_error": np.abs(yb - yd).max(axis=1).tolist(),
        "final_error": np.abs(yb[:, -1] - yd[:, -1]).tolist(),
        "spacecraft_final": xb[:3, -1].tolist(),
        "max_abs_u": np.abs(ub).max(axis=1).tolist(),
        "runtime_s": float(rtb),
    }
    return exp


def _Pairs(ev):
    ev = np.sort_complex(np.asarray(ev, dtype=complex))
    return [[float(v.real), float(v.imag)] for v in ev]


def MakeReport(exp: SpaceRobotExperiment) -> dict:
    """The report of DESIGN.md section 3 plus ``planning``."""
    robot = exp.params.Robot()
    th0 = np.asarray(exp.problem.theta_initial)
    Z0 = ThesisLinearZeroDynamics(robot, th0, 0.0)
    A, B, _ = ReducedLinearization(robot, th0)
    K = exp.gains.Matrix()
    S = np.zeros((4, 12))
    S[0, 0] = S[1, 1] = S[2, 6] = S[3, 7] = 1.0
    report = {
        "robot": ROBOT,
        "parameters": dataclasses.asdict(exp.params),
        "reference": exp.reference_spec,
        "model": "zero-momentum reduction (exact) of the free-floating robot; eigenvalues of its "
                 "linearization at the initial configuration",
        "zero_dynamics_eigenvalues": _Pairs(np.linalg.eigvals(Z0.A_q)),
        "open_loop_eigenvalues": _Pairs(np.linalg.eigvals(A)),
        "closed_loop_eigenvalues": _Pairs(np.linalg.eigvals(A - B @ K @ S)),
        "planning": PlanningReport(exp),
    }
    if exp.plan_only:
        return report
    inv = {}
    if exp.inverse_error is not None:
        inv["error"] = exp.inverse_error
        inv["min_feasible_tf_minus_t0"] = exp.min_feasible
        inv["attempts"] = [dataclasses.asdict(a) for a in exp.attempts]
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
            "tf_minus_t0": float(exp.inverse_reference.tf - exp.inverse_reference.t0),
            "move": ("the planned move" if exp.inverse_error is None else
                     "the shortest feasible move with the planned shape p (the planned one has "
                     "no inverse)"),
            "model": "exact zero-momentum reduction in tip coordinates",
            "options": {k: v for k, v in INVERSE_OPTIONS.items()},
        })
        if exp.decoupling is not None:
            inv["decoupling_min_ratio"] = exp.decoupling["min_ratio"]
            inv["decoupling_min_time"] = exp.decoupling["time"]
    report["inverse"] = inv
    if exp.tracking is not None:
        report["tracking"] = dict(exp.tracking, move=inv.get("move"))
        report["baseline"] = exp.baseline
    return report


# --------------------------------------------------------------------------------------------
# Figures (7.2-7.5)
# --------------------------------------------------------------------------------------------


def PlotExperiment(exp: SpaceRobotExperiment, path: str):
    """Figures 7.2-7.5 analogs in one PNG: planned motion (rigid) snapshots, the planned tip
    trajectory, ``u_d`` of the inverse, planned vs simulated tip."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from drake_stableinv.robots.space_robot import ArmPolylines, SpacecraftOutline

    robot = exp.params.Robot()
    ref = exp.plan.reference
    fig, axes = plt.subplots(2, 2, figsize=(12, 9))
    ax = axes[0, 0]
    T = ref.tf - ref.t0
    for k, tau in enumerate(np.linspace(0.0, 1.0, 5)):
        y = ref.value(ref.t0 + tau * T)
        th = InverseKinematics(robot, y, np.zeros(4))
        psi = np.concatenate([[0.0, 0.0, 0.0], th, np.zeros(4)])
        for link in ArmPolylines(robot, psi):
            ax.plot(link[:, 0], link[:, 1], "-", color=plt.cm.viridis(k / 4), lw=2)
        ax.annotate(str(k + 1), ArmPolylines(robot, psi)[1][-1])
    box = SpacecraftOutline(robot, np.zeros(9))
    ax.plot(box[:, 0], box[:, 1], "k-")
    ax.set_aspect("equal")
    ax.set_title("Fig. 7.2 analog: planned motion (rigid arm, spacecraft fixed)")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax = axes[0, 1]
    t = np.linspace(ref.t0 - 2, ref.tf + 2, 800)
    yv = ref.value(t)
    ax.plot(t, yv[0], label="y1 (planned)")
    ax.plot(t, yv[1], label="y2 (planned)")
    ax.set_title(f"Fig. 7.3 analog: planned tip trajectory, tf - t0 = {T:.3f} s")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[m]")
    ax.legend()
    ax = axes[1, 0]
    if exp.inverse is not None:
        tt = np.linspace(*exp.inverse.window, 2000)
        ud = np.column_stack([exp.inverse.u_d.value(x).ravel() for x in tt])
        ax.plot(tt, ud[0], label="u_d,1 (nonlinear)")
        ax.plot(tt, ud[1], label="u_d,2 (nonlinear)")
    S = exp.model.Signals(t - exp.problem.t0, T)
    lin = np.einsum("iKk,k->iK", S, exp.plan.p.reshape(-1))
    ax.plot(t, lin[0], "--", label="u_d,1 (linear, planning)")
    ax.plot(t, lin[1], "--", label="u_d,2 (linear, planning)")
    ax.set_title("Fig. 7.4 analog: u_d (nonlinear: inverted move; linear: planned move)")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("[N m]")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    if exp.sim is not None:
        ts = exp.sim["times"]
        ax.plot(ts, exp.inverse_reference.value(ts)[0], "k-", label="y_d1")
        ax.plot(ts, exp.inverse_reference.value(ts)[1], "k-", label="y_d2")
        ax.plot(ts, exp.sim["y"][0], "--", label="y1 (inverse + PD)")
        ax.plot(ts, exp.sim["y"][1], "--", label="y2 (inverse + PD)")
        ax.plot(ts, exp.sim["baseline_y"][0], ":", label="y1 (PD alone)")
        ax.plot(ts, exp.sim["baseline_y"][1], ":", label="y2 (PD alone)")
        ax.legend(fontsize=8)
    else:
        ax.text(0.5, 0.5, "no inverse / simulation", ha="center", transform=ax.transAxes)
    if exp.inverse_reference is not None:
        Ti = exp.inverse_reference.tf - exp.inverse_reference.t0
        label = "planned move" if exp.inverse_error is None else "shortest feasible move"
        ax.set_title(f"Fig. 7.5 analog: y_d and simulated tip ({label}, tf - t0 = {Ti:.3f} s)")
    else:
        ax.set_title("Fig. 7.5 analog: planned and simulated tip")
    ax.set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


_FLAGS = (
    ("--solver", {"dest": "space_robot_solver", "choices": ["snopt", "ipopt"], "default": "snopt",
                  "help": "space-robot: planning solver (default snopt)"}),
    ("--terms", {"dest": "space_robot_terms", "type": int, "default": 3,
                 "help": "space-robot: number n of terms of (7.35) (default 3)"}),
    ("--plan-only", {"dest": "space_robot_plan_only", "action": "store_true",
                     "help": "space-robot: stop after planning"}),
)


def ExtraArguments(parser: argparse.ArgumentParser):
    """Add ``--solver``, ``--terms``, ``--plan-only`` to the ``run`` parser (once)."""
    existing = set(parser._option_string_actions)  # noqa: SLF001 - argparse has no public query
    for flag, kwargs in _FLAGS:
        if flag not in existing:
            parser.add_argument(flag, **kwargs)
    AddMeshcatArguments(parser)


def Run(params, reference_spec, gains, start_time, progress, plot_path, extra) -> dict:
    """The ``drake-stableinv run space-robot`` contract (see :mod:`drake_stableinv.cli`).

    Parameters
    ----------
    params : SpaceRobotExperimentParams
    reference_spec : dict or None
        ``{"profile": "thesis"}`` (default: the planned move; ``t0`` may be given), or a
        ``cycloidal`` / ``quintic`` move between the thesis's configurations (keys override).
    gains : dict or None
        ``{"Kp": .., "Kd": ..}`` per joint.
    start_time : float or None
        Simulation start (default: the start of the inverse's window).
    progress : callable(str)
    plot_path : str or None
    extra : argparse.Namespace or None
        ``--solver``, ``--terms``, ``--plan-only``.
    """
    solver = getattr(extra, "space_robot_solver", "snopt") or "snopt"
    terms = getattr(extra, "space_robot_terms", 3) or 3
    plan_only = bool(getattr(extra, "space_robot_plan_only", False))
    if int(terms) < 1:
        raise ValueError(f"--terms must be >= 1, got {terms}")
    if not isinstance(params, SpaceRobotExperimentParams):
        raise ValueError("space-robot: params must be SpaceRobotExperimentParams")
    exp = RunExperiment(params, solver=solver, num_terms=int(terms), plan_only=plan_only,
                        reference_spec=reference_spec, gains=SpaceRobotGains.FromDict(gains),
                        start_time=start_time, progress=progress)
    report = MakeReport(exp)
    if exp.sim is not None:
        MaybeAnimate(extra, exp.sim["times"], exp.sim["x"], params.Robot(), progress=progress,
                     desired_tip_path=SpaceRobotTipPathFromOutput(
                         params.Robot(), exp.inverse_reference.value(exp.sim["planned_times"]),
                         exp.sim["planned_spacecraft"]))
    if plot_path:
        PlotExperiment(exp, plot_path)
        progress(f"figure written to {plot_path}")
    return report

