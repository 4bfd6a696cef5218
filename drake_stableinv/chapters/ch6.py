"""Thesis Chapter 6 end to end: tip-trajectory tracking of the two-link flexible manipulator.

The experiment behind ``drake-stableinv run two-link`` and ``diagrams/two_link_tip_tracking.py``:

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
stiff: with the thesis's gains the fastest closed-loop eigenvalue is about -197 1/s); errors are
evaluated on a uniform 5 ms grid (the loggers' period).  For the default case the maximum errors
agree with those at accuracy 1e-10 (stable inversion) / 1e-8 (computed torque) on a 1 ms grid to
5e-8 rad and 2e-8 rad.
"""

import dataclasses
import time as _time
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from drake_stableinv.baselines.computed_torque import (
    MakeComputedTorqueDiagram,
    MakeFeedforwardTrajectory,
)
from drake_stableinv.control.approaches import MakeApproachIIDiagram, PdGains, TrackingDiagram
from drake_stableinv.inversion import AnalyzeZeroDynamics, ComputeStableInverse
from drake_stableinv.robots.flexible_arm import (
    FlexibleArm,
    FlexibleArmParams,
    LinearizeAtRest,
    TwoLinkParams,
)
from drake_stableinv.simulation import (
    MakeFeedforwardDiagram,
    MaxTrackingError,
    SimulateDiagram,
    SimulationLog,
)
from drake_stableinv.trajectories import Cycloidal, ReferenceFromSpec
from drake_stableinv.visualization import AddMeshcatArguments, MaybeAnimate, TipPath

__all__ = [
    "PARAMETERS",
    "ROBOT",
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
    "BASELINE_NAME",
    "DefaultReference",
    "TwoLinkGains",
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
    "TwoLinkExperiment",
    "RunExperiment",
    "MakeReport",
    "PlotExperiment",
    "ExtraArguments",
    "Run",
]

#: The robot's parameter dataclass (the CLI's ``--set`` names are its fields).
PARAMETERS = TwoLinkParams
ROBOT = "two-link"
#: Simulation start [s]: the plant at rest at the start equilibrium at t = 0.
DEFAULT_START_TIME = 0.0
#: The simulations end this long after the move, ``tf + 6 s`` (9 s for the default reference;
#: the slowest closed-loop mode of the computed-torque loop has settled by then).
SIMULATION_TAIL_S = 6.0
#: The open-loop replay of ``u_d`` runs from ``t_a`` to ``tf + 1 s`` (4 s by default): the
#: rigid modes are double integrators, so open loop the integration error grows without bound.
REPLAY_TAIL_S = 1.0
#: Sample step of the stable inverse [s].  The engine's default for tolerance 1e-8 is 0.77 ms
#: (17858 samples, about 4x slower); 5 ms changes the peaks of u_d by 6e-9 (relative), the
#: tracking errors by 1.2e-9 rad and leaves the open-loop replay error at 1e-8 rad.
INVERSE_TIME_STEP = 5e-3
#: Logger period [s] (the uniform grid of the errors) and integrator accuracy of the simulations.
LOG_PERIOD = 5e-3
ACCURACY = 1e-6
#: The equilibrium of the thesis's Tables 6.2 / 6.3 and zero-dynamics analysis, ``y = [0, 90 deg]``.
THESIS_EQUILIBRIUM = (0.0, np.pi / 2)
#: The thesis's joint PD gains (6.70), ``Kp = Kd = diag(0.5, 0.375)`` [N m/rad], [N m s/rad].
THESIS_GAINS = {"Kp": ((0.5, 0.0), (0.0, 0.375)), "Kd": ((0.5, 0.0), (0.0, 0.375))}
#: Computed-torque gains (6.71) tuned for the smallest worst tip error of the default arm and
#: reference from rest at t = 0 (:func:`TuneComputedTorqueGains`: diagonal gains, Nelder-Mead on
#: their logarithms, 200 simulations from the thesis's gains; worst tip error 6.267 -> 3.421 deg.
#: A second start, ``Kd`` ten times lower, ended at 3.657 deg after 120).
TUNED_COMPUTED_TORQUE_GAINS = {"Kp": ((0.6877, 0.0), (0.0, 0.06294)),
                               "Kd": ((0.5653, 0.0), (0.0, 0.06233))}
