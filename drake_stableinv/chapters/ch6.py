"""Thesis Chapter 6 end to end: tip-trajectory tracking of the two-link flexible manipulator.

The experiment behind ``drake-stableinv run two-link``: :class:`Options` -> :func:`Run` ->
:func:`Report`, :func:`Plot` (Figs. 6.4, 6.6, 6.7), :func:`Animate` (Meshcat).

1. Zero dynamics of the tip-angle output (6.30)-(6.33) at the start equilibrium, the arm at rest
   at ``theta = y0``, ``q = 0`` (thesis Sec. 6.4.2: 5 stable / 3 unstable eigenvalues at
   ``y = [0, 90 deg]``, hyperbolic for ``alpha_d > 0``, not for ``alpha_d = 0``); the
   eigenvalues of the linearized forward dynamics open loop and with the joint PD law (Tables 6.2
   and 6.3, :func:`ThesisTables`).
2. The stable inverse ``(x_d, u_d)`` of the reference on the full nonlinear model (6.38)-(6.41)
   through :func:`drake_stableinv.ComputeStableInverse` (the Appendix-A sweep by default, the
   minimum-energy method as a cross-check), and its open-loop replay from ``x_d(t_a)``.
3. Approach II tracking (Sec. 4.1, Fig. 6.5) with the joint PD law (6.68)-(6.70),

       u = u_d - Kp (theta - theta_d) - Kd (theta' - theta_d'),     Kp = Kd = diag(0.5, 0.375),

   built by :func:`drake_stableinv.control.approaches.MakeApproachIIDiagram` (``TrajectorySource`` s
   of ``u_d`` and ``x_d``, of which the PD gain reads ``theta_d`` and ``theta_d'``, ``MatrixGain`` s,
   an ``Adder`` and the plant), simulated by a Drake ``Simulator`` from rest at ``start_time``
   (default 0: the feedforward before it is truncated, Sec. 4.2.2), errors on a uniform grid.
4. The baseline: computed torque (6.71) on the rigid model (``theta_d = y_d``,
   :mod:`drake_stableinv.baselines.computed_torque`), with the same gains and with gains tuned for
   the smallest tip error (:func:`TuneComputedTorqueGains`; stored in
   :data:`TUNED_COMPUTED_TORQUE_GAINS` for the default arm and reference).

The default reference (the thesis's Fig. 6.3 and "a similar profile for link one"): cycloidal
moves of the tip angles ``y1: 0 -> 45 deg`` and ``y2: 90 -> 30 deg`` on ``[1, 3]`` s.

Tables 6.2 and 6.3 do not reproduce from Table 6.1 (DESIGN.md section 4): the report's
``thesis_tables`` puts ours beside the thesis's values with the explanation.

Integration: Drake's error-controlled ``runge_kutta3`` at accuracy 1e-6 (the loops are not
stiff); errors are evaluated on a uniform 5 ms grid (the loggers' period).
"""

import dataclasses
import time as _time
from dataclasses import dataclass

import numpy as np

from drake_stableinv.baselines.computed_torque import MakeFeedforwardTrajectory
from drake_stableinv.chapters._ch6_baseline import (
    ACCURACY,
    LOG_PERIOD,
    ComputedTorqueTuning,
    SimulateComputedTorque,
    TuneComputedTorqueGains,
)
from drake_stableinv.chapters._ch6_gains import (
    THESIS_GAINS,
    TUNED_COMPUTED_TORQUE_GAINS,
    TwoLinkGains,
)
from drake_stableinv.chapters._ch6_tables import (
    THESIS_EQUILIBRIUM,
    THESIS_TABLE_6_2,
    THESIS_TABLE_6_3,
    ClosedLoopEigenvalues,
    OpenLoopEigenvalues,
    ThesisTables,
)
from drake_stableinv.chapters._common import (
    CheckStable,
    InverseReport,
    Pairs,
    ResolveReference,
    SimulatedSpan,
)
from drake_stableinv.control.approaches import MakeApproachIIDiagram, TrackingDiagram
from drake_stableinv.inversion import AnalyzeZeroDynamics, ComputeStableInverse
from drake_stableinv.robots.flexible_arm import FlexibleArm, FlexibleArmParams, TwoLinkParams
from drake_stableinv.simulation import (
    MakeFeedforwardDiagram,
    MaxTrackingError,
    SimulateDiagram,
    SimulationLog,
)
from drake_stableinv.trajectories import Cycloidal
from drake_stableinv.visualization import AnimateArm, TipPath

