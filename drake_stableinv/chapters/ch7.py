"""Thesis Chapter 7 end to end: optimal motion planning and tracking of the flexible space robot.

The experiment behind ``drake-stableinv run space-robot`` and ``diagrams/space_robot_motion.py``:

1. Planning (Definition 10, Sec. 7.5.2): the tip trajectory (7.35) minimizing (7.32) under
   (7.33)-(7.34) on the closed-form linear stable inverse (Sec. 7.4), with SNOPT or IPOPT
   (:mod:`drake_stableinv.planning.space_robot`); the thesis's ``p*``, ``tf*`` (7.64) and
   the sinusoid (7.70) are evaluated on the same model (Table 7.1 analog).
2. The nonlinear stable inverse of the planned move on the *exact* zero-momentum reduction, in
   the tip coordinates ``s = [y, q]`` (:class:`~drake_stableinv.robots.space_robot.
   TipCoordinatePlant`), by :func:`drake_stableinv.ComputeStableInverse` (a registered nonlinear
   method: ``"sweep"``, else ``"min_energy"``).  The engine monitors the decoupling matrix
   (relative degree).  When the planned move has no inverse (lost relative degree or no
   convergence), the duration is continued upward with the same shape ``p`` (each duration
   solved from scratch) until an inverse exists, then downward with warm starts (continuation in
   the duration: each move starts from the inverse of the nearest converged longer move, option
   ``initial_guess``) in steps of 5 % and by bisection; the shortest duration with an inverse
   found (``min_feasible_tf_minus_t0``, bracket ``min_feasible_bracket``), and the
   inverse and tracking of that move are reported, labelled.  The inverse is verified outside
   the chart it was computed in (:func:`VerifyInverse`: the zero-momentum model and the full
   plant at the nodes; :func:`ReplayOpenLoop`: ``u_d`` alone drives :class:`ZeroMomentumPlant`
   over 1 s windows).
3. Tracking: the full free-floating 18-state plant from rest with the joint PD law (6.69) / (7.69)

       u = u_d - K_p (theta - theta_d) - K_d (thetadot - thetadot_d),

   ``theta_d`` from the inverse (inverse kinematics of ``(y_d, q_d)``), with the baseline PD alone
   around the rigid inverse kinematics of ``y_d`` (``q = 0``, no feedforward).  Reported: the tip
   error on a uniform grid, the spacecraft's final pose against the planned one (the zero-momentum
   integral along the inverse), and the drift of linear and angular momentum.

Choices (parameters; DESIGN.md section 4): modes (7.2) with ``k = (1, 0.01)`` multiplying the
bracket; hub offset ``(h, d) = (1.5, 0) m``; linearization point ``theta = (25, 45) deg``,
``theta0 = 30 deg``; exact kinematics (velocities (6.9)-(6.10)) and the output (7.16)-(7.17)
(``output="thesis"``, the issue's output; see below); gains ``K_p = 50 N m/rad``,
``K_d = 50 N m s/rad`` per joint (collocated joint PD is passive, so any positive gains keep the loop
stable; these give a closed-loop rigid-arm bandwidth of about 1 rad/s for the ~60 kg m^2 joint
inertia); the spacecraft starts at rest at pose (0, 0, 0).

Why the planned move has no inverse (measured, see the report's ``inverse``).  The move starts at
``theta = (0, 5) deg``, 5 deg from the elbow singularity: the smallest singular value of
``dy/dtheta`` there is 0.195 m/rad, against 1.705 m/rad at the planning's linearization point.  The
linear inverse at the *start* configuration of the planned 9.93 s move needs ``|u_d| = 45 N m`` and
``|q11| = 0.78`` (the planning model: 5 N m, 0.125), and along the move the decoupling matrix of the
exact reduced model becomes singular: the sweep raises :class:`RelativeDegreeError` (time and
configuration in the message).  With the true tip point of the assumed-modes field as the output
(``output="exact"``: ``|l + i w|`` lengthens the chord by ``w^2 / 2l``) the quadratic coupling of
the deflection into the weak radial direction makes the reference dynamics depend strongly on the
tip velocity and acceleration (the unstable zero-dynamics eigenvalue moves from 0.684 to 0.977 1/s
for a radial tip speed of 3 cm/s; with (7.16)-(7.17), which keeps the chord length, to 0.690), a
stable pair crosses into the right half plane along the move, the Newton iteration stalls
(``ConvergenceError`` with a regular decoupling matrix) and converged inverses carry torque spikes
(47 N m at 20 s against 9.3 N m with (7.16)-(7.17); kN m at 12.4 s).  The chord of an inextensible
beam shortens by ``~0.19 w^2 / l``, so (7.16)-(7.17) is also the closer model to second order.
"""