BASELINE_NAME = ("computed torque (6.71) on the rigid model, theta_d = y_d, joint PD feedback "
                 "(thesis Sec. 6.4.3, Fig. 6.7)")

#: Table 6.2 as printed (conjugate pairs; the thesis prints "+" for both members of a pair twice).
THESIS_TABLE_6_2 = (
    0j, 0j, 0j, 0j,
    -16.2886 + 4.7029j, -16.2886 - 4.7029j, -0.2219 + 0.6581j, -0.2219 - 0.6581j,
    -42.6746 + 81.9378j, -42.6746 - 81.9378j, -0.6345 + 11.2469j, -0.6345 - 11.2469j,
)
#: Table 6.3 as printed.
THESIS_TABLE_6_3 = (
    -43.8221 + 81.2408j, -43.8221 - 81.2408j, -16.3544 + 54.6808j, -16.3544 - 54.6808j,
    -0.9070 + 11.6319j, -0.9070 - 11.6319j, -1.7529 + 5.8291j, -1.7529 - 5.8291j,
    -1.4119 + 1.0185j, -1.4119 - 1.0185j, -0.2608 + 0.6814j, -0.2608 - 0.6814j,
)
_TABLES_NOTE = (
    "Tables 6.2 and 6.3 do not reproduce from Table 6.1 under any reading we tried (relative or "
    "absolute theta2, parameter swaps, dropped terms; DESIGN.md section 4). With C = alpha_d K "
    "every damped pair of the open loop satisfies Re = -alpha_d |lambda|^2 / 2 (ours do, to "
    "machine precision); the printed -16.2886+-4.7029j and -0.2219+-0.6581j only do so if read "
    "as +-54.7029j and +-6.6581j (OCR). Table 6.1's parameters give undamped frequencies 79.45, "
    "46.25, 9.43, 5.56 rad/s; the printed tables imply about 92.4, 57.1, 11.3, 6.66 rad/s, i.e. "
    "a different (unstated) arm. Ours are computed at theta = [0, 90 deg], q = 0 with the "
    "parameters and gains of this run."
)


def DefaultReference() -> Cycloidal:
    """The default tip reference: cycloidal moves ``y1: 0 -> 45 deg``, ``y2: 90 -> 30 deg`` on
    ``[1, 3]`` s (thesis Fig. 6.3 for link two, "a similar profile" for link one) [rad]."""
    return Cycloidal(1.0, 3.0, [0.0, np.pi / 2], [np.pi / 4, np.pi / 6])


def _Matrix2(value, name):
    """A 2x2 gain from a number, a diagonal of 2 or a 2x2 nested list (finite)."""
    if isinstance(value, bool):
        raise ValueError(f"gain {name} must be numbers, got {value!r}")
    try:
        K = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise ValueError(f"gain {name} must be a number, a list of 2 or a 2x2 list, got "
                         f"{value!r}") from err
    if K.ndim == 0:
        K = K * np.eye(2)
    elif K.shape == (2,):
        K = np.diag(K)
    if K.shape != (2, 2):
        raise ValueError(f"gain {name} must be a number, a list of 2 (the diagonal) or a 2x2 "
                         f"list, got shape {K.shape}")
    if not np.all(np.isfinite(K)):
        raise ValueError(f"gain {name} must be finite, got {value!r}")
    return tuple(tuple(float(v) for v in row) for row in K)


