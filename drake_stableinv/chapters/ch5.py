"""Thesis Chapter 5 end to end: output tracking of the flexible-joint robot on a wobbly platform.

The experiment behind ``drake-stableinv run flexible-joint``: :class:`Options` -> :func:`Run` ->
:func:`Report` (the JSON report), :func:`Plot` (Figs. 5.2-5.3).

1. Zero dynamics at the start equilibrium (Table 5.2, relative degree 2 (5.19)).
2. Stable inverse ``(x_d, u_d)`` of the reference (5.34) (or another rest-to-rest move) on the
   full nonlinear model, (5.30)-(5.33), through :func:`drake_stableinv.ComputeStableInverse`.
3. Approach II tracking (Sec. 4.1, (4.4)) with the PD law (5.40)-(5.41) on the measured rotor
   angle relative to the platform and its rate only,

       u = u_d - a_p [(th_r - th_p) - (th_r - th_p)_d] - a_d [(th_r' - th_p') - (th_r' - th_p')_d],

   built in a ``DiagramBuilder`` (:func:`MakeTrackingDiagram`): a ``TrajectorySource`` of
   ``u_d``, a ``TrajectorySource`` of ``z_d = [th_r - th_p, th_r' - th_p']_d``, a ``MatrixGain``
   that measures ``z`` from the plant's state, the PD gain, the plant and loggers.  Simulated by a
   Drake ``Simulator`` from rest at ``start_time`` (the feedforward truncated before it, Sec.
   4.2.2), errors on a uniform 1 ms grid.
4. The classical causal inversion (the reference dynamics (5.27) integrated forward from rest),
   which diverges at the rate of the unstable zeros: :func:`CausalInverse`, :func:`GrowthRate`.
5. The Fig. 5.3 comparator: input/output linearization of the reduced (``theta_p = 0``)
   minimum-phase model with full-state feedback, simulated on the full plant
   (:mod:`drake_stableinv.baselines.io_linearization`).

The PD loop is stiff (a closed-loop eigenvalue near ``-a_d (1/I_r + 1/I_p)``): it is integrated
with Drake's implicit ``radau3`` (error controlled, accuracy ``1e-6``); the comparator is not stiff
and uses ``runge_kutta3``.
"""