__all__ = [
    "Options",
    "Run",
    "Plot",
    "Report",
    "Animate",
    "TwoLinkExperiment",
    "TwoLinkGains",
    "DefaultReference",
    "RestState",
    "MakeStartContext",
    "OpenLoopEigenvalues",
    "ClosedLoopEigenvalues",
    "ThesisTables",
    "MakeTrackingDiagram",
    "SimulateFromRest",
    "ReplayOpenLoop",
    "SimulateComputedTorque",
    "ComputedTorqueTuning",
    "TuneComputedTorqueGains",
    "DEFAULT_START_TIME",
    "SIMULATION_TAIL_S",
    "REPLAY_TAIL_S",
    "INVERSE_TIME_STEP",
    "LOG_PERIOD",
    "ACCURACY",
    "THESIS_EQUILIBRIUM",
    "THESIS_GAINS",
    "TUNED_COMPUTED_TORQUE_GAINS",
    "THESIS_TABLE_6_2",
    "THESIS_TABLE_6_3",
]

ROBOT = "two-link"
#: Simulation start [s]: the plant at rest at the start equilibrium at t = 0.
DEFAULT_START_TIME = 0.0
#: The simulations end this long after the move, ``tf + 6 s`` (9 s for the default reference;
#: the slowest closed-loop mode of the computed-torque loop has settled by then).
SIMULATION_TAIL_S = 6.0
#: The open-loop replay of ``u_d`` runs from ``t_a`` to ``tf + 1 s`` (4 s by default): the
#: rigid modes are double integrators, so open loop the integration error grows without bound.
REPLAY_TAIL_S = 1.0
#: Sample step of the stable inverse [s] (the engine's default for tolerance 1e-8 is finer).
INVERSE_TIME_STEP = 5e-3
_BASELINE_NAME = ("computed torque (6.71) on the rigid model, theta_d = y_d, joint PD feedback "
                  "(thesis Sec. 6.4.3, Fig. 6.7)")


def DefaultReference() -> Cycloidal:
    """The default tip reference: cycloidal moves ``y1: 0 -> 45 deg``, ``y2: 90 -> 30 deg`` on
    ``[1, 3]`` s (thesis Fig. 6.3 for link two, "a similar profile" for link one) [rad]."""
    return Cycloidal(1.0, 3.0, [0.0, np.pi / 2], [np.pi / 4, np.pi / 6])


def RestState(params: FlexibleArmParams, y) -> np.ndarray:
    """The equilibrium at rest with tip angles ``y``: ``theta = y``, undeflected, ``v = 0``.

    Parameters
    ----------
    params : FlexibleArmParams
    y : (N,) array_like
        Tip angles [rad].

    Returns
    -------
    (2 n,) ndarray
        The state ``x = [q, v]``.
    """
    n = params.num_positions
    x = np.zeros(2 * n)
    x[:params.num_links] = np.asarray(y, dtype=float)
    return x


def MakeStartContext(plant, y0):
    """A context of ``plant`` at rest at the tip angles ``y0`` with the input fixed to zero.

    Parameters
    ----------
    plant : FlexibleArm
    y0 : (N,) array_like
        Tip angles [rad] (:func:`RestState`).

    Returns
    -------
    pydrake.systems.framework.Context
    """
    context = plant.CreateDefaultContext()
    context.SetContinuousState(RestState(plant.params(), y0))
    plant.GetInputPort("u").FixValue(context, np.zeros(plant.params().num_links))
    return context


def MakeTrackingDiagram(plant, result, gains: TwoLinkGains, *,
                        log_period: float = LOG_PERIOD) -> TrackingDiagram:
    """Approach II (Fig. 6.5, (6.69)): ``u = u_d - Kp (theta - theta_d) - Kd (theta' - theta_d')``.

    Subsystems ``plant``, ``u_d``, ``x_d`` (``TrajectorySource`` s), ``minus_gamma_x_d`` /
    ``gamma_x`` (``MatrixGain`` s ``K`` / ``-K`` that read only ``theta``, ``theta'``),
    ``u`` (``Adder``); exported output ``y``; loggers ``"y"``, ``"x"``, ``"u"``.

    Parameters
    ----------
    plant : FlexibleArm
        The plant (added to the diagram: pass a fresh one).
    result : StableInverseResult
        The stable inverse ``(x_d, u_d)``.
    gains : TwoLinkGains
        Its ``Kp``, ``Kd`` [N m/rad], [N m s/rad].
    log_period : float
        Period of the loggers [s] (the uniform error grid).

    Returns
    -------
    TrackingDiagram
    """
    return MakeApproachIIDiagram(plant, gains.PdGains(plant.params().num_positions), result,
                                 output_port="y", log_period=log_period)