@dataclass(frozen=True)
class TwoLinkGains:
    """Gains of the tracking designs, 2x2 matrices (a number or a diagonal of 2 is expanded).

    Parameters
    ----------
    Kp, Kd : 2x2
        Joint PD law (6.69) of the stable-inversion tracking [N m/rad], [N m s/rad]; also the
        "same gains" computed-torque run.  Thesis (6.70): ``diag(0.5, 0.375)`` both.
    ct_Kp, ct_Kd : 2x2
        Gains of the tuned computed-torque baseline (default
        :data:`TUNED_COMPUTED_TORQUE_GAINS`).

    Raises
    ------
    ValueError
        Shapes or non-finite values.
    """

    Kp: tuple = THESIS_GAINS["Kp"]
    Kd: tuple = THESIS_GAINS["Kd"]
    ct_Kp: tuple = TUNED_COMPUTED_TORQUE_GAINS["Kp"]
    ct_Kd: tuple = TUNED_COMPUTED_TORQUE_GAINS["Kd"]

    def __post_init__(self):
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _Matrix2(getattr(self, f.name), f.name))

    @classmethod
    def FromDict(cls, d):
        """The gains of the CLI's ``--gains`` object.

        Parameters
        ----------
        d : dict or None
            ``{"Kp": .., "Kd": .., "ct_Kp": .., "ct_Kd": ..}``, every key optional (missing keys
            keep the defaults; ``None`` gives all defaults); each value a number, a diagonal of
            2 or a 2x2 nested list.

        Returns
        -------
        TwoLinkGains

        Raises
        ------
        ValueError
            Not a dict, unknown keys (the message lists the valid ones), bad shapes or
            non-finite values.
        """
        if d is None:
            return cls()
        if not isinstance(d, dict):
            raise ValueError(f"--gains: expected a JSON object, got {type(d).__name__}")
        valid = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(valid))
        if unknown:
            raise ValueError(f"--gains: unknown keys {unknown}; valid keys: {valid}")
        try:
            return cls(**d)
        except (TypeError, ValueError) as err:
            raise ValueError(f"--gains: {err}") from err

    def PdGains(self, num_positions: int = 6) -> PdGains:
        """The PD law (6.68) on ``theta`` as :class:`~drake_stableinv.control.approaches.PdGains`.

        Parameters
        ----------
        num_positions : int
            ``n``, the plant's generalized coordinates (6 for two modes per link).

        Returns
        -------
        PdGains
            ``S`` ``(2, n)`` selects the joint angles ``theta`` of ``q``; ``Kp``, ``Kd`` ``(2, 2)``.
        """
        S = np.zeros((2, num_positions))
        S[0, 0] = S[1, 1] = 1.0
        return PdGains(S=S, Kp=np.array(self.Kp), Kd=np.array(self.Kd))

    def StateGain(self, num_positions: int = 6) -> np.ndarray:
        """The PD law (6.68) as a state gain ``K``, ``gamma(x) = -K x``.

        Parameters
        ----------
        num_positions : int
            ``n``, the plant's generalized coordinates.

        Returns
        -------
        (2, 2 n) ndarray
            ``Kp`` on the joint angles, ``Kd`` on the joint rates, zero on the deflections.
        """
        return self.PdGains(num_positions).StateGain()

    def ComputedTorqueStateGain(self, num_positions: int = 6) -> np.ndarray:
        """The state gain ``K`` of the tuned computed-torque PD part (``ct_Kp``, ``ct_Kd``).

        Parameters
        ----------
        num_positions : int
            ``n``, the plant's generalized coordinates.

        Returns
        -------
        (2, 2 n) ndarray
        """
        return PdGains(S=self.PdGains(num_positions).S, Kp=np.array(self.ct_Kp),
                       Kd=np.array(self.ct_Kd)).StateGain()

    def to_dict(self):
        """The gains as a JSON-ready dict of 2x2 lists."""
        return {f.name: [list(r) for r in getattr(self, f.name)] for f in dataclasses.fields(self)}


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


def _Sorted(ev):
    ev = np.asarray(ev, dtype=complex)
    return ev[np.lexsort((ev.imag, ev.real))]


def OpenLoopEigenvalues(params: FlexibleArmParams, y) -> np.ndarray:
    """Eigenvalues of the forward dynamics (6.29) linearized at rest (Table 6.2).

    Parameters
    ----------
    params : FlexibleArmParams
    y : (N,) array_like
        The equilibrium, ``theta = y``, ``q = 0`` [rad].

    Returns
    -------
    (2 n,) complex ndarray
        Sorted by real part, then imaginary part [1/s].
    """
    A, _, _ = LinearizeAtRest(params, RestState(params, y)[:params.num_positions])
    return _Sorted(np.linalg.eigvals(A))