import dataclasses
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import DiagramBuilder, InputPortSelection, OutputPortSelection
from pydrake.systems.primitives import (
    Adder,
    FirstOrderTaylorApproximation,
    LogVectorOutput,
    MatrixGain,
    Multiplexer,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial
from scipy.integrate import solve_ivp

from drake_stableinv.baselines.io_linearization import (
    IoLinearizationGains,
    MakeIoLinearizationDiagram,
)
from drake_stableinv.chapters._common import (
    CheckStable,
    FineSamples,
    InverseReport,
    Pairs,
    ResolveReference,
    SimulatedSpan,
)
from drake_stableinv.control.approaches import PdGains, TrackingDiagram
from drake_stableinv.exceptions import SimulationError
from drake_stableinv.inversion import AnalyzeZeroDynamics, ComputeStableInverse
from drake_stableinv.robots.flexible_joint import (
    FlexibleJointParams,
    FlexibleJointPlant,
    ThesisReference,
    ThesisReferenceDynamics,
)
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram

__all__ = [
    "Options",
    "Run",
    "Plot",
    "Report",
    "FlexibleJointExperiment",
    "FlexibleJointGains",
    "RestState",
    "MakeStartContext",
    "MakeDesiredRelativeRotorTrajectory",
    "MakeTrackingDiagram",
    "ClosedLoopEigenvalues",
    "CausalInverseResult",
    "CausalInverse",
    "GrowthRate",
    "DEFAULT_START_TIME",
    "SIMULATION_TAIL_S",
]

ROBOT = "flexible-joint"
#: Simulation start [s] (thesis Sec. 5.4.2: "Forward simulation starts from t = 0.5 second").
DEFAULT_START_TIME = 0.5
#: The simulation ends this long after the move, ``tf + 1 s`` (3 s for the thesis reference).
SIMULATION_TAIL_S = 1.0
_COMPARATOR_NAME = (
    "input/output linearization of the reduced model theta_p = 0 (Freeman and Kokotovic), "
    "full-state feedback (thesis Sec. 5.4.2, Fig. 5.3)"
)

# The measured coordinates z = [theta_r - theta_p, theta_r' - theta_p'] of x = [q, v] (10).
_MEASUREMENT = np.zeros((2, 10))
_MEASUREMENT[0, 3], _MEASUREMENT[0, 4] = 1.0, -1.0
_MEASUREMENT[1, 8], _MEASUREMENT[1, 9] = 1.0, -1.0


@dataclass(frozen=True)
class FlexibleJointGains:
    """Gains of the tracking designs.

    Parameters
    ----------
    a_p : float
        Proportional gain of (5.40)-(5.41) [N m/rad]. Thesis: 30300.
    a_d : float
        Derivative gain of (5.40)-(5.41) [N m s/rad]. Thesis: 1616.
    io_poles : tuple of float
        The three error poles [1/s] of the comparator (:class:`IoLinearizationGains`); the thesis
        does not give them.  Default ``(-10, -10, -10)``: the comparator's error is the neglected
        platform rotation and barely depends on them.

    Raises
    ------
    ValueError
        Non-finite gains or bad poles.
    """

    a_p: float = 30300.0
    a_d: float = 1616.0
    io_poles: tuple = (-10.0, -10.0, -10.0)

    def __post_init__(self):
        for name in ("a_p", "a_d"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"gain {name} must be a number, got {value!r}")
            if not np.isfinite(value):
                raise ValueError(f"gain {name} must be finite, got {value!r}")
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "io_poles", IoLinearizationGains(self.io_poles).poles)

    def PdGains(self) -> PdGains:
        """The PD law (5.40) as :class:`drake_stableinv.control.approaches.PdGains`:
        ``gamma(x) = -a_p (th_r - th_p) - a_d (th_r' - th_p')``."""
        return PdGains(S=np.array([[0.0, 0.0, 0.0, 1.0, -1.0]]), Kp=np.array([[self.a_p]]),
                       Kd=np.array([[self.a_d]]))

    def IoLinearizationGains(self) -> IoLinearizationGains:
        """The comparator's gains."""
        return IoLinearizationGains(self.io_poles)

    def to_dict(self):
        """The gains as a JSON-ready dict."""
        return {"a_p": self.a_p, "a_d": self.a_d, "io_poles": list(self.io_poles)}


def RestState(y0: float) -> np.ndarray:
    """The equilibrium at rest with output ``y0``: ``q = [0, 0, y0, y0, 0]``, ``v = 0``
    (springs relaxed, zero torque).

    Parameters
    ----------
    y0 : float
        Output ``theta_l - theta_p`` [rad].

    Returns
    -------
    (10,) ndarray
        The state ``x = [q, v]``.
    """
    x = np.zeros(10)
    x[2] = x[3] = float(y0)
    return x


def MakeStartContext(plant, y0: float):
    """A context of ``plant`` at rest (:func:`RestState`) with the input fixed to zero.

    Parameters
    ----------
    plant : FlexibleJointPlant
    y0 : float
        Output of the rest state [rad].

    Returns
    -------
    pydrake.systems.framework.Context
    """
    context = plant.CreateDefaultContext()
    context.SetContinuousState(RestState(y0))
    plant.GetInputPort("u").FixValue(context, np.zeros(1))
    return context


def MakeDesiredRelativeRotorTrajectory(result) -> PiecewisePolynomial:
    """``z_d = [th_r - th_p, th_r' - th_p']_d`` from the inverse's ``x_d``, exactly (the same
    polynomial pieces, combined).

    Parameters
    ----------
    result : StableInverseResult
        Of the flexible-joint plant (state ``[q, v]``, ``q = [x_p, y_p, th_l, th_r, th_p]``).

    Returns
    -------
    PiecewisePolynomial
        ``(2,)`` [rad, rad/s] on the inverse's window.
    """
    x_d = result.x_d
    mats = []
    for i in range(x_d.get_number_of_segments()):
        P = x_d.getPolynomialMatrix(i)
        mats.append(np.array([[P[3, 0] - P[4, 0]], [P[8, 0] - P[9, 0]]]))
    return PiecewisePolynomial(mats, list(x_d.get_segment_times()))


