"""Error analysis of thesis Sec. 4.2.

- Truncation (Theorem 6, (4.26)-(4.27)): the plant starts at rest at ``t0 - T`` with ``u_d``
  truncated before it, so ``x_e(t0 - T) = -x_d(t0 - T) ~ exp(-beta T)``; the error dynamics being
  exponentially stable, ``max |y - y_d| ~ exp(-beta T)`` with ``beta`` the slowest unstable rate
  ``min Re(lambda_u)`` of the zero dynamics (the decay rate of ``x_d`` backward in time):
  :func:`TruncationErrorScan`.
- Computing error (Theorem 7, (4.28)): with ``u_hat_d = u_d + delta p(t)`` the error is ultimately
  bounded proportionally to ``delta`` (slope 1 in log-log): :func:`FeedforwardPerturbationScan`.
"""

from dataclasses import dataclass

import numpy as np

from drake_stableinv.control.approaches import CloneSystem, MakeApproachIIDiagram
from drake_stableinv.control.robust import MatchedUncertainty
from drake_stableinv.simulation import MaxTrackingError, SimulateDiagram

__all__ = [
    "ErrorScan",
    "FitExponentialRate",
    "FitPowerLaw",
    "TruncationErrorScan",
    "FeedforwardPerturbationScan",
]


@dataclass
class ErrorScan:
    """Tracking error against a scanned quantity, and the fitted and predicted rates.

    Attributes
    ----------
    values : (k,) ndarray
        The scanned quantity (truncation time ``T`` [s], or perturbation amplitude ``delta``).
    max_error : (k, p) ndarray
        Per-output ``max |y - y_d|`` on the grid.
    fitted_rate : float
        ``-d ln(max_i error) / dT`` (truncation) or ``d ln(error) / d ln(delta)`` (perturbation),
        least squares.
    predicted_rate : float
        ``min Re(lambda_u)`` of the zero dynamics, or 1.
    """

    values: np.ndarray
    max_error: np.ndarray
    fitted_rate: float
    predicted_rate: float

    @property
    def relative_deviation(self) -> float:
        """``|fitted / predicted - 1|``."""
        return abs(self.fitted_rate / self.predicted_rate - 1.0)


def FitExponentialRate(T, error) -> float:
    """``beta`` of the least-squares fit ``ln error = a - beta T``.

    Parameters
    ----------
    T : (k,) array_like
        Truncation times [s], ``k >= 2``.
    error : (k,) array_like
        Positive errors.

    Returns
    -------
    float
        [1/s].
    """
    T = np.asarray(T, dtype=float)
    e = np.asarray(error, dtype=float)
    if T.size < 2 or np.any(e <= 0):
        raise ValueError("need at least two positive errors")
    return float(-np.polyfit(T, np.log(e), 1)[0])


def FitPowerLaw(delta, error) -> float:
    """``k`` of the least-squares fit ``ln error = a + k ln delta``.

    Parameters
    ----------
    delta : (k,) array_like
        Positive amplitudes, ``k >= 2``.
    error : (k,) array_like
        Positive errors.

    Returns
    -------
    float
    """
    d = np.asarray(delta, dtype=float)
    e = np.asarray(error, dtype=float)
    if d.size < 2 or np.any(e <= 0) or np.any(d <= 0):
        raise ValueError("need at least two positive amplitudes and errors")
    return float(np.polyfit(np.log(d), np.log(e), 1)[0])