def SimulateFromRest(diagram, loggers, params: FlexibleArmParams, y0, *, start_time: float,
                     end_time: float, accuracy: float = ACCURACY) -> SimulationLog:
    """Simulate a closed-loop diagram from rest at the tip angles ``y0`` at ``start_time``.

    Parameters
    ----------
    diagram : Diagram
        Contains the arm as the subsystem ``"plant"``.
    loggers : dict of VectorLogSink
        The diagram's loggers by name.
    params : FlexibleArmParams
        The plant's parameters (for :func:`RestState`).
    y0 : (N,) array_like
        Tip angles of the initial rest state [rad].
    start_time, end_time : float
        Simulated interval [s].
    accuracy : float
        Target accuracy of Drake's error-controlled integrator.

    Returns
    -------
    SimulationLog
    """
    return SimulateDiagram(diagram, loggers, start_time=start_time, end_time=end_time,
                           initial_state=RestState(params, y0), accuracy=accuracy)


def ReplayOpenLoop(params: FlexibleArmParams, result, end_time: float, *,
                   accuracy: float = 1e-9, log_period: float = LOG_PERIOD):
    """Drive the plant with ``u_d`` alone from ``x_d(t_a)`` at ``t_a`` to ``end_time``.

    Parameters
    ----------
    params : FlexibleArmParams
    result : StableInverseResult
        The inverse whose ``u_d`` is replayed (window ``(t_a, t_b)``).
    end_time : float
        End of the replay [s], ``> t_a``.
    accuracy : float
        Integrator accuracy (open loop the rigid modes are double integrators: the integration
        error grows without bound, hence the tight default).
    log_period : float
        Logger period [s].

    Returns
    -------
    (max_error, log) : (list of float, SimulationLog)
        Per output ``max |y - y_d|`` [rad] on the grid from ``t_a`` to ``end_time``.
    """
    t_a = result.window[0]
    if not end_time > t_a:
        raise ValueError(f"the replay needs end_time > t_a = {t_a}, got {end_time}")
    diagram, loggers = MakeFeedforwardDiagram(FlexibleArm(params), result, output_port="y",
                                              log_period=log_period)
    log = SimulateDiagram(diagram, loggers, start_time=t_a, end_time=end_time,
                          initial_state=np.asarray(result.x_d.value(t_a), float).ravel(),
                          accuracy=accuracy)
    return MaxTrackingError(log.times, log.data["y"], result.reference), log


@dataclass
class TwoLinkExperiment:
    """Everything :func:`Run` computed (see :func:`Report` for the report).

    Attributes
    ----------
    params : TwoLinkParams
    arm : FlexibleArmParams
        The model simulated and inverted (``params.ToArmParams(**model_options)``).
    reference : Reference
        Tip-angle reference ``y_d`` ``(2,)`` [rad].
    reference_spec : dict
        How the reference was given (the report's ``reference``).
    gains : TwoLinkGains
        The gains used (with the retuned computed-torque gains after ``retune``).
    start_time, end_time : float
        Simulated interval of the closed loops [s].
    zero_dynamics, zero_dynamics_end : ZeroDynamicsReport
        At the start and end equilibria.
    open_loop_eigenvalues : (2 n,) complex ndarray
        At the start equilibrium [1/s].
    closed_loop_eigenvalues, closed_loop_eigenvalues_end : (2 n,) complex ndarray
        With the PD law (6.69) at the start / end equilibrium [1/s].
    inverse : StableInverseResult
    other_inverse : StableInverseResult or None
        The other nonlinear method's inverse (``compare_methods``).
    log : SimulationLog
        Approach II tracking: ``"y"`` ``(2, K)``, ``"x"`` ``(2 n, K)``, ``"u"`` ``(2, K)``.
    replay_error : list of float or None
        Per output max error of the open-loop replay [rad].
    replay_end_time : float or None
        End of the replay [s].
    replay_log : SimulationLog or None
    ct_log : SimulationLog
        Computed torque with ``gains.Kp``, ``gains.Kd``.
    ct_tuned_log : SimulationLog or None
        Computed torque with ``gains.ct_Kp``, ``gains.ct_Kd``.
    ct_tuned_gains : (ndarray, ndarray) or None
        Those gains, ``(Kp, Kd)`` ``(2, 2)``.
    ct_tuning : ComputedTorqueTuning or None
        The tuning run (``retune``).
    thesis_tables : dict
        :func:`ThesisTables`.
    accuracy : float
        Integrator accuracy of the closed loops.
    log_period : float
        Logger period [s].
    runtime_s : float
        Wall time of :func:`Run` [s].
    """

    params: TwoLinkParams
    arm: FlexibleArmParams
    reference: object
    reference_spec: dict
    gains: TwoLinkGains
    start_time: float
    end_time: float
    zero_dynamics: object
    zero_dynamics_end: object
    open_loop_eigenvalues: np.ndarray
    closed_loop_eigenvalues: np.ndarray
    closed_loop_eigenvalues_end: np.ndarray
    inverse: object
    other_inverse: object
    log: SimulationLog
    replay_error: list | None
    replay_end_time: float | None
    replay_log: SimulationLog | None
    ct_log: SimulationLog
    ct_tuned_log: SimulationLog | None
    ct_tuned_gains: tuple | None
    ct_tuning: ComputedTorqueTuning | None
    thesis_tables: dict
    accuracy: float
    log_period: float
    runtime_s: float


