"""The Chapter 6 baseline runs: computed torque (6.71) on the rigid model, and the tuning of its gains."""

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from drake_stableinv.baselines.computed_torque import (
    MakeComputedTorqueDiagram,
    MakeFeedforwardTrajectory,
)
from drake_stableinv.chapters._ch6_gains import THESIS_GAINS, _Matrix2
from drake_stableinv.chapters._ch6_tables import ClosedLoopEigenvalues
from drake_stableinv.robots.flexible_arm import FlexibleArm, FlexibleArmParams
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram

#: Integrator accuracy and logger period [s] of the Chapter 6 simulations.
ACCURACY = 1e-6
LOG_PERIOD = 5e-3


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
    x0 = np.zeros(2 * params.num_positions)
    x0[:params.num_links] = np.asarray(reference.y0, dtype=float)
    log = SimulateDiagram(diagram.diagram, diagram.loggers, start_time=start_time,
                          end_time=end_time, initial_state=x0, accuracy=accuracy)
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