def MakeTrackingDiagram(plant, result, gains: FlexibleJointGains, *,
                        log_period: float = 1e-3) -> TrackingDiagram:
    """Approach II with the PD law (5.41) on ``th_r - th_p`` and its rate only.

    Subsystems (by name): ``plant``; ``u_d`` (``TrajectorySource`` of the feedforward); ``z_d``
    (``TrajectorySource`` of the desired rotor angle and rate relative to the platform);
    ``measurement`` (``MatrixGain``: ``z = [th_r - th_p, th_r' - th_p']`` from the state);
    ``mux`` (``[z; z_d]``); ``pd`` (``MatrixGain [-a_p, -a_d, a_p, a_d]``); ``u`` (``Adder``:
    ``u_d + pd``).  Exported output ``y``; loggers ``"y"``, ``"x"``, ``"u"``.

    Parameters
    ----------
    plant : FlexibleJointPlant
    result : StableInverseResult
    gains : FlexibleJointGains
    log_period : float
        Logger period [s] (the uniform grid of the metrics).

    Returns
    -------
    TrackingDiagram
        With ``K`` the equivalent state feedback ``[a_p S, a_d S]``.
    """
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant)
    u_d = builder.AddNamedSystem("u_d", result.MakeFeedforwardSource())
    z_d = builder.AddNamedSystem("z_d", TrajectorySource(MakeDesiredRelativeRotorTrajectory(result)))
    meas = builder.AddNamedSystem("measurement", MatrixGain(_MEASUREMENT))
    mux = builder.AddNamedSystem("mux", Multiplexer([2, 2]))
    pd = builder.AddNamedSystem(
        "pd", MatrixGain(np.array([[-gains.a_p, -gains.a_d, gains.a_p, gains.a_d]]))
    )
    add = builder.AddNamedSystem("u", Adder(2, 1))
    builder.Connect(plant.GetOutputPort("state"), meas.get_input_port())
    builder.Connect(meas.get_output_port(), mux.get_input_port(0))
    builder.Connect(z_d.get_output_port(), mux.get_input_port(1))
    builder.Connect(mux.get_output_port(), pd.get_input_port())
    builder.Connect(u_d.get_output_port(), add.get_input_port(0))
    builder.Connect(pd.get_output_port(), add.get_input_port(1))
    builder.Connect(add.get_output_port(), plant.GetInputPort("u"))
    builder.ExportOutput(plant.GetOutputPort("y"), "y")
    loggers = {
        "y": LogVectorOutput(plant.GetOutputPort("y"), builder, log_period),
        "x": LogVectorOutput(plant.GetOutputPort("state"), builder, log_period),
        "u": LogVectorOutput(add.get_output_port(), builder, log_period),
    }
    diagram = builder.Build()
    diagram.set_name("flexible_joint_tracking")
    return TrackingDiagram(diagram, loggers, gains.PdGains().StateGain())


def ClosedLoopEigenvalues(diagram, state, time: float, plant_name: str = "plant") -> np.ndarray:
    """Eigenvalues of the linearization (AutoDiff) of a closed-loop diagram without inputs.

    Parameters
    ----------
    diagram : Diagram
        Whose only continuous state is the subsystem ``plant_name``'s.
    state : (n,) ndarray
        Plant state of the expansion point.
    time : float
        Time of the expansion point [s] (choose one where the sources are at rest).
    plant_name : str
        Name of the plant subsystem.

    Returns
    -------
    (n,) complex ndarray, sorted by real part.
    """
    context = diagram.CreateDefaultContext()
    context.SetTime(time)
    plant = diagram.GetSubsystemByName(plant_name)
    plant.GetMyMutableContextFromRoot(context).SetContinuousState(np.asarray(state, float))
    lin = FirstOrderTaylorApproximation(diagram, context, InputPortSelection.kNoInput,
                                        OutputPortSelection.kNoOutput)
    ev = np.linalg.eigvals(np.atleast_2d(lin.A())).astype(complex)
    return ev[np.lexsort((ev.imag, ev.real))]