def _OtherMethod(method):
    return "min_energy" if method == "sweep" else "sweep"


@dataclass(frozen=True)
class Options:
    """Everything a Chapter 6 run needs (defaults: ``drake-stableinv run two-link`` without flags).

    Attributes
    ----------
    params : TwoLinkParams
        The arm (Table 6.1 with ``alpha_d = 0.01``; ``--set NAME=VALUE`` edits its fields).
    reference : dict, Reference or None
        Rest-to-rest move of the tip angles ``(2,)`` [rad]: a ``--reference`` object (missing
        keys from :func:`DefaultReference`), a :class:`~drake_stableinv.trajectories.Reference`,
        or None for :func:`DefaultReference`.
    gains : TwoLinkGains
        The thesis's PD gains and the tuned computed-torque gains by default (``--gains``).
    start_time : float or None
        The plant starts at rest there [s]; None: :data:`DEFAULT_START_TIME`; the simulations end
        at ``tf + SIMULATION_TAIL_S``.
    method : str
        Inversion method of :func:`drake_stableinv.ComputeStableInverse` (``--method``).
    tolerance : float
        Decay of the inverse at its window ends (and convergence tolerance).
    time_step : float or None
        Sample step of the inverse [s] (``--time-step``; ``None``: the engine's default for
        ``tolerance``).
    compare_methods : bool
        Also compute the inverse by the other nonlinear method (``"min_energy"`` for the sweep)
        and report the difference (``--compare-methods``).
    replay : bool
        Replay ``u_d`` open loop from ``x_d(t_a)`` to ``tf + REPLAY_TAIL_S`` (``--no-replay``
        turns it off).
    baseline_tuned : bool
        Also simulate computed torque with ``gains.ct_Kp``, ``gains.ct_Kd``.
    retune : bool
        Tune the computed-torque gains for this arm and reference first
        (:func:`TuneComputedTorqueGains`, a few hundred simulations) and use them (``--retune``).
    accuracy, log_period : float
        Integrator accuracy and error grid [s] of the closed-loop simulations.
    model_options : dict or None
        Keyword arguments of :meth:`TwoLinkParams.ToArmParams` (modes, kinematics, output).
    """

    params: TwoLinkParams = dataclasses.field(default_factory=TwoLinkParams)
    reference: object = None
    gains: TwoLinkGains = dataclasses.field(default_factory=TwoLinkGains)
    start_time: float | None = None
    method: str = "auto"
    tolerance: float = 1e-8
    time_step: float | None = INVERSE_TIME_STEP
    compare_methods: bool = False
    replay: bool = True
    baseline_tuned: bool = True
    retune: bool = False
    accuracy: float = ACCURACY
    log_period: float = LOG_PERIOD
    model_options: dict | None = None