import argparse
import dataclasses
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
from drake_stableinv.planning.space_robot import (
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
    ForwardDynamics,
    FullStateFromReduced,
    InertialTerms,
    InverseKinematics,
    Momentum,
    ReducedForwardDynamics,
    ReducedFromTipCoordinates,
    ReducedLinearization,
    SpacecraftRates,
    SpaceRobotParams,
    SpaceRobotPlant,
    ThesisLinearZeroDynamics,
    TipCoordinatePlant,
    TipJacobian,
    TipPosition,
    TipVelocityProduct,
    ZeroMomentumPlant,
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
    "Configuration",
    "VerifyInverse",
    "ReplayOpenLoop",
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
#: 0.1 s (against 0.05 s: peak ``u_d`` within 0.05 % at 25 s and 1.1 % at the spike of the 20 s
#: move with the exact tip output; 2.5 times faster), the relative degree counted as lost when the
#: smallest singular value of the decoupling matrix falls below 1e-3 of its value at the start
#: (the torques needed grow like its inverse) and 4 steps of amplitude continuation per duration
#: (30 Newton iterations per step: the 19 s move needs 22 in one step).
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
        first order, so the planning (linear) does not depend on it; the nonlinear inverse does
        (module docstring).
    """

    theta_lin1: float = 25.0 * DEG
    theta_lin2: float = 45.0 * DEG
    theta0_lin: float = 30.0 * DEG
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
        """From the CLI's ``--gains`` object ``{"Kp": .., "Kd": ..}`` (numbers or pairs).

        Parameters
        ----------
        d : dict or None
            ``Kp`` [N m/rad], ``Kd`` [N m s/rad]: a number (both joints) or a pair; a missing key
            keeps its default (50).  None: the defaults.

        Returns
        -------
        SpaceRobotGains

        Raises
        ------
        ValueError
            An unknown key, or a gain that is not positive and finite.
        """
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
    """The engine's preferred nonlinear method."""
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
    **options
        Further keyword options of :func:`drake_stableinv.ComputeStableInverse` (e.g.
        ``decoupling_tolerance``, ``continuation``: see :data:`INVERSE_OPTIONS`).

    Returns
    -------
    StableInverseResult
        ``x_d`` in the tip coordinates ``[y, q, ydot, qdot]`` of :class:`TipCoordinatePlant`.

    Raises
    ------
    StableInversionError
        No nonlinear method is registered, or the inversion fails (its subclasses
        :class:`ConvergenceError`, :class:`RelativeDegreeError`; the latter with the arm
        configuration where the relative degree was lost in its message).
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
    return "[" + ", ".join(f"{float(a):.4g}" for a in np.ravel(v)) + "]"


def Configuration(robot: SpaceRobotParams, state) -> dict | None:
    """The arm configuration of a tip-coordinate state.

    Parameters
    ----------
    robot : SpaceRobotParams
    state : (12,) array_like or None
        ``[y, q, ydot, qdot]`` of :class:`TipCoordinatePlant` [m, m, m/s, m/s].

    Returns
    -------
    dict or None
        ``theta_deg`` (2) joint angles [deg], ``q`` (4) modal coordinates, ``decoupling_ratio``
        ``sigma_min(beta)`` relative to its value at the thesis's start configuration (0, 5) deg;
        None if the state is missing, non-finite or out of reach.
    """
    if state is None or np.size(state) != 12 or not np.all(np.isfinite(state)):
        return None
    st = np.ravel(np.asarray(state, dtype=float))
    try:
        r, _ = ReducedFromTipCoordinates(robot, st[:6], st[6:])
    except (ValueError, np.linalg.LinAlgError):
        return None
    start = np.concatenate([PlanningProblem().theta_initial, np.zeros(4)])
    ratio = float(_SigmaMin(robot, r[:, None])[0] / _SigmaMin(robot, start[:, None])[0])
    return {"theta_deg": [float(v) for v in np.degrees(r[:2])], "q": [float(v) for v in r[2:]],
            "decoupling_ratio": ratio}


@dataclass
class InverseAttempt:
    """One attempt of the nonlinear inverse at a duration ``T`` [s].

    Attributes
    ----------
    tf_minus_t0 : float
        The duration ``T`` of the move [s].
    ok : bool
        The inverse converged.
    error : str or None
        The failure's message.
    kind : str or None
        The failure's exception class name (``"RelativeDegreeError"``, ``"ConvergenceError"``...).
    time : float or None
        Where the relative degree was lost / the change was largest [s].
    state : list of float or None
        The tip-coordinate state ``[y, q, ydot, qdot]`` (12) there.
    runtime_s : float
        Wall time of the attempt [s].
    decoupling_ratio : float or None
        ``sigma_min(beta)`` at ``state`` relative to its value at the start configuration.
    theta_deg : list of float or None
        Joint angles at ``state`` [deg].
    q : list of float or None
        Modal coordinates at ``state`` [m].
    warm_start : float or None
        Duration [s] of the converged move whose inverse was the initial guess (None: solved from
        scratch, with the amplitude continuation of the options).
    phase : str
        ``"cold"`` (solved from scratch while growing the duration), ``"step"`` (warm-started
        steps down) or ``"bisect"`` (warm-started bisection).
    """

    tf_minus_t0: float
    ok: bool
    error: str | None = None
    kind: str | None = None  # exception class name
    time: float | None = None  # where the relative degree was lost / the change was largest [s]
    state: list | None = None  # tip-coordinate state [y, q, ydot, qdot] there
    runtime_s: float = 0.0
    decoupling_ratio: float | None = None  # sigma_min(beta) / its start value at ``state``
    theta_deg: list | None = None  # joint angles at ``state`` [deg]
    q: list | None = None  # modal coordinates at ``state``
    warm_start: float | None = None  # duration of the inverse used as the initial guess [s]
    phase: str = "cold"  # "cold" (from scratch, growing), "step" (warm, 5 % steps), "bisect"


def InverseWithDurationContinuation(robot: SpaceRobotParams, problem: PlanningProblem, p,
                                    duration: float, *, growth: float = 1.5,
                                    max_duration: float | None = None, bisections: int = 3,
                                    step_factor: float = 0.95, min_duration: float | None = None,
                                    max_steps: int = 40, progress=None, **options):
    """The nonlinear inverse of the move ``(duration, p)``, continued in the duration on failure.

    If the move has no inverse, the duration is multiplied by ``growth`` until one exists (up to
    ``max_duration``), each move solved from scratch (the amplitude continuation of ``options``).
    From that move the duration is continued downward with warm starts (the ``initial_guess``
    option of the nonlinear inverse: the inverse of the shortest converged move, time-scaled):
    multiplied by ``step_factor`` while the inverse converges (down to ``min_duration``), then the
    bracket ``[first warm failure, last success]`` is bisected ``bisections`` times, each
    midpoint warm-started from the shortest converged move.  A move solved from scratch can fail
    where the warm-started one converges, so only warm failures bound the result from below.  An
    inverse whose decoupling matrix, sampled every 0.01 s (:func:`DecouplingAlongInverse`), falls
    below ``options["decoupling_tolerance"]`` between the collocation nodes counts as a failure
    (``RelativeDegreeError``): the engine monitors it at the nodes only.

    Parameters
    ----------
    robot : SpaceRobotParams
        The robot.
    problem : PlanningProblem
        Gives the start time, end points and the default ``max_duration`` and ``min_duration``.
    p : (n, 2) array_like
        The shape of the move, coefficients of (7.35) (``sum p = [1, 1]``).
    duration : float
        The first duration tried ``T = tf - t0`` [s].
    growth : float
        Factor (> 1) between successive durations while no inverse is found.
    max_duration : float, optional
        Longest duration tried [s] (default ``problem.duration_bounds[1]``).
    bisections : int
        Bisection steps of ``[first warm failure, last success]``.
    step_factor : float
        Factor in ``(0, 1)`` between successive warm-started durations going down (default 0.95).
    min_duration : float, optional
        Shortest duration tried [s] (default ``problem.duration_bounds[0]``).
    max_steps : int
        Most warm-started steps down (default 40).
    progress : callable(str), optional
        Receives one line per attempt.
    **options
        Passed to :func:`NonlinearInverse` (``initial_guess`` is set here).

    Returns
    -------
    result : StableInverseResult or None
        Inverse of the shortest feasible move found (None if none up to ``max_duration``).
    duration_used : float or None
    attempts : list of InverseAttempt
    """
    if not 0.0 < step_factor < 1.0:
        raise ValueError(f"step_factor must be in (0, 1), got {step_factor}")
    progress = progress or (lambda m: None)
    max_duration = max_duration or problem.duration_bounds[1]
    min_duration = problem.duration_bounds[0] if min_duration is None else min_duration
    tol_dec = options.get("decoupling_tolerance")
    attempts = []

    def attempt(T, guess=None, T_guess=None, phase="cold"):
        ref = problem.Reference(robot, T, p)
        start = _time.perf_counter()
        how = "" if guess is None else f" (warm start from {T_guess:.4g} s)"
        opts = dict(options) if guess is None else dict(options, initial_guess=guess)
        try:
            res = NonlinearInverse(robot, ref, **opts)
            if tol_dec is not None and hasattr(res, "x_d"):
                # the engine monitors beta at the collocation nodes; check between them too
                _, times, r, _ = DesiredJointTrajectory(robot, res)
                ratio, t_r = DecouplingAlongInverse(robot, times, r)
                if ratio < tol_dec:
                    raise RelativeDegreeError(
                        f"the decoupling matrix becomes singular between the collocation nodes "
                        f"at t = {t_r:.6g} s: sigma_min(beta) / start = {ratio:.3g} < "
                        f"decoupling_tolerance = {tol_dec:g} (a finer time_step resolves it)",
                        time=t_r, state=res.x_d.value(t_r).ravel())
            attempts.append(InverseAttempt(T, True, runtime_s=_time.perf_counter() - start,
                                           warm_start=T_guess, phase=phase))
            progress(f"nonlinear inverse for tf - t0 = {T:.4g} s{how}: converged "
                     f"({attempts[-1].runtime_s:.1f} s)")
            return res
        except (RelativeDegreeError, ConvergenceError, StableInversionError) as err:
            st = getattr(err, "state", None)
            config = Configuration(robot, st) or {}
            attempts.append(InverseAttempt(
                T, False, error=str(err), kind=type(err).__name__,
                time=getattr(err, "time", None),
                state=None if st is None else [float(v) for v in np.ravel(st)],
                runtime_s=_time.perf_counter() - start,
                decoupling_ratio=config.get("decoupling_ratio"),
                theta_deg=config.get("theta_deg"), q=config.get("q"), warm_start=T_guess,
                phase=phase))
            progress(f"nonlinear inverse for tf - t0 = {T:.4g} s{how} failed: "
                     f"{type(err).__name__} ({attempts[-1].runtime_s:.1f} s)")
            return None

    res = attempt(duration)
    if res is not None:
        return res, duration, attempts
    hi, best = None, None
    T = duration
    while T < max_duration:
        T = min(T * growth, max_duration)
        r = attempt(T)
        if r is not None:
            hi, best = T, r
            break
    if best is None:
        return None, None, attempts
    # continuation in the duration, downward, each move from the shortest converged one
    lo = None
    for _ in range(max_steps):
        T = hi * step_factor
        if T < min_duration:
            break
        r = attempt(T, best, hi, "step")
        if r is None:
            lo = T
            break
        hi, best = T, r
    if lo is None:
        return best, hi, attempts
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        r = attempt(mid, best, hi, "bisect")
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
    inverse (the margin to the loss of relative degree).

    Parameters
    ----------
    robot : SpaceRobotParams
        The robot.
    times : (N,) array_like
        Sample times [s]; ``t_a = times[0]``.
    r : (6, N) array_like
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, m] at ``times``.

    Returns
    -------
    ratio, time : float
        The smallest ratio of smallest singular values of the decoupling matrix
        (:func:`~drake_stableinv.robots.space_robot.DecouplingMatrix`) and its time [s].
    """
    sig = _SigmaMin(robot, r)
    k = int(np.argmin(sig))
    return float(sig[k] / sig[0]), float(times[k])


def DesiredJointTrajectory(robot: SpaceRobotParams, result, num_samples: int | None = None):
    """``[theta_d; thetadot_d]`` (4) and ``[r_d; rdot_d]`` (12) from an inverse in tip
    coordinates, as cubic-Hermite ``PiecewisePolynomial`` on the inverse's window.

    Parameters
    ----------
    robot : SpaceRobotParams
        The robot.
    result : StableInverseResult
        An inverse from :func:`NonlinearInverse` (state ``[y, q, ydot, qdot]``).
    num_samples : int, optional
        Samples on the window (default: a spacing of at most 0.01 s, at least 2001).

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
    integral of ``vdot = J_v(r) rdot``, trapezoid rule on ``times``).

    Parameters
    ----------
    robot : SpaceRobotParams
        The robot.
    times : (N,) array_like
        Sample times [s].
    r, rdot : (6, N) array_like
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, m] and rates
        [rad/s, m/s] at ``times``.
    pose0 : (3,) tuple
        The pose at ``times[0]`` [m, m, rad].

    Returns
    -------
    (3, N) ndarray
        World-frame ``(x0, y0, theta0)`` [m, m, rad].
    """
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


def VerifyInverse(robot: SpaceRobotParams, result, reference, max_samples: int = 300) -> dict:
    """Replay the inverse through the reduced model and the full plant, independently of the
    tip-coordinate chart it was computed in.

    At the collocation nodes (breaks of the reference excluded), ``(r_d, rdot_d, rdd_d)`` are
    recovered from the inverse's tip coordinates and its exact node rates, and checked against

    - the zero-momentum model: ``rdd = ReducedForwardDynamics(r_d, rdot_d, u_d)``;
    - the full 18-state plant at zero momentum (spacecraft on its planned path):
      ``ForwardDynamics(psi_d, psidot_d, u_d)[3:]`` (and that it conserves the momentum);
    - the output: ``TipPosition(r_d) = y_d``.

    Parameters
    ----------
    robot : SpaceRobotParams
    result : StableInverseResult
        An inverse from :func:`NonlinearInverse` (tip coordinates).
    reference : Reference
        Its tip trajectory [m].
    max_samples : int
        Nodes checked (evenly spread).

    Returns
    -------
    dict
        ``reduced_model_residual``, ``full_plant_residual`` (max ``|rdd - rdd_d|`` relative to
        ``max |rdd_d|``), ``output_residual_m`` (max ``|y - y_d|`` [m]), ``momentum_rate``
        (max ``|M[:3] psidd + H[:3]|`` [N, N m]: zero when the plant keeps zero momentum),
        ``num_samples``.
    """
    times = np.asarray(result.times, dtype=float)
    breaks = np.concatenate([[reference.t0, reference.tf], np.asarray(reference.breaks())])
    keep = np.ones(times.size, bool)
    keep[[0, -1]] = False
    for b in breaks:
        keep &= np.abs(times - b) > 1e-9 * max(1.0, abs(b))
    idx = np.nonzero(keep)[0]
    idx = idx[np.unique(np.linspace(0, idx.size - 1, min(idx.size, max_samples)).astype(int))]
    t = times[idx]
    X = result.x_samples[:, idx]
    U = result.u_samples[:, idx]
    Xd = np.column_stack([result.x_d.EvalDerivative(tk, 1).ravel() for tk in t])
    r, rd = ReducedFromTipCoordinates(robot, X[:6], X[6:])
    J = TipJacobian(robot, r)
    qdd = Xd[8:]
    a = Xd[6:8] - np.einsum("ijK,jK->iK", J[:, 2:], qdd) - TipVelocityProduct(robot, r, rd)
    thdd = np.linalg.solve(np.moveaxis(J[:, :2], -1, 0), a.T[:, :, None])[:, :, 0].T
    rdd = np.vstack([thdd, qdd])
    scale = max(float(np.abs(rdd).max()), 1e-300)
    # the spacecraft on its planned (zero-momentum) path through all nodes of the inverse
    r_all, rd_all = ReducedFromTipCoordinates(robot, result.x_samples[:6], result.x_samples[6:])
    pose = PlannedSpacecraftMotion(robot, times, r_all, rd_all)[:, idx]
    red, full, mom = 0.0, 0.0, 0.0
    for k in range(t.size):
        rdd_red = ReducedForwardDynamics(robot, r[:, k], rd[:, k], U[:, k])
        red = max(red, float(np.abs(rdd_red - rdd[:, k]).max()))
        psi, psid = FullStateFromReduced(robot, r[:, k], rd[:, k], pose[:, k])
        psidd = ForwardDynamics(robot, psi, psid, U[:, k])
        full = max(full, float(np.abs(psidd[3:] - rdd[:, k]).max()))
        M, H = InertialTerms(robot, psi, psid)
        mom = max(mom, float(np.abs(M[:3] @ psidd + H[:3]).max()))
    y_res = float(np.abs(TipPosition(robot, r) - reference.value(t)).max())
    return {"reduced_model_residual": red / scale, "full_plant_residual": full / scale,
            "output_residual_m": y_res, "momentum_rate": mom, "num_samples": int(t.size)}


def ReplayOpenLoop(robot: SpaceRobotParams, result, reference, *, num_windows: int = 5,
                   horizon: float = 1.0, accuracy: float = 1e-8) -> dict:
    """Open-loop replay of the feedforward through the zero-momentum model (:class:`
    ZeroMomentumPlant`, the reduced model in the joint coordinates, not the chart of the inverse).

    From ``(r_d, rdot_d)`` at ``num_windows`` start times spread over ``[t0, tf]`` the model is
    driven by ``u_d`` alone for ``horizon`` seconds; the tip must follow ``y_d``.  (Longer
    horizons are not meaningful: the zero dynamics is unstable, and any error grows at its rate.)

    Parameters
    ----------
    robot : SpaceRobotParams
    result : StableInverseResult
        An inverse from :func:`NonlinearInverse`.
    reference : Reference
        Its tip trajectory [m].
    num_windows : int
        Number of replay windows.
    horizon : float
        Length of each window [s].
    accuracy : float
        Target accuracy of the integrator.

    Returns
    -------
    dict
        ``max_error_m`` (max over the windows of ``max |y - y_d|`` [m]), ``horizon_s``,
        ``starts`` [s].
    """
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", ZeroMomentumPlant(robot))
    src = builder.AddNamedSystem("u_d", TrajectorySource(result.u_d))
    builder.Connect(src.get_output_port(), plant.GetInputPort("u"))
    log = LogVectorOutput(plant.GetOutputPort("y"), builder, 0.01)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.get_mutable_integrator().set_target_accuracy(accuracy)
    ctx = sim.get_mutable_context()
    pctx = plant.GetMyMutableContextFromRoot(ctx)
    starts = np.linspace(reference.t0, reference.tf - horizon, num_windows)
    worst = 0.0
    for t_s in starts:
        x = result.x_d.value(t_s).ravel()
        r, rd = ReducedFromTipCoordinates(robot, x[:6], x[6:])
        ctx.SetTime(float(t_s))
        pctx.SetContinuousState(np.concatenate([r, rd]))
        log.FindMutableLog(ctx).Clear()
        sim.Initialize()
        sim.AdvanceTo(float(t_s + horizon))
        data = log.FindLog(ctx)
        worst = max(worst, float(np.abs(data.data() - reference.value(data.sample_times())).max()))
    return {"max_error_m": worst, "horizon_s": float(horizon),
            "starts": [float(t) for t in starts]}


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
    log_period : float
        Sampling period of the loggers [s].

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


#: Target accuracy of the tracking simulations (Drake's RK3 error control).  1e-5 gives the same
#: tip errors as 1e-7 to 3 digits (1.5196e-5 vs 1.5199e-5 m for the 20 s move) 6 times faster.
TRACKING_ACCURACY = 1e-5


def SimulateTracking(robot: SpaceRobotParams, u_d, joint_d, gains: SpaceRobotGains, *,
                     start_time: float, end_time: float, theta_start,
                     accuracy: float = TRACKING_ACCURACY, log_period: float = 0.01):
    """Simulate the full plant from rest (spacecraft at pose 0, undeformed arm at
    ``theta_start``) under the joint PD law; returns ``(times, y, x, u, runtime_s)``.

    Parameters
    ----------
    robot : SpaceRobotParams
        The robot.
    u_d : Trajectory (2 rows) or None
        Feedforward [N m] (None: PD alone).
    joint_d : Trajectory (4 rows)
        ``[theta_d; thetadot_d]`` [rad, rad/s].
    gains : SpaceRobotGains
    start_time, end_time : float
        Simulated interval [s].
    theta_start : (2,) array_like
        Initial joint angles [rad].
    accuracy : float
        Target accuracy of the integrator.
    log_period : float
        Sampling period of the logs [s].

    Returns
    -------
    times : (N,) ndarray
        [s].
    y : (2, N) ndarray
        Tip in the body frame [m].
    x : (18, N) ndarray
        ``[psi, psidot]``.
    u : (2, N) ndarray
        Applied torques [N m].
    runtime_s : float
        Wall time of the simulation [s].
    """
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
    attempts : list of InverseAttempt
    tracking, baseline : dict or None
        Tracking results with feedforward + PD and with PD alone.
    sim : dict or None
        The simulated signals (times, tip, state, torques; planned spacecraft motion).
    decoupling : dict or None
        ``min_ratio`` and ``time`` of :func:`DecouplingAlongInverse`.
    verification : dict or None
        :func:`VerifyInverse` plus ``open_loop_replay`` (:func:`ReplayOpenLoop`).
    inverse_options : dict
        The options of the nonlinear inverse used.
    min_feasible_bracket : list or None
        ``[longest failed duration below min_feasible, min_feasible]`` [s] (warm-started
        failures only, when there are any).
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


def PlanningReport(exp: SpaceRobotExperiment) -> dict:
    """The report's ``planning`` object.

    Parameters
    ----------
    exp : SpaceRobotExperiment

    Returns
    -------
    dict
        Solver, status, the optimum's cost terms, norms, maxima and residuals, run time, the
        thesis's ``p*`` and the sinusoid on the same model, Table 7.1 and the modelling choices.
    """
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
    """Plan, invert and track (see the module docstring).

    Parameters
    ----------
    params : SpaceRobotExperimentParams, optional
        Robot and linearization point (default: the thesis's).
    solver : {"snopt", "ipopt"}
        Planning solver.
    num_terms : int
        Number ``n`` of terms of (7.35).
    plan_only : bool
        Stop after planning.
    reference_spec : dict, optional
        ``{"profile": "thesis"}`` (default; the planned move, only ``t0`` may be given) or a
        profile of :data:`drake_stableinv.trajectories.PROFILES` with optional ``t0``, ``tf``,
        ``y0``, ``yf`` (default: the planned duration and the thesis's end points).
    gains : SpaceRobotGains, optional
        Joint PD gains (default 50, 50).
    start_time : float, optional
        Start of the simulations [s] (default: the start of the inverse's window).
    progress : callable(str), optional
        Receives progress lines.
    inverse_options : dict, optional
        Options of the nonlinear inverse (default :data:`INVERSE_OPTIONS`).

    Returns
    -------
    SpaceRobotExperiment

    Raises
    ------
    ValueError
        Unknown reference keys or profile, or keys other than ``t0`` with the thesis profile.
    SolverUnavailableError
        The planning solver is not available.
    """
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
    exp.inverse_options = dict(opts)
    if profile == "thesis":
        res, T_used, attempts = InverseWithDurationContinuation(
            robot, problem, plan.p, plan.tf_minus_t0, progress=progress,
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
        if res is not None:
            exp.inverse = res
            exp.inverse_reference = problem.Reference(robot, T_used, plan.p)
            if not attempts[0].ok and "time_step" in opts:
                # the shortest move is under-resolved by the search's step (peak u_d of the
                # 16.97 s move: 49.5 N m at 0.1 s, 62.0 at 0.05 s): solve it again at half the
                # step, warm-started from the search's inverse
                fine = dict(opts, time_step=0.5 * opts["time_step"])
                progress(f"refining the inverse of tf - t0 = {T_used:.4g} s with time_step = "
                         f"{fine['time_step']:g} s (warm start)")
                try:
                    exp.inverse = NonlinearInverse(robot, exp.inverse_reference,
                                                   initial_guess=res, **fine)
                    exp.inverse_options = dict(fine)
                except StableInversionError as err:
                    progress(f"refinement failed ({type(err).__name__}); keeping the inverse "
                             f"with time_step = {opts['time_step']:g} s")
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
    progress("verifying the inverse on the reduced model and the full plant")
    exp.verification = VerifyInverse(robot, res, ref)
    exp.verification["open_loop_replay"] = ReplayOpenLoop(robot, res, ref)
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
        "momentum_drift": _MomentumDrift(robot, x),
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
        "momentum_drift": _MomentumDrift(robot, xb),
        "runtime_s": float(rtb),
    }
    return exp


def _MomentumDrift(robot, x):
    """Max over the logged samples of the change of ``(P_x, P_y, L)`` [kg m/s, kg m^2/s]."""
    h0 = Momentum(robot, x[:9, 0], x[9:, 0])
    return max(float(np.abs(Momentum(robot, x[:9, k], x[9:, k]) - h0).max())
               for k in range(0, x.shape[1], max(1, x.shape[1] // 2000)))


def _ConstraintCheck(problem: PlanningProblem, res) -> dict:
    """(7.33)-(7.34) on the nonlinear inverse: ``|u_d| <= eps_u``, ``|q_d| <= eps_q``."""
    mu = np.abs(res.u_samples).max(axis=1)
    mq = np.abs(res.x_samples[2:6]).max(axis=1)
    viol = [f"max |u{i + 1}| = {v:.4g} > {e:g}" for i, (v, e) in enumerate(
        zip(mu, problem.eps_u, strict=True)) if v > e]
    names = ("q11", "q12", "q21", "q22")
    viol += [f"max |{n}| = {v:.4g} > {e:g}" for n, v, e in zip(names, mq, problem.eps_q,
                                                                 strict=True) if v > e]
    return {"satisfied": not viol, "violations": viol}


def _Pairs(ev):
    ev = np.sort_complex(np.asarray(ev, dtype=complex))
    return [[float(v.real), float(v.imag)] for v in ev]


def MakeReport(exp: SpaceRobotExperiment) -> dict:
    """The report of DESIGN.md section 3 plus ``planning``.

    Parameters
    ----------
    exp : SpaceRobotExperiment

    Returns
    -------
    dict
        ``robot``, ``parameters``, ``reference``, ``model``, the zero-dynamics, open- and
        closed-loop eigenvalues of the linearization at the initial configuration, ``planning``
        (:func:`PlanningReport`); unless ``plan_only``, ``inverse`` and, after a simulation,
        ``tracking`` and ``baseline``.
    """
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
        first = exp.attempts[0] if exp.attempts else None
        inv["planned_tf_minus_t0"] = first.tf_minus_t0 if first else None
        inv["error_kind"] = first.kind if first else None
        if first is not None and first.kind == "RelativeDegreeError":
            inv["relative_degree_lost"] = {"time": first.time, "theta_deg": first.theta_deg,
                                           "q": first.q,
                                           "decoupling_ratio": first.decoupling_ratio}
        inv["min_feasible_tf_minus_t0"] = exp.min_feasible
        inv["min_feasible_bracket"] = exp.min_feasible_bracket
        inv["min_feasible_search"] = (
            "durations grown by 1.5 from the planned one, each solved from scratch (amplitude "
            "continuation), until an inverse exists; then continued downward with warm starts "
            "(initial_guess: the inverse of the shortest converged move, time-scaled) in steps "
            "of 0.95 and bisected between the first warm failure and the last success")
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
            "model": f"exact zero-momentum reduction in tip coordinates, output "
                     f"{'(7.16)-(7.17)' if robot.output == 'thesis' else 'exact tip point'}",
            "options": dict(exp.inverse_options),
            "max_abs_q": np.abs(res.x_samples[2:6]).max(axis=1).tolist(),
            "planning_constraints": _ConstraintCheck(exp.problem, res),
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


# --------------------------------------------------------------------------------------------
# Figures (7.2-7.5)
# --------------------------------------------------------------------------------------------


def PlotExperiment(exp: SpaceRobotExperiment, path: str):
    """Figures 7.2-7.5 analogs in one PNG: planned motion (rigid) snapshots, the planned tip
    trajectory, ``u_d`` of the inverse, planned vs simulated tip.

    Parameters
    ----------
    exp : SpaceRobotExperiment
        A run with a planned reference.
    path : str
        The PNG file to write.
    """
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
    ax.set_title("Fig. 7.2: planned motion, positions 1-5\n(rigid arm, spacecraft fixed)", fontsize=10)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax = axes[0, 1]
    t = np.linspace(ref.t0 - 2, ref.tf + 2, 800)
    yv = ref.value(t)
    ax.plot(t, yv[0], label="y1 (planned)")
    ax.plot(t, yv[1], label="y2 (planned)")
    ax.set_title(f"Fig. 7.3: planned tip trajectory (7.35), tf - t0 = {T:.3f} s", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tip position y (body frame) [m]")
    ax.legend()
    ax = axes[1, 0]
    if exp.inverse is not None:
        tt = np.linspace(*exp.inverse.window, 2000)
        ud = np.column_stack([exp.inverse.u_d.value(x).ravel() for x in tt])
        ax.plot(tt, ud[0], label="u_d,1 (nonlinear)")
        ax.plot(tt, ud[1], label="u_d,2 (nonlinear)")
    t = ref.t0 + np.linspace(exp.model.pre_offsets.min(), T + exp.model.post_offsets.max(), 1500)
    S = exp.model.Signals(t - exp.problem.t0, T)
    lin = np.einsum("iKk,k->iK", S, exp.plan.p.reshape(-1))
    ax.plot(t, lin[0], "--", label="u_d,1 (linear, planning)")
    ax.plot(t, lin[1], "--", label="u_d,2 (linear, planning)")
    ax.set_title("Fig. 7.4: u_d; nonlinear (exact model) of the inverted move,\n"
                 f"linear (planning model) of the planned {T:.3f} s move", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("joint torque u_d [N m]")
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
        ax.set_title(f"Fig. 7.5: y_d and simulated tip (free-floating plant)\n{label}, "
                     f"tf - t0 = {Ti:.3f} s", fontsize=10)
    else:
        ax.set_title("Fig. 7.5: planned and simulated tip", fontsize=10)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("tip position y (body frame) [m]")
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
    """Add ``--solver``, ``--terms``, ``--plan-only`` to the ``run`` parser (once).

    Also the Meshcat options (:func:`~drake_stableinv.visualization.AddMeshcatArguments`).

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The ``run`` subcommand's parser; flags it already has are not added again.
    """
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