def TruncationErrorScan(plant, feedback, inverse, truncation_times, *, rest_state,
                        end_time: float | None = None, integrator: str = "runge_kutta3",
                        accuracy: float = 1e-9, log_period: float = 1e-3, output_port=None,
                        state_port: str = "state") -> ErrorScan:
    """Tracking error of Approach II against the truncation time ``T`` (Theorem 6, (4.26)).

    For each ``T`` the plant starts at rest (``rest_state``) at ``t0 - T`` with the feedforward
    truncated before it; ``max |y - y_d|`` from ``t0 - T`` to ``end_time`` (before ``t0 - T``
    the plant rests and ``y_d = y0``: no error).

    Parameters
    ----------
    plant : System
        Cloned for every simulation.
    feedback : PdGains, (m, n) array_like, System or callable
        ``gamma``.
    inverse : StableInverseResult
        Of the plant; its window must start before ``t0 - max(T)``.
    truncation_times : (k,) array_like
        ``T`` [s].
    rest_state : (n,) array_like
        The start equilibrium.
    end_time : float, optional
        Default ``tf + 1 s``.
    integrator : str
        Error-controlled scheme of ``pydrake.systems.analysis.GetIntegrationSchemes()``.
    accuracy : float
        Integrator accuracy.
    log_period : float
        Logger period [s] (the error grid).
    output_port : int, str or None
        The plant's output (default as
        :func:`~drake_stableinv.inversion.analysis.SelectPorts`).
    state_port : str
        The plant's full-state output port read by ``gamma``.

    Returns
    -------
    ErrorScan
        ``fitted_rate`` from the worst output's error; ``predicted_rate =
        inverse.zero_dynamics.slowest_unstable_rate``.
    """
    ref = inverse.reference
    T = np.asarray(truncation_times, dtype=float)
    if np.any(ref.t0 - T < inverse.window[0]):
        raise ValueError(f"t0 - T = {ref.t0 - T.max():g} s is before the inverse's window "
                         f"{inverse.window}")
    end = ref.tf + 1.0 if end_time is None else float(end_time)
    loop = {"end": end, "integrator": integrator, "accuracy": accuracy, "log_period": log_period,
            "output_port": output_port, "state_port": state_port}
    E = np.array([_MaxError(plant, feedback, inverse, start=ref.t0 - Tk,
                            initial_state=rest_state, **loop) for Tk in T])
    return ErrorScan(values=T, max_error=E, fitted_rate=FitExponentialRate(T, E.max(axis=1)),
                     predicted_rate=float(inverse.zero_dynamics.slowest_unstable_rate))


def FeedforwardPerturbationScan(plant, feedback, inverse, amplitudes, perturbation, *,
                                start_time: float, initial_state, end_time: float | None = None,
                                integrator: str = "runge_kutta3", accuracy: float = 1e-9,
                                log_period: float = 1e-3, output_port=None,
                                state_port: str = "state") -> ErrorScan:
    """Tracking error against a perturbation ``u_hat_d = u_d + delta p(t)`` of the feedforward
    (Theorem 7, (4.28)): the error is bounded proportionally to ``delta``.

    Parameters
    ----------
    plant, feedback, inverse
        As :func:`TruncationErrorScan`.
    amplitudes : (k,) array_like
        ``delta`` [input units].
    perturbation : callable
        ``p(t) -> (m,)``, ``|p| <= 1``.
    start_time : float
        [s].
    initial_state : (n,) array_like
        E.g. ``x_d(start_time)`` (then the unperturbed error is only the inverse's accuracy).
    end_time, integrator, accuracy, log_period, output_port, state_port
        As :func:`TruncationErrorScan`.

    Returns
    -------
    ErrorScan
        ``fitted_rate`` is the log-log slope of the worst output's error; predicted 1.
    """
    ref = inverse.reference
    end = ref.tf + 1.0 if end_time is None else float(end_time)
    amps = np.asarray(amplitudes, dtype=float)
    n = np.asarray(initial_state).size
    errors = []
    for delta in amps:
        def d(t, delta=float(delta)):
            return delta * np.asarray(perturbation(t), dtype=float)

        errors.append(_MaxError(plant, feedback, inverse, start=start_time, end=end,
                                initial_state=initial_state, integrator=integrator,
                                accuracy=accuracy, log_period=log_period, output_port=output_port,
                                state_port=state_port,
                                uncertainty=MatchedUncertainty.InputDisturbance(n, d)))
    E = np.array(errors)
    fit = FitPowerLaw(amps, E.max(axis=1)) if amps.size >= 2 else float("nan")
    return ErrorScan(values=amps, max_error=E, fitted_rate=fit, predicted_rate=1.0)


def _MaxError(plant, feedback, inverse, *, start, end, initial_state, integrator, accuracy,
              log_period, output_port, state_port, uncertainty=None):
    """Per-output ``max |y - y_d|`` of Approach II on a clone of ``plant`` from ``start``."""
    td = MakeApproachIIDiagram(CloneSystem(plant, "plant"), feedback, inverse,
                               output_port=output_port, state_port=state_port,
                               log_period=log_period, uncertainty=uncertainty)
    log = SimulateDiagram(td.diagram, td.loggers, start_time=start, end_time=end,
                          initial_state=initial_state, integrator=integrator, accuracy=accuracy,
                          grid_anchor="start")
    return MaxTrackingError(log.times, log.data["y"], inverse.reference, start)