def ClosedLoopEigenvalues(params: FlexibleArmParams, y, K) -> np.ndarray:
    """Eigenvalues of ``A - B K`` linearized at rest (Table 6.3 for the PD law (6.69)).

    The linearization of both the Approach II loop and the computed-torque loop (6.71), whose
    feedforward does not depend on the state.

    Parameters
    ----------
    params : FlexibleArmParams
    y : (N,) array_like
        The equilibrium, ``theta = y``, ``q = 0`` [rad].
    K : (N, 2 n) array_like
        State gain, ``u = -K x`` (e.g. :meth:`TwoLinkGains.StateGain`).

    Returns
    -------
    (2 n,) complex ndarray
        Sorted by real part, then imaginary part [1/s].
    """
    A, B, _ = LinearizeAtRest(params, RestState(params, y)[:params.num_positions])
    return _Sorted(np.linalg.eigvals(A - B @ np.asarray(K, dtype=float)))


def _Pairs(ev):
    return [[float(v.real), float(v.imag)] for v in np.asarray(ev, dtype=complex)]


def _Match(ours, theirs):
    """Pair each of ``theirs`` with the nearest unused of ``ours``: ``[[theirs, ours], ...]``."""
    pool = list(np.asarray(ours, dtype=complex))
    rows = []
    for z in theirs:
        k = int(np.argmin([abs(z - w) for w in pool]))
        rows.append((complex(z), complex(pool.pop(k))))
    return rows


def ThesisTables(params: FlexibleArmParams, gains: TwoLinkGains) -> dict:
    """Ours beside the thesis's Tables 6.2 (open loop) and 6.3 (closed loop, PD (6.69)), at
    ``theta = [0, 90 deg]``, ``q = 0``.

    Parameters
    ----------
    params : FlexibleArmParams
        The arm (e.g. ``TwoLinkParams().ToArmParams()``).
    gains : TwoLinkGains
        Its ``Kp``, ``Kd`` close the loop of Table 6.3.

    Returns
    -------
    dict
        ``{"table_6_2": {"thesis", "ours", "undamped_frequencies"}, "table_6_3": {"thesis",
        "ours", "gains"}, "note"}`` with eigenvalues as ``[[re, im], ...]`` [1/s], ours sorted by
        real part.
    """
    y = THESIS_EQUILIBRIUM
    ol = OpenLoopEigenvalues(params, y)
    cl = ClosedLoopEigenvalues(params, y, gains.StateGain(params.num_positions))
    undamped = OpenLoopEigenvalues(dataclasses.replace(params, alpha_d=0.0), y)
    w = np.sort(np.abs(undamped.imag[undamped.imag > 1e-9]))
    return {
        "equilibrium_theta": list(y),
        "table_6_2": {"thesis": _Pairs(THESIS_TABLE_6_2), "ours": _Pairs(ol),
                      "undamped_frequencies": [float(v) for v in w]},
        "table_6_3": {"thesis": _Pairs(THESIS_TABLE_6_3), "ours": _Pairs(cl),
                      "gains": {"Kp": [list(r) for r in gains.Kp],
                                "Kd": [list(r) for r in gains.Kd]}},
        "note": _TABLES_NOTE,
    }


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


def SimulateComputedTorque(params: FlexibleArmParams, reference, Kp, Kd, *, start_time: float,
                           end_time: float, accuracy: float = ACCURACY,
                           log_period: float = LOG_PERIOD, feedforward_trajectory=None):
    """The computed-torque loop (6.71) from rest at ``reference.y0`` at ``start_time``.

    Parameters
    ----------
    params : FlexibleArmParams
    reference : Reference
        Tip-angle reference ``y_d`` (``theta_d = y_d``) [rad].
    Kp, Kd : number, (2,) or (2, 2) array_like
        PD gains [N m/rad], [N m s/rad].
    start_time, end_time : float
        Simulated interval [s].
    accuracy : float
        Integrator accuracy.
    log_period : float
        Logger period [s].
    feedforward_trajectory : PiecewisePolynomial, optional
        Precomputed rigid inverse dynamics (:func:`MakeFeedforwardTrajectory`; computed when
        None).

    Returns
    -------
    (max_error, log) : (list of float, SimulationLog)
        Per output ``max |y - y_d|`` [rad] on the grid from ``start_time``.
    """
    t_lo = min(start_time, reference.t0)
    diagram = MakeComputedTorqueDiagram(
        FlexibleArm(params), reference, Kp, Kd, t_start=t_lo, t_end=max(end_time, reference.tf),
        feedforward_trajectory=feedforward_trajectory, log_period=log_period)
    log = SimulateFromRest(diagram.diagram, diagram.loggers, params, reference.y0,
                           start_time=start_time, end_time=end_time, accuracy=accuracy)
    return MaxTrackingError(log.times, log.data["y"], reference, start_time), log