@dataclass
class CausalInverseResult:
    """The classical (causal) inverse: reference dynamics integrated forward from rest.

    Attributes
    ----------
    times : (N,) ndarray [s]
    eta, etadot : (4, N) ndarray
        ``[x_p, y_p, th_l - th_r, th_p]`` (5.20) and rates.
    u : (N,) ndarray [N m]
        The input (5.25) that keeps ``y = y_d``.
    diverged_at : float or None
        Time [s] at which ``|th_p|`` reached ``max_platform_angle`` (integration stopped).
    """

    times: np.ndarray
    eta: np.ndarray
    etadot: np.ndarray
    u: np.ndarray
    diverged_at: float | None


def CausalInverse(params: FlexibleJointParams, reference, *, t_start: float, t_end: float,
                  max_platform_angle: float = 1.0, num_samples: int = 4001) -> CausalInverseResult:
    """Integrate the reference dynamics (5.27) forward from rest at ``t_start``.

    This is classical inversion: exact output tracking with a causal input, whose internal
    dynamics (the non-minimum-phase zero dynamics) is unstable and grows like
    ``exp(Re(lambda_u) t)``.  Integration (DOP853, rtol 1e-10) stops when ``|th_p|`` reaches
    ``max_platform_angle`` [rad].

    Parameters
    ----------
    params : FlexibleJointParams
    reference : Reference
        Scalar output reference [rad].
    t_start, t_end : float
        Integration span [s], ``t_start < t_end``.
    max_platform_angle : float
        Stop when ``|th_p|`` reaches it [rad].
    num_samples : int
        Points of the returned uniform grid on ``[t_start, t_stop]``.

    Returns
    -------
    CausalInverseResult
    """
    if not t_end > t_start:
        raise ValueError(f"need t_start < t_end, got {t_start}, {t_end}")

    def rhs(t, Y):
        d = reference.Derivatives(t, 2)[:, 0, 0]
        a, _ = ThesisReferenceDynamics(params, d[0], d[1], d[2], Y[:4], Y[4:])
        return np.concatenate([Y[4:], np.asarray(a, dtype=float)])

    def blowup(t, Y):
        return abs(Y[3]) - max_platform_angle

    blowup.terminal = True
    breaks = [b for b in np.unique(reference.breaks()) if t_start < b < t_end]
    pts = [t_start, *breaks, t_end]
    Y = np.zeros(8)
    sols = []
    diverged = None
    for lo, hi in zip(pts[:-1], pts[1:], strict=True):
        sol = solve_ivp(rhs, (lo, hi), Y, method="DOP853", rtol=1e-10, atol=1e-12,
                        events=blowup, dense_output=True, max_step=0.01)
        sols.append(sol)
        Y = sol.y[:, -1]
        if sol.status == 1:
            diverged = float(sol.t[-1])
            break
    t_last = sols[-1].t[-1]
    times = np.linspace(t_start, t_last, num_samples)
    states = np.empty((8, times.size))
    for sol in sols:
        mask = (times >= sol.t[0]) & (times <= sol.t[-1])
        states[:, mask] = sol.sol(times[mask])
    D = reference.Derivatives(times, 2)[:, 0, :]
    u = np.array([
        float(ThesisReferenceDynamics(params, D[0, i], D[1, i], D[2, i], states[:4, i], states[4:, i])[1])
        for i in range(times.size)
    ])
    return CausalInverseResult(times, states[:4], states[4:], u, diverged)


def GrowthRate(times, signal, t_from: float, t_to: float) -> float:
    """Exponential growth rate [1/s] of an oscillating signal.

    The least-squares slope of ``log |s|`` at the local maxima of ``|s|`` in ``[t_from, t_to]``
    (exact, ``sigma``, for ``e^(sigma t) sin(omega t + phi)``).

    Parameters
    ----------
    times : (N,) array_like
        Sample times [s].
    signal : (N,) array_like
        Samples ``s``.
    t_from, t_to : float
        Span of the peaks used [s].

    Returns
    -------
    float
        [1/s].

    Raises
    ------
    ValueError
        Fewer than 3 peaks in the span.
    """
    times = np.asarray(times)
    s = np.abs(np.asarray(signal))
    i = np.arange(1, s.size - 1)
    peaks = i[(s[i] > s[i - 1]) & (s[i] >= s[i + 1]) & (times[i] >= t_from) & (times[i] <= t_to)]
    if peaks.size < 3:
        raise ValueError(f"fewer than 3 peaks of the signal in [{t_from}, {t_to}]")
    slope, _ = np.polyfit(times[peaks], np.log(s[peaks]), 1)
    return float(slope)