def Run(options: Options = Options(), progress=None) -> TwoLinkExperiment:  # noqa: B008
    """Zero dynamics, stable inverse, Approach II tracking, computed-torque baseline.

    Parameters
    ----------
    options : Options
    progress : callable(str), optional
        Receives a line per step.

    Returns
    -------
    TwoLinkExperiment

    Raises
    ------
    ValueError
        Bad options, or an unstable closed loop.
    StableInversionError
        From the inversion (e.g. ``NotHyperbolicError`` for ``alpha_d = 0``).
    """
    tic = _time.perf_counter()
    progress = progress or (lambda message: None)
    params, gains = options.params, options.gains
    method, tolerance, time_step = options.method, options.tolerance, options.time_step
    accuracy, log_period = options.accuracy, options.log_period
    baseline_tuned = options.baseline_tuned
    reference, spec = ResolveReference(options.reference, DefaultReference())
    start_time = DEFAULT_START_TIME if options.start_time is None else options.start_time
    start_time, end_time = SimulatedSpan(reference, start_time, SIMULATION_TAIL_S, 2,
                                         "two-link arm")
    arm = params.ToArmParams(**(options.model_options or {}))
    n = arm.num_positions
    plant = FlexibleArm(arm)
    context = MakeStartContext(plant, reference.y0)

    zd = AnalyzeZeroDynamics(plant, context, output_port_index="y")
    zd_end = AnalyzeZeroDynamics(plant, MakeStartContext(plant, reference.yf),
                                 output_port_index="y")
    progress(f"zero dynamics at y0 = {np.degrees(reference.y0).round(3).tolist()} deg: relative "
             f"degree {zd.relative_degree}, {zd.num_stable} stable / {zd.num_unstable} unstable")
    K = gains.StateGain(n)
    ol = OpenLoopEigenvalues(arm, reference.y0)
    cl = ClosedLoopEigenvalues(arm, reference.y0, K)
    cl_end = ClosedLoopEigenvalues(arm, reference.yf, K)
    CheckStable(cl, "the PD gains Kp, Kd at the start equilibrium")
    CheckStable(cl_end, "the PD gains Kp, Kd at the end equilibrium")

    inverse = ComputeStableInverse(plant, reference, context=context, output_port_index="y",
                                   method=method, tolerance=tolerance, time_step=time_step)
    progress(f"stable inverse ({inverse.method}, {inverse.iterations} iterations) on "
             f"[{inverse.window[0]:.3f}, {inverse.window[1]:.3f}] s in {inverse.runtime_s:.3f} s")
    other = None
    if options.compare_methods:
        other_method = _OtherMethod(inverse.method)
        # The minimum-energy method on the mechanical reference dynamics (6.38)-(6.41) (its
        # default, Drake AutoDiff of the whole plant, is far slower for this 12-state model).
        options = {"reference_dynamics": "mechanical"} if other_method == "min_energy" else {}
        other = ComputeStableInverse(plant, reference, context=context, output_port_index="y",
                                     method=other_method, tolerance=tolerance,
                                     time_step=time_step, **options)
        progress(f"cross-check ({other.method}) in {other.runtime_s:.3f} s")

    tracking = MakeTrackingDiagram(FlexibleArm(arm), inverse, gains, log_period=log_period)
    log = SimulateFromRest(tracking.diagram, tracking.loggers, arm, reference.y0,
                           start_time=start_time, end_time=end_time, accuracy=accuracy)
    err = MaxTrackingError(log.times, log.data["y"], reference, start_time)
    progress(f"stable inversion + PD from rest at {start_time:g} s: max tip error "
             f"{np.array(err).round(7).tolist()} rad ({log.runtime_s:.2f} s)")

    replay_err, replay_end, replay_log = None, None, None
    if options.replay:
        replay_end = float(reference.tf + REPLAY_TAIL_S)
        replay_err, replay_log = ReplayOpenLoop(arm, inverse, replay_end, log_period=log_period)
        progress(f"open-loop replay of u_d from x_d(t_a) to {replay_end:g} s: max tip error "
                 f"{max(replay_err):.3g} rad")

    t_lo = min(start_time, reference.t0)
    ff = MakeFeedforwardTrajectory(arm, reference, t_lo, end_time)
    ct_err, ct_log = SimulateComputedTorque(arm, reference, gains.Kp, gains.Kd,
                                            start_time=start_time, end_time=end_time,
                                            accuracy=accuracy, log_period=log_period,
                                            feedforward_trajectory=ff)
    progress(f"computed torque, same gains: max tip error "
             f"{np.degrees(ct_err).round(3).tolist()} deg")
    tuning, tuned_log, tuned_gains = None, None, None
    if options.retune:
        tuning = TuneComputedTorqueGains(arm, reference, start_time=start_time, end_time=end_time,
                                         accuracy=accuracy, log_period=log_period,
                                         progress=progress)
        gains = dataclasses.replace(gains, ct_Kp=tuning.Kp, ct_Kd=tuning.Kd)
        baseline_tuned = True
    if baseline_tuned:
        tuned_gains = (np.array(gains.ct_Kp), np.array(gains.ct_Kd))
        CheckStable(ClosedLoopEigenvalues(arm, reference.y0, gains.StateGain(n, computed_torque=True)),
                    "the computed-torque gains ct_Kp, ct_Kd at the start equilibrium")
        CheckStable(ClosedLoopEigenvalues(arm, reference.yf, gains.StateGain(n, computed_torque=True)),
                    "the computed-torque gains ct_Kp, ct_Kd at the end equilibrium")
        tuned_err, tuned_log = SimulateComputedTorque(
            arm, reference, gains.ct_Kp, gains.ct_Kd, start_time=start_time, end_time=end_time,
            accuracy=accuracy, log_period=log_period, feedforward_trajectory=ff)
        progress(f"computed torque, tuned gains: max tip error "
                 f"{np.degrees(tuned_err).round(3).tolist()} deg")

    return TwoLinkExperiment(
        params=params, arm=arm, reference=reference, reference_spec=spec, gains=gains,
        start_time=start_time, end_time=end_time, zero_dynamics=zd, zero_dynamics_end=zd_end,
        open_loop_eigenvalues=ol,
        closed_loop_eigenvalues=cl, closed_loop_eigenvalues_end=cl_end, inverse=inverse,
        other_inverse=other, log=log, replay_error=replay_err, replay_end_time=replay_end,
        replay_log=replay_log, ct_log=ct_log, ct_tuned_log=tuned_log, ct_tuned_gains=tuned_gains,
        ct_tuning=tuning, thesis_tables=ThesisTables(arm, gains), accuracy=accuracy,
        log_period=log_period, runtime_s=_time.perf_counter() - tic,
    )