@dataclass
class ComputedTorqueTuning:
    """The result of :func:`TuneComputedTorqueGains`.

    Attributes
    ----------
    Kp, Kd : (2, 2) ndarray
        Tuned diagonal gains.
    max_error : list of float
        Per output ``max |y - y_d|`` [rad] with the tuned gains.
    objective : float
        ``max(max_error)`` [rad], the minimized quantity.
    evaluations : int
        Closed-loop simulations run.
    history : list of (list of float, float)
        ``(log10 [kp1, kp2, kd1, kd2], objective)`` of every evaluation.
    """

    Kp: np.ndarray
    Kd: np.ndarray
    max_error: list
    objective: float
    evaluations: int
    history: list


def TuneComputedTorqueGains(params: FlexibleArmParams, reference, *, start_time: float,
                            end_time: float, initial=None, bounds=(1e-3, 1e1),
                            max_evaluations: int = 200, accuracy: float = ACCURACY,
                            log_period: float = LOG_PERIOD, progress=None) -> ComputedTorqueTuning:
    """Tune the diagonal gains of the computed-torque law (6.71) for the smallest tip error.

    Minimizes the worst tip error ``max_i max_t |y_i - y_d,i|`` of the closed loop simulated from
    rest at ``start_time`` to ``end_time``, over ``Kp = diag(kp1, kp2)``, ``Kd = diag(kd1, kd2)``,
    by Nelder-Mead on ``log10`` of the four gains within ``bounds``, started from ``initial``
    (default: the thesis's gains (6.70)).  Gains whose linearized closed loop (at the start or
    the end equilibrium) is not asymptotically stable are rejected.

    Parameters
    ----------
    params : FlexibleArmParams
    reference : Reference
    start_time, end_time : float
        Simulation span [s].
    initial : (Kp, Kd), optional
        Starting gains, each a number, a diagonal of 2 or 2x2 (the diagonals are used).
    bounds : (float, float)
        Range of every gain.
    max_evaluations : int
        Budget of closed-loop simulations.
    accuracy : float
        Integrator accuracy of each simulation.
    log_period : float
        Logger period [s] (the error grid).
    progress : callable(str), optional

    Returns
    -------
    ComputedTorqueTuning
    """
    if initial is None:
        initial = (THESIS_GAINS["Kp"], THESIS_GAINS["Kd"])
    diag0 = np.concatenate([np.diag(np.array(_Matrix2(initial[0], "Kp"))),
                            np.diag(np.array(_Matrix2(initial[1], "Kd")))])
    if not np.all(diag0 > 0):
        raise ValueError(f"initial gains must have positive diagonals, got {diag0.tolist()}")
    z0 = np.log10(diag0)
    lo, hi = np.log10(bounds[0]), np.log10(bounds[1])
    t_lo = min(start_time, reference.t0)
    ff = MakeFeedforwardTrajectory(params, reference, t_lo, max(end_time, reference.tf))
    n = params.num_positions
    history = []
    cache = {}

    def errors(z):
        key = tuple(np.round(z, 12))
        if key in cache:
            return cache[key]
        Kp, Kd = np.diag(10.0 ** z[:2]), np.diag(10.0 ** z[2:])
        K = np.zeros((2, 2 * n))
        K[:, :2], K[:, n:n + 2] = Kp, Kd
        stable = all(np.max(ClosedLoopEigenvalues(params, y, K).real) < 0.0
                     for y in (reference.y0, reference.yf))
        if stable:
            err, _ = SimulateComputedTorque(params, reference, Kp, Kd, start_time=start_time,
                                            end_time=end_time, accuracy=accuracy,
                                            log_period=log_period, feedforward_trajectory=ff)
        else:
            err = [np.inf, np.inf]
        cache[key] = err
        history.append(([float(v) for v in z], float(max(err))))
        if progress is not None:
            progress(f"computed-torque tuning {len(history)}: gains "
                     f"{np.round(10.0 ** z, 4).tolist()} -> {np.degrees(max(err)):.4f} deg")
        return err

    def objective(z):
        return float(max(errors(np.clip(z, lo, hi))))

    res = minimize(objective, np.clip(z0, lo, hi), method="Nelder-Mead",
                   bounds=[(lo, hi)] * 4,
                   options={"maxfev": max_evaluations, "xatol": 1e-3, "fatol": 1e-7,
                            "initial_simplex": _Simplex(np.clip(z0, lo, hi), 0.3, lo, hi)})
    z = np.clip(res.x, lo, hi)
    err = errors(z)
    return ComputedTorqueTuning(Kp=np.diag(10.0 ** z[:2]), Kd=np.diag(10.0 ** z[2:]),
                                max_error=[float(e) for e in err], objective=float(max(err)),
                                evaluations=len(history), history=history)