@dataclass
class FlexibleJointExperiment:
    """Everything :func:`Run` computed (the report is :func:`Report`).

    Attributes
    ----------
    params : FlexibleJointParams
    reference : Reference
    reference_spec : dict
        The reference as the report object (``profile`` ``"thesis"`` for the chapter's own).
    gains : FlexibleJointGains
    start_time, end_time : float
        Simulation span [s].
    zero_dynamics : ZeroDynamicsReport
    inverse : StableInverseResult
    tracking : TrackingDiagram
    log : SimulationLog
        Closed loop from rest at ``start_time``.
    log_from_desired : SimulationLog or None
        Closed loop started on ``x_d(start_time)``.
    open_loop_eigenvalues, closed_loop_eigenvalues : complex ndarray
    comparator_log : SimulationLog or None
    comparator_eigenvalues : complex ndarray or None
    comparator_note : str or None
        Why the comparator was not run or failed (its simulation's error), if so.
    causal : CausalInverseResult or None
    integrator : str
    accuracy : float
    """

    params: object
    reference: object
    reference_spec: dict
    gains: FlexibleJointGains
    start_time: float
    end_time: float
    zero_dynamics: object
    inverse: object
    tracking: object
    log: object
    log_from_desired: object
    open_loop_eigenvalues: np.ndarray
    closed_loop_eigenvalues: np.ndarray
    comparator_log: object
    comparator_eigenvalues: object
    comparator_note: object
    causal: object
    integrator: str
    accuracy: float


@dataclass(frozen=True)
class Options:
    """Everything a Chapter 5 run needs (defaults: the thesis's case, ``drake-stableinv run
    flexible-joint`` without flags).

    Attributes
    ----------
    params : FlexibleJointParams
        The robot (Table 5.1; ``--set NAME=VALUE`` edits its fields).
    reference : dict, Reference or None
        The move of ``y = th_l - th_p`` [rad]: a ``--reference`` object (``{"profile": "thesis" |
        "cycloidal" | "quintic", "t0", "tf", "y0", "yf"}``, missing keys from the thesis's
        (5.34)), a :class:`~drake_stableinv.trajectories.Reference`, or None for (5.34).
    gains : FlexibleJointGains
        PD (5.40)-(5.41) and the comparator's poles (``--gains``).
    start_time : float or None
        The plant starts at rest there [s]; None: :data:`DEFAULT_START_TIME` (``--start-time``).
    method : str
        Inversion method of :func:`drake_stableinv.ComputeStableInverse`.
    tolerance : float
        Decay of the inverse at its window ends.
    time_step : float or None
        Sample step [s] of a uniform grid for the inverse (``--time-step``); None: the
        error-controlled grid.
    from_desired_state : bool
        Also simulate from ``x_d(start_time)`` (the error then measures the inverse's accuracy).
    comparator : bool
        Simulate the Fig. 5.3 comparator.
    causal : bool
        Integrate the causal inverse (until it diverges).
    accuracy : float
        Integrator accuracy of the closed-loop simulations.
    """

    params: FlexibleJointParams = dataclasses.field(default_factory=FlexibleJointParams)
    reference: object = None
    gains: FlexibleJointGains = dataclasses.field(default_factory=FlexibleJointGains)
    start_time: float | None = None
    method: str = "auto"
    tolerance: float = 1e-8
    time_step: float | None = None
    from_desired_state: bool = True
    comparator: bool = True
    causal: bool = True
    accuracy: float = 1e-6


def _GainsText(gains):
    return f"a_p = {gains.a_p:g}, a_d = {gains.a_d:g}"