def _MethodDifference(a, b):
    """Largest differences of two inverses on a common uniform grid, relative to the peaks."""
    t_lo, t_hi = max(a.window[0], b.window[0]), min(a.window[1], b.window[1])
    t = np.linspace(t_lo, t_hi, 20001)
    ua, ub = a.u_d.vector_values(t), b.u_d.vector_values(t)
    xa, xb = a.x_d.vector_values(t), b.x_d.vector_values(t)
    return {
        "method": b.method,
        "iterations": int(b.iterations),
        "runtime_s": float(b.runtime_s),
        "max_u_d_difference": float(np.max(np.abs(ua - ub))),
        "relative_u_d_difference": float(np.max(np.abs(ua - ub)) / np.max(np.abs(ua))),
        "max_x_d_difference": float(np.max(np.abs(xa - xb))),
        "u_d_peak": [float(v) for v in np.max(np.abs(ub), axis=1)],
    }


def _FinalError(log, reference):
    """Per output ``|y - y_d|`` at the end of a simulation [rad]."""
    return [float(v) for v in np.abs(log.data["y"][:, -1] - reference.value(log.times[-1]))]


def _Ratios(num, den):
    return [float(a / b) if b > 0 else float("inf") for a, b in zip(num, den, strict=True)]


def Report(exp: TwoLinkExperiment) -> dict:
    """The report object of DESIGN.md section 3 (``versions`` is added by the caller).

    Parameters
    ----------
    exp : TwoLinkExperiment
        From :func:`Run`.

    Returns
    -------
    dict
        JSON-ready.

    Notes
    -----

    Beyond the contract's keys: ``model`` (modes, kinematics, output), ``gains``,
    ``relative_degree``, ``zero_dynamics`` (split, hyperbolicity, the end equilibrium's
    eigenvalues), ``closed_loop_eigenvalues_end``, ``inverse.postactuation_s``,
    ``inverse.history``, ``inverse.iterations_to_thesis_tolerance`` (iterations until the
    relative change is below the thesis's 5e-4), ``inverse.replay_max_error``,
    ``inverse.method_comparison``, ``tracking.end_time`` / ``integrator`` / ``accuracy`` /
    ``grid_step`` / ``final_error`` (``|y - y_d|`` at the end), ``baseline.gains`` /
    ``final_error`` / ``tuned`` / ``improvement`` (computed-torque error over stable-inversion
    error, per output) and ``thesis_tables``.
    """
    ref = exp.reference
    inv_res = exp.inverse
    inv = InverseReport(inv_res)
    inv["time_step"] = inv_res.info.get("time_step")
    inv["num_samples"] = int(inv_res.times.size)
    inv["history"] = [float(h) for h in inv_res.history]
    below = [k + 1 for k, h in enumerate(inv_res.history) if h < 5e-4]
    inv["iterations_to_thesis_tolerance"] = below[0] if below else None
    if exp.replay_error is not None:
        inv["replay_max_error"] = exp.replay_error
        inv["replay_span"] = [float(inv_res.window[0]), exp.replay_end_time]
    if exp.other_inverse is not None:
        inv["method_comparison"] = _MethodDifference(inv_res, exp.other_inverse)
    si_err = MaxTrackingError(exp.log.times, exp.log.data["y"], ref, exp.start_time)
    tracking = {
        "start_time": exp.start_time,
        "end_time": exp.end_time,
        "initial_state": "rest",
        "max_error": si_err,
        "runtime_s": float(exp.log.runtime_s),
        "integrator": "runge_kutta3",
        "accuracy": exp.accuracy,
        "grid_step": exp.log_period,
        "final_error": _FinalError(exp.log, ref),
        "u_peak": [float(v) for v in np.max(np.abs(exp.log.data["u"]), axis=1)],
    }
    ct_err = MaxTrackingError(exp.ct_log.times, exp.ct_log.data["y"], ref, exp.start_time)
    baseline = {
        "name": _BASELINE_NAME,
        "max_error": ct_err,
        "max_error_deg": [float(np.degrees(e)) for e in ct_err],
        "final_error": _FinalError(exp.ct_log, ref),
        "gains": {"Kp": [list(r) for r in exp.gains.Kp], "Kd": [list(r) for r in exp.gains.Kd]},
        "runtime_s": float(exp.ct_log.runtime_s),
        "improvement": {"same_gains": _Ratios(ct_err, si_err)},
    }
    if exp.ct_tuned_log is not None:
        t_err = MaxTrackingError(exp.ct_tuned_log.times, exp.ct_tuned_log.data["y"], ref,
                                 exp.start_time)
        Kp, Kd = exp.ct_tuned_gains
        tuned = {
            "max_error": t_err,
            "max_error_deg": [float(np.degrees(e)) for e in t_err],
            "final_error": _FinalError(exp.ct_tuned_log, ref),
            "gains": {"Kp": Kp.tolist(), "Kd": Kd.tolist()},
            "how": ("diagonal Kp, Kd minimizing the worst tip error max_i max_t |y_i - y_d,i| "
                    "of the closed loop from rest, Nelder-Mead on log10 of the four gains in "
                    "[1e-3, 1e1] (200 simulations), started from the thesis's gains (a second "
                    "start with Kd ten times lower ended worse); linearly unstable gains "
                    "rejected. The peak-error optimum has low joint-2 gains: after the move tip 2 "
                    "rings down slowly (see final_error)"),
            "source": ("tuned for this run" if exp.ct_tuning is not None else
                       "stored (tuned for the default arm and reference from rest at t = 0)"),
        }
        if exp.ct_tuning is not None:
            tuned["evaluations"] = exp.ct_tuning.evaluations
        baseline["tuned"] = tuned
        baseline["improvement"]["tuned_gains"] = _Ratios(t_err, si_err)
    zd, zd_end = exp.zero_dynamics, exp.zero_dynamics_end
    report = {
        "robot": ROBOT,
        "parameters": dataclasses.asdict(exp.params),
        "model": {"num_modes": list(exp.arm.num_modes), "mode_kind": exp.arm.mode_kind,
                  "mode_scale": exp.arm.mode_scale, "kinematics": exp.arm.kinematics,
                  "output": exp.arm.output},
        "reference": exp.reference_spec,
        "gains": exp.gains.to_dict(),
        "relative_degree": list(zd.relative_degree),
        "zero_dynamics_eigenvalues": zd.to_list(),
        "zero_dynamics": {
            "num_stable": zd.num_stable,
            "num_unstable": zd.num_unstable,
            "is_hyperbolic": bool(zd.is_hyperbolic),
            "end_eigenvalues": zd_end.to_list(),
            "end_num_stable": zd_end.num_stable,
            "end_num_unstable": zd_end.num_unstable,
        },
        "open_loop_eigenvalues": Pairs(exp.open_loop_eigenvalues),
        "closed_loop_eigenvalues": Pairs(exp.closed_loop_eigenvalues),
        "closed_loop_eigenvalues_end": Pairs(exp.closed_loop_eigenvalues_end),
        "inverse": inv,
        "tracking": tracking,
        "baseline": baseline,
        "thesis_tables": exp.thesis_tables,
        "runtime_s": float(exp.runtime_s),
    }
    return report