def _Simplex(z0, step, lo, hi):
    pts = [z0]
    for i in range(z0.size):
        z = z0.copy()
        z[i] = z[i] + step if z[i] + step <= hi else z[i] - step
        pts.append(z)
    return np.array(pts)


@dataclass
class TwoLinkExperiment:
    """Everything :func:`RunExperiment` computed (see :func:`MakeReport` for the report).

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


def _NoProgress(message):
    del message


def _CheckStable(ev, what):
    ev = np.asarray(ev, dtype=complex)
    if np.max(ev.real) >= 0.0:
        bad = ", ".join(f"{v.real:.4g}{v.imag:+.4g}j" for v in ev[ev.real >= 0.0])
        raise ValueError(f"the closed loop with the {what} is not stable: eigenvalues {bad}")


def _OtherMethod(method):
    return "min_energy" if method == "sweep" else "sweep"


def RunExperiment(params: TwoLinkParams | None = None, reference=None,
                  gains: TwoLinkGains | None = None, start_time: float = DEFAULT_START_TIME, *,
                  method: str = "auto", tolerance: float = 1e-8,
                  time_step: float | None = INVERSE_TIME_STEP, compare_methods: bool = False,
                  replay: bool = True, baseline_tuned: bool = True, retune: bool = False,
                  accuracy: float = ACCURACY, log_period: float = LOG_PERIOD,
                  reference_spec: dict | None = None, model_options: dict | None = None,
                  progress=_NoProgress) -> TwoLinkExperiment:
    """Zero dynamics, stable inverse, Approach II tracking, computed-torque baseline.

    Parameters
    ----------
    params : TwoLinkParams, optional
        Default: Table 6.1 with ``alpha_d = 0.01``.
    reference : Reference, optional
        Rest-to-rest move of the tip angles ``(2,)`` [rad]; default :func:`DefaultReference`.
    gains : TwoLinkGains, optional
        Default: the thesis's PD gains and the tuned computed-torque gains.
    start_time : float
        [s]; the plant starts at rest there, the simulations end at ``tf + SIMULATION_TAIL_S``.
    method : str
        Inversion method of :func:`drake_stableinv.ComputeStableInverse`.
    tolerance : float
        Decay of the inverse at its window ends (and convergence tolerance).
    time_step : float or None
        Sample step of the inverse [s] (:data:`INVERSE_TIME_STEP`; ``None``: the engine's
        default for ``tolerance``).
    compare_methods : bool
        Also compute the inverse by the other nonlinear method (``"min_energy"`` for the sweep)
        and report the difference.
    replay : bool
        Replay ``u_d`` open loop from ``x_d(t_a)`` to ``tf + REPLAY_TAIL_S``.
    baseline_tuned : bool
        Also simulate computed torque with ``gains.ct_Kp``, ``gains.ct_Kd``.
    retune : bool
        Tune the computed-torque gains for this arm and reference first
        (:func:`TuneComputedTorqueGains`, a few hundred simulations) and use them.
    accuracy, log_period : float
        Integrator accuracy and error grid [s] of the closed-loop simulations.
    reference_spec : dict, optional
        How the reference was given (for the report).
    model_options : dict, optional
        Keyword arguments of :meth:`TwoLinkParams.ToArmParams` (modes, kinematics, output).
    progress : callable(str)

    Returns
    -------
    TwoLinkExperiment

    Raises
    ------
    ValueError
        Bad arguments, or an unstable closed loop.
    StableInversionError
        From the inversion (e.g. ``NotHyperbolicError`` for ``alpha_d = 0``).
    """
    params = TwoLinkParams() if params is None else params
    gains = TwoLinkGains() if gains is None else gains
    if reference is None:
        reference = DefaultReference()
        spec = {**reference.to_dict(), "profile": "thesis"}
    else:
        spec = reference.to_dict()
    if reference_spec is not None:
        spec = dict(reference_spec)
    if reference.num_outputs != 2:
        raise ValueError(f"the two-link arm has two outputs; the reference has "
                         f"{reference.num_outputs}")
    start_time = float(start_time)
    end_time = float(reference.tf + SIMULATION_TAIL_S)
    if not np.isfinite(start_time) or not start_time < end_time:
        raise ValueError(f"start_time (--start-time) must be finite and before the end of the "
                         f"simulation ({end_time:g} s = tf + {SIMULATION_TAIL_S:g} s), got "
                         f"{start_time}")
    arm = params.ToArmParams(**(model_options or {}))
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
    _CheckStable(cl, "PD gains Kp, Kd at the start equilibrium")
    _CheckStable(cl_end, "PD gains Kp, Kd at the end equilibrium")

    inverse = ComputeStableInverse(plant, reference, context=context, output_port_index="y",
                                   method=method, tolerance=tolerance, time_step=time_step)
    progress(f"stable inverse ({inverse.method}, {inverse.iterations} iterations) on "
             f"[{inverse.window[0]:.3f}, {inverse.window[1]:.3f}] s in {inverse.runtime_s:.3f} s")
    other = None
    if compare_methods:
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
    if replay:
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
    if retune:
        tuning = TuneComputedTorqueGains(arm, reference, start_time=start_time, end_time=end_time,
                                         accuracy=accuracy, log_period=log_period,
                                         progress=progress)
        gains = dataclasses.replace(gains, ct_Kp=tuning.Kp, ct_Kd=tuning.Kd)
        baseline_tuned = True
    if baseline_tuned:
        tuned_gains = (np.array(gains.ct_Kp), np.array(gains.ct_Kd))
        _CheckStable(ClosedLoopEigenvalues(arm, reference.y0, gains.ComputedTorqueStateGain(n)),
                     "computed-torque gains ct_Kp, ct_Kd at the start equilibrium")
        _CheckStable(ClosedLoopEigenvalues(arm, reference.yf, gains.ComputedTorqueStateGain(n)),
                     "computed-torque gains ct_Kp, ct_Kd at the end equilibrium")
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
        log_period=log_period,
    )


def _FineSamples(window):
    """Grid size for pre- / post-actuation to ~1e-4 s."""
    return int(min(400001, max(20001, (window[1] - window[0]) / 1e-4 + 1)))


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


def MakeReport(exp: TwoLinkExperiment) -> dict:
    """The report object of DESIGN.md section 3 (``versions`` is added by the caller).

    Parameters
    ----------
    exp : TwoLinkExperiment
        From :func:`RunExperiment`.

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
    inv = inv_res.ReportDict()
    fine = inv_res.Metrics(num_samples=_FineSamples(inv_res.window))
    inv["preactuation_s"] = fine.preactuation_s
    inv["postactuation_s"] = fine.postactuation_s
    inv["requested_method"] = inv_res.info.get("requested_method")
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
        "name": BASELINE_NAME,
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
        "open_loop_eigenvalues": _Pairs(exp.open_loop_eigenvalues),
        "closed_loop_eigenvalues": _Pairs(exp.closed_loop_eigenvalues),
        "closed_loop_eigenvalues_end": _Pairs(exp.closed_loop_eigenvalues_end),
        "inverse": inv,
        "tracking": tracking,
        "baseline": baseline,
        "thesis_tables": exp.thesis_tables,
    }
    return report