def Run(options: Options = Options(), progress=None) -> FlexibleJointExperiment:  # noqa: B008
    """Zero dynamics, stable inverse, closed-loop tracking, comparator, causal inverse.

    Parameters
    ----------
    options : Options
    progress : callable(str), optional
        Receives a line per step.

    Returns
    -------
    FlexibleJointExperiment

    Raises
    ------
    ValueError
        Bad options, or an unstable closed loop (the message lists the unstable eigenvalues).
    StableInversionError
        From the inversion (not hyperbolic, no relative degree, ...).
    """
    progress = progress or (lambda message: None)
    params, gains, accuracy = options.params, options.gains, options.accuracy
    reference, spec = ResolveReference(options.reference, ThesisReference())
    start_time = DEFAULT_START_TIME if options.start_time is None else options.start_time
    start_time, end_time = SimulatedSpan(reference, start_time, SIMULATION_TAIL_S, 1,
                                         "flexible-joint robot")
    y0 = float(reference.y0[0])
    plant = FlexibleJointPlant(params)
    context = MakeStartContext(plant, y0)

    zd = AnalyzeZeroDynamics(plant, context, output_port_index="y")
    progress(f"zero dynamics: relative degree {zd.relative_degree}, {zd.num_unstable} unstable "
             "eigenvalues")
    # Fail fast on an unstable closed loop (A - B K of the plant's linearization; the diagram's own
    # linearization is computed below).
    lin = zd.linearization
    CheckStable(np.linalg.eigvals(lin.A - lin.B @ gains.PdGains().StateGain()), _GainsText(gains))
    inverse = ComputeStableInverse(plant, reference, context=context, output_port_index="y",
                                   method=options.method, tolerance=options.tolerance,
                                   time_step=options.time_step)
    progress(f"stable inverse ({inverse.method}) on [{inverse.window[0]:.3f}, "
             f"{inverse.window[1]:.3f}] s in {inverse.runtime_s:.3f} s")

    tracking = MakeTrackingDiagram(plant, inverse, gains)
    t_rest = min(inverse.window[0], start_time) - 1.0
    x_rest = RestState(y0)
    cl_ev = ClosedLoopEigenvalues(tracking.diagram, x_rest, t_rest)
    CheckStable(cl_ev, _GainsText(gains))
    ol_ev = np.linalg.eigvals(zd.linearization.A).astype(complex)
    ol_ev = ol_ev[np.lexsort((ol_ev.imag, ol_ev.real))]

    log = SimulateDiagram(tracking.diagram, tracking.loggers, start_time=start_time,
                          end_time=end_time, initial_state=x_rest, integrator="radau3",
                          accuracy=accuracy)
    err = MaxTrackingError(log.times, log.data["y"], reference, start_time)
    progress(f"tracking from rest at {start_time:g} s: max |y - y_d| = {err[0]:.4g} rad "
             f"({log.runtime_s:.2f} s)")
    log_d = None
    if options.from_desired_state:
        x0 = np.asarray(inverse.x_d.value(start_time), dtype=float).ravel()
        if start_time < inverse.window[0]:
            x0 = x_rest
        log_d = SimulateDiagram(tracking.diagram, tracking.loggers, start_time=start_time,
                                end_time=end_time, initial_state=x0, integrator="radau3",
                                accuracy=accuracy)
        err_d = MaxTrackingError(log_d.times, log_d.data["y"], reference, start_time)
        progress(f"tracking from x_d({start_time:g}): max |y - y_d| = {err_d[0]:.3g} rad")

    comp_log, comp_ev, comp_note = None, None, None
    if options.comparator:
        try:
            comp = MakeIoLinearizationDiagram(
                FlexibleJointPlant(params), reference, t_start=min(start_time, reference.t0) - 0.1,
                t_end=end_time + 0.1, gains=gains.IoLinearizationGains(),
            )
        except ValueError as err_c:
            comp_note = f"not run: {err_c}"
        else:
            comp_ev = ClosedLoopEigenvalues(comp.diagram, x_rest, t_rest)
            try:
                comp_log = SimulateDiagram(comp.diagram, comp.loggers, start_time=start_time,
                                           end_time=end_time, initial_state=x_rest,
                                           integrator="runge_kutta3", accuracy=accuracy)
            except SimulationError as err_s:  # the baseline fails, the inverse stands
                comp_ev, comp_note = None, f"failed: {err_s}"
                progress(f"comparator (I/O linearization) {comp_note}")
            else:
                c_err = MaxTrackingError(comp_log.times, comp_log.data["y"], reference,
                                         start_time)
                progress(f"comparator (I/O linearization): max |y - y_d| = {c_err[0]:.4g} rad")

    causal_res = None
    if options.causal:
        causal_res = CausalInverse(params, reference, t_start=min(start_time, reference.t0),
                                   t_end=end_time)
        if causal_res.diverged_at is not None:
            progress(f"causal inverse diverged (|theta_p| = 1 rad) at t = "
                     f"{causal_res.diverged_at:.3f} s")

    return FlexibleJointExperiment(
        params=params, reference=reference, reference_spec=spec, gains=gains,
        start_time=start_time, end_time=end_time, zero_dynamics=zd, inverse=inverse,
        tracking=tracking, log=log, log_from_desired=log_d, open_loop_eigenvalues=ol_ev,
        closed_loop_eigenvalues=cl_ev, comparator_log=comp_log, comparator_eigenvalues=comp_ev,
        comparator_note=comp_note, causal=causal_res, integrator="radau3", accuracy=accuracy,
    )