def Plot(exp: TwoLinkExperiment):
    """Figures 6.4, 6.6 and 6.7 and the tip errors.

    Row 1: Fig. 6.4, ``u_d`` [N m] of both joints (with the same-gains computed-torque input);
    row 2: Fig. 6.6, tips [deg] by stable inversion + PD against ``y_d``; row 3: Fig. 6.7, tips by
    computed torque (same and, if simulated, tuned gains); row 4: ``|y - y_d|`` [rad], log scale.

    Parameters
    ----------
    exp : TwoLinkExperiment
        From :func:`Run`.

    Returns
    -------
    matplotlib.figure.Figure
        Not attached to pyplot (save it with :func:`drake_stableinv.report.WriteFigure`).
    """
    from matplotlib.figure import Figure

    ref, inv = exp.reference, exp.inverse
    fig = Figure(figsize=(11, 12))
    ax = fig.subplots(4, 2, sharex="col")
    t_u = np.linspace(inv.window[0], min(inv.window[1], exp.end_time), 3000)
    u = inv.u_d.vector_values(t_u)
    t = exp.log.times
    t_ref = np.linspace(exp.start_time, exp.end_time, 2000)
    y_d = np.degrees(ref.value(t_ref))
    for i in range(2):
        a = ax[0, i]
        a.plot(t_u, u[i], "C0", label="u_d (stable inverse)")
        a.plot(exp.ct_log.times, exp.ct_log.data["u"][i], "C1:",
               label="computed torque (same gains)")
        for tb in (ref.t0, ref.tf):
            a.axvline(tb, color="k", lw=0.5)
        a.set_ylabel(f"u{i + 1} [N m]")
        a.set_title(f"Fig. 6.4: nominal input, joint {i + 1}")
        a.legend(loc="upper left", fontsize=8)

        a = ax[1, i]
        a.plot(t_ref, y_d[i], "k--", lw=1, label="y_d")
        a.plot(t, np.degrees(exp.log.data["y"][i]), "C0", label="y, stable inversion + PD (6.69)")
        a.set_ylabel(f"y{i + 1} [deg]")
        a.set_title(f"Fig. 6.6: tip {i + 1}, stable inversion")
        a.legend(loc="best", fontsize=8)

        a = ax[2, i]
        a.plot(t_ref, y_d[i], "k--", lw=1, label="y_d")
        a.plot(exp.ct_log.times, np.degrees(exp.ct_log.data["y"][i]), "C1:",
               label="y, computed torque (same gains)")
        if exp.ct_tuned_log is not None:
            a.plot(exp.ct_tuned_log.times, np.degrees(exp.ct_tuned_log.data["y"][i]), "C2-.",
                   label="y, computed torque (tuned gains)")
        a.set_ylabel(f"y{i + 1} [deg]")
        a.set_title(f"Fig. 6.7: tip {i + 1}, computed torque (6.71)")
        a.legend(loc="best", fontsize=8)

        a = ax[3, i]
        a.semilogy(t, np.abs(exp.log.data["y"][i] - ref.value(t)[i]) + 1e-12, "C0",
                   label="stable inversion")
        a.semilogy(exp.ct_log.times,
                   np.abs(exp.ct_log.data["y"][i] - ref.value(exp.ct_log.times)[i]) + 1e-12,
                   "C1:", label="computed torque (same gains)")
        if exp.ct_tuned_log is not None:
            tc = exp.ct_tuned_log.times
            a.semilogy(tc, np.abs(exp.ct_tuned_log.data["y"][i] - ref.value(tc)[i]) + 1e-12,
                       "C2-.", label="computed torque (tuned)")
        a.set_ylim(1e-7, 1.0)
        a.set_ylabel(f"|y{i + 1} - y_d{i + 1}| [rad]")
        a.set_xlabel("t [s]")
        a.legend(loc="lower right", fontsize=8)
    fig.suptitle("Two-link flexible arm (thesis Ch. 6): tip tracking")
    fig.tight_layout()
    return fig


def Animate(exp: TwoLinkExperiment, meshcat) -> None:
    """Record the tracking run on ``meshcat``: links deformed along the assumed-modes shape,
    hubs, tips, the actual and the desired tip paths (from ``x_d``), under ``/two_link``.

    Parameters
    ----------
    exp : TwoLinkExperiment
        From :func:`Run`.
    meshcat : pydrake.geometry.Meshcat
    """
    t = exp.log.times
    x_d = exp.inverse.x_d.vector_values(np.clip(t, *exp.inverse.window))
    AnimateArm(meshcat, t, exp.log.data["x"], exp.arm, desired_tip_path=TipPath(exp.arm, x_d),
               prefix="two_link")