def PlotExperiment(exp: TwoLinkExperiment, path: str):
    """Figures 6.4, 6.6 and 6.7 and the tip errors, written to a PNG file.

    Row 1: Fig. 6.4, ``u_d`` [N m] of both joints (with the same-gains computed-torque input);
    row 2: Fig. 6.6, tips [deg] by stable inversion + PD against ``y_d``; row 3: Fig. 6.7, tips by
    computed torque (same and, if simulated, tuned gains); row 4: ``|y - y_d|`` [rad], log scale.

    Parameters
    ----------
    exp : TwoLinkExperiment
        From :func:`RunExperiment`.
    path : str or path-like
        Output PNG file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref, inv = exp.reference, exp.inverse
    fig, ax = plt.subplots(4, 2, figsize=(11, 12), sharex="col")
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
    fig.savefig(path, dpi=100)
    plt.close(fig)


def ExtraArguments(parser):
    """Add the robot's own flags of ``drake-stableinv run`` (prefixed: the parser is shared).

    ``--two-link-method``, ``--two-link-compare-methods``, ``--two-link-retune``,
    ``--two-link-time-step``, ``--two-link-no-replay``, and ``--meshcat`` / ``--meshcat-html``
    (:func:`drake_stableinv.visualization.AddMeshcatArguments`).

    Parameters
    ----------
    parser : argparse.ArgumentParser
    """
    group = parser.add_argument_group("two-link")
    group.add_argument("--two-link-method", default="auto",
                       choices=["auto", "sweep", "min_energy", "linear"],
                       help="two-link: stable-inversion method (default auto: the sweep)")
    group.add_argument("--two-link-compare-methods", action="store_true",
                       help="two-link: also invert by the other nonlinear method and report the "
                       "difference")
    group.add_argument("--two-link-retune", action="store_true",
                       help="two-link: tune the computed-torque gains for this run (slow: a few "
                       "hundred simulations) instead of the stored ones")
    group.add_argument("--two-link-time-step", type=float, default=INVERSE_TIME_STEP,
                       metavar="S", help="two-link: sample step of the inverse [s] (default "
                       f"{INVERSE_TIME_STEP:g})")
    group.add_argument("--two-link-no-replay", action="store_true",
                       help="two-link: skip the open-loop replay of u_d")
    AddMeshcatArguments(parser)  # --meshcat / --meshcat-html: the stable-inversion run


def Run(params, reference_spec, gains, start_time, progress, plot_path, extra) -> dict:
    """The ``drake-stableinv run two-link`` contract (see :mod:`drake_stableinv.cli`).

    Parameters
    ----------
    params : TwoLinkParams
        With the ``--set`` overrides applied.
    reference_spec : dict or None
        ``{"profile": "thesis" | "cycloidal" | "quintic", "t0", "tf", "y0", "yf"}`` [s, rad];
        missing keys from :func:`DefaultReference`.
    gains : dict or None
        ``{"Kp": .., "Kd": .., "ct_Kp": .., "ct_Kd": ..}`` (:class:`TwoLinkGains`).
    start_time : float or None
        Default 0 s.
    progress : callable(str)
    plot_path : str or None
    extra : argparse.Namespace or None
        The ``--two-link-*`` flags (:func:`ExtraArguments`); with ``--meshcat`` /
        ``--meshcat-html PATH`` the stable-inversion tracking run is animated (deformed links,
        the desired tip path from ``x_d``).

    Returns
    -------
    dict
        The report (DESIGN.md section 3).
    """
    gains = TwoLinkGains.FromDict(gains)
    default = DefaultReference()
    spec_in = {} if reference_spec is None else dict(reference_spec)
    reference = ReferenceFromSpec(spec_in, default=default, thesis=default)
    spec = reference.to_dict()
    spec["profile"] = spec_in.get("profile", "thesis")
    tic = _time.perf_counter()
    exp = RunExperiment(
        params=params,
        reference=reference,
        gains=gains,
        start_time=DEFAULT_START_TIME if start_time is None else start_time,
        method=getattr(extra, "two_link_method", "auto"),
        time_step=getattr(extra, "two_link_time_step", INVERSE_TIME_STEP),
        compare_methods=bool(getattr(extra, "two_link_compare_methods", False)),
        replay=not getattr(extra, "two_link_no_replay", False),
        retune=bool(getattr(extra, "two_link_retune", False)),
        reference_spec=spec,
        progress=progress,
    )
    report = MakeReport(exp)
    if getattr(extra, "meshcat", False) or getattr(extra, "meshcat_html", None):
        t = exp.log.times
        x_d = exp.inverse.x_d.vector_values(np.clip(t, *exp.inverse.window))
        MaybeAnimate(extra, t, exp.log.data["x"], exp.arm, progress=progress,
                     desired_tip_path=TipPath(exp.arm, x_d), prefix="two_link")
    if plot_path:
        PlotExperiment(exp, plot_path)
        progress(f"figure written to {plot_path}")
    report["runtime_s"] = float(_time.perf_counter() - tic)
    return report