def Report(exp: FlexibleJointExperiment) -> dict:
    """The report object of DESIGN.md section 3 (``versions`` is added by the caller).

    Beyond the contract's keys: ``gains``, ``relative_degree``, ``inverse.postactuation_s``
    (pre- and post-actuation refined to 1e-4 s), ``tracking.end_time``,
    ``tracking.max_error_from_desired_state``, ``tracking.integrator``, ``baseline.u_peak``,
    ``baseline.closed_loop_eigenvalues`` and, with the causal inverse, ``causal_inverse``.

    Parameters
    ----------
    exp : FlexibleJointExperiment
        From :func:`Run`.

    Returns
    -------
    dict
        JSON-ready.
    """
    ref = exp.reference
    inv = InverseReport(exp.inverse)
    tracking = {
        "start_time": exp.start_time,
        "end_time": exp.end_time,
        "initial_state": "rest",
        "max_error": MaxTrackingError(exp.log.times, exp.log.data["y"], ref, exp.start_time),
        "runtime_s": float(exp.log.runtime_s),
        "integrator": exp.integrator,
        "accuracy": exp.accuracy,
    }
    if exp.log_from_desired is not None:
        tracking["max_error_from_desired_state"] = MaxTrackingError(
            exp.log_from_desired.times, exp.log_from_desired.data["y"], ref, exp.start_time
        )
    baseline = {"name": _COMPARATOR_NAME, "max_error": None, "poles": list(exp.gains.io_poles)}
    if exp.comparator_log is not None:
        log = exp.comparator_log
        baseline["max_error"] = MaxTrackingError(log.times, log.data["y"], ref, exp.start_time)
        baseline["u_peak"] = [float(np.max(np.abs(log.data["u"])))]
        baseline["closed_loop_eigenvalues"] = Pairs(exp.comparator_eigenvalues)
        baseline["runtime_s"] = float(log.runtime_s)
    else:
        baseline["note"] = exp.comparator_note or "not run"
    report = {
        "robot": ROBOT,
        "parameters": dataclasses.asdict(exp.params),
        "reference": exp.reference_spec,
        "gains": exp.gains.to_dict(),
        "relative_degree": list(exp.zero_dynamics.relative_degree),
        "zero_dynamics_eigenvalues": exp.zero_dynamics.to_list(),
        "open_loop_eigenvalues": Pairs(exp.open_loop_eigenvalues),
        "closed_loop_eigenvalues": Pairs(exp.closed_loop_eigenvalues),
        "inverse": inv,
        "tracking": tracking,
        "baseline": baseline,
    }
    if exp.causal is not None:
        c = exp.causal
        report["causal_inverse"] = {
            "diverged_at": c.diverged_at,
            "max_abs_u": float(np.max(np.abs(c.u))),
            "unstable_zero_rate_per_s": float(exp.zero_dynamics.slowest_unstable_rate),
        }
    return report


def Plot(exp: FlexibleJointExperiment):
    """Figures 5.2 and 5.3 and the causal inverse.

    Panels: ``y`` and ``y_d`` [rad] with the Fig. 5.3 comparator (I/O linearization); the
    tracking errors [rad]; Fig. 5.2's ``u_d`` [N m] with the pre- and post-actuation intervals
    marked; ``|u|`` [N m] on a log scale for the stable inverse, the causal inverse and the
    comparator.

    Parameters
    ----------
    exp : FlexibleJointExperiment
        From :func:`Run`.

    Returns
    -------
    matplotlib.figure.Figure
        Not attached to pyplot (save it with :func:`drake_stableinv.report.WriteFigure`).
    """
    from matplotlib.figure import Figure

    ref = exp.reference
    inv = exp.inverse
    fine = inv.Metrics(num_samples=FineSamples(inv.window))
    pre, post = fine.preactuation_s[0], fine.postactuation_s[0]
    fig = Figure(figsize=(8, 10))
    ax = fig.subplots(4, 1, sharex=True)
    t = exp.log.times
    t_plot = np.linspace(min(exp.start_time, ref.t0 - pre - 0.2), exp.end_time, 3000)
    ax[0].plot(t_plot, ref.value(t_plot)[0], "k--", lw=1, label="y_d (5.34)")
    ax[0].plot(t, exp.log.data["y"][0], label="y, stable inversion + PD (5.41)")
    if exp.comparator_log is not None:
        ax[0].plot(exp.comparator_log.times, exp.comparator_log.data["y"][0], ":",
                   label="y, I/O linearization (Fig. 5.3)")
    ax[0].set_ylabel("y = th_l - th_p [rad]")
    ax[0].legend(loc="upper left", fontsize=8)
    ax[0].set_title("Flexible-joint robot (thesis Ch. 5): Figs. 5.2 and 5.3")

    ax[1].plot(t, exp.log.data["y"][0] - ref.value(t)[0], label="stable inversion, from rest")
    if exp.log_from_desired is not None:
        td = exp.log_from_desired.times
        ax[1].plot(td, exp.log_from_desired.data["y"][0] - ref.value(td)[0],
                   label="stable inversion, from x_d(start)")
    if exp.comparator_log is not None:
        tc = exp.comparator_log.times
        ax[1].plot(tc, exp.comparator_log.data["y"][0] - ref.value(tc)[0], ":",
                   label="I/O linearization")
    ax[1].set_ylabel("y - y_d [rad]")
    ax[1].legend(loc="upper left", fontsize=8)

    ax[2].plot(t_plot, inv.u_d.vector_values(t_plot)[0], label="u_d (stable inverse)")
    ax[2].axvspan(ref.t0 - pre, ref.t0, color="C1", alpha=0.15,
                  label=f"pre-actuation {pre:.3f} s")
    ax[2].axvspan(ref.tf, ref.tf + post, color="C2", alpha=0.15,
                  label=f"post-actuation {post:.3f} s")
    for tb in (ref.t0, ref.tf):
        ax[2].axvline(tb, color="k", lw=0.5)
    ax[2].set_ylabel("u [N m]")
    ax[2].legend(loc="upper left", fontsize=8)

    ax[3].semilogy(t_plot, np.abs(inv.u_d.vector_values(t_plot)[0]) + 1e-12,
                   label="|u_d| stable inverse")
    if exp.causal is not None:
        ax[3].semilogy(exp.causal.times, np.abs(exp.causal.u) + 1e-12, label="|u| causal inverse")
    if exp.comparator_log is not None:
        ax[3].semilogy(exp.comparator_log.times, np.abs(exp.comparator_log.data["u"][0]) + 1e-12,
                       ":", label="|u| I/O linearization")
    ax[3].set_ylim(1e-4, None)
    ax[3].set_ylabel("|u| [N m]")
    ax[3].set_xlabel("t [s]")
    ax[3].legend(loc="upper left", fontsize=8)
    ax[3].set_xlim(t_plot[0], t_plot[-1])
    fig.tight_layout()
    fig.set_dpi(110)  # the resolution of the saved figure
    return fig
