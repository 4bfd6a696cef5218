"""Exceptions raised by drake-stableinv.

Every failure of the inversion itself is a :class:`StableInversionError`; bad arguments (ports,
sizes, non-finite values) are :class:`ValueError` with a message naming the argument.
"""

__all__ = [
    "StableInversionError",
    "NotHyperbolicError",
    "RelativeDegreeError",
    "PreviewWindowError",
    "ConvergenceError",
    "SolverUnavailableError",
    "ReferenceSmoothnessError",
    "CoordinateChartError",
    "AccuracyError",
    "TimeVaryingSystemError",
    "EffortLimitError",
    "SimulationError",
]


class StableInversionError(RuntimeError):
    """Base class of all errors of the stable-inversion algorithms."""


class NotHyperbolicError(StableInversionError):
    """The zero dynamics has eigenvalues on (or numerically at) the imaginary axis.

    Parameters
    ----------
    message : str
        What failed and what to do (shown to the user).
    eigenvalues : (k,) array_like of complex
        The offending eigenvalues [1/s].

    Attributes
    ----------
    eigenvalues : (k,) complex ndarray
        The offending eigenvalues.
    """

    def __init__(self, message, eigenvalues=()):
        super().__init__(message)
        self.eigenvalues = eigenvalues


class RelativeDegreeError(StableInversionError):
    """The vector relative degree is not defined (decoupling matrix singular, an output that no
    input reaches, a direct feedthrough), at the start or somewhere along the iterate.

    Parameters
    ----------
    message : str
        What failed and what to do.
    time : float, optional
        Time [s] at which the relative degree was lost, if along a trajectory.
    state : ndarray, optional
        State at that time.

    Attributes
    ----------
    time : float or None
        Time [s] at which the relative degree was lost, if along a trajectory.
    state : ndarray or None
        State at that time.
    """

    def __init__(self, message, time=None, state=None):
        super().__init__(message)
        self.time = time
        self.state = state


class PreviewWindowError(StableInversionError):
    """The inverse has not decayed to the tolerance at a window end.

    Parameters
    ----------
    message : str
        What failed and what to do.
    needed_window : (float, float), optional
        A window ``(t_a, t_b)`` [s] that is long enough.

    Attributes
    ----------
    needed_window : tuple of float
        A window ``(t_a, t_b)`` [s] that is long enough.
    """

    def __init__(self, message, needed_window=None):
        super().__init__(message)
        self.needed_window = needed_window


class ConvergenceError(StableInversionError):
    """An iteration did not converge (or diverged).

    Parameters
    ----------
    message : str
        What failed and what to do.
    history : sequence of float
        The convergence measure of each iteration.
    time : float, optional
        Time [s] where a divergence was detected, if along a trajectory.
    state : ndarray, optional
        State at that time.

    Attributes
    ----------
    history : list of float
        The convergence measure of each iteration.
    time : float or None
    state : ndarray or None
    """

    def __init__(self, message, history=(), time=None, state=None):
        super().__init__(message)
        self.history = list(history)
        self.time = time
        self.state = state


class SolverUnavailableError(StableInversionError):
    """A requested optimization solver (SNOPT, IPOPT) is not available in this Drake build."""


class ReferenceSmoothnessError(StableInversionError, ValueError):
    """The reference ``y_d`` cannot be tracked exactly: one of its derivatives of order below the
    relative degree jumps at a break (or does not vanish at an end of the move).

    Also a ``ValueError``: it is a fault of the argument ``y_d``.

    Parameters
    ----------
    message : str
        What failed and what to do.
    time : float
        The break [s].
    order : int
        The order ``k`` of the derivative ``y_d^(k)`` that jumps.
    jump : float
        ``max |y_d^(k)(t+) - y_d^(k)(t-)|`` over the outputs (units of ``y`` / s^k).

    Attributes
    ----------
    time : float
    order : int
    jump : float
    """

    def __init__(self, message, time=None, order=None, jump=None):
        super().__init__(message)
        self.time = time
        self.order = order
        self.jump = jump


class CoordinateChartError(StableInversionError):
    """The normal-form coordinates ``(xi, z)`` of a nonlinear output do not parameterize the state
    along the move: the map ``x = X(xi, z)`` is not a local diffeomorphism (or has no solution)
    there.

    Parameters
    ----------
    message : str
        What failed and what to do.
    time : float, optional
        Time [s] of the first such point.
    state : ndarray, optional
        The state there (the last one found).

    Attributes
    ----------
    time : float or None
    state : ndarray or None
    """

    def __init__(self, message, time=None, state=None):
        super().__init__(message)
        self.time = time
        self.state = state


class AccuracyError(StableInversionError):
    """The a-posteriori error estimate of an inverse exceeds what its tolerance promises
    (:mod:`drake_stableinv.inversion.verification`).

    Parameters
    ----------
    message : str
        What failed and what to do.
    error_estimate : float
        The estimate (dimensionless, relative).
    bound : float
        The largest estimate the tolerance allows.
    time : float, optional
        Middle [s] of the worst step.
    time_step : float, optional
        A time step [s] that would meet the bound (None when no step would).

    Attributes
    ----------
    error_estimate, bound : float
    time : float or None
    time_step : float or None
    """

    def __init__(self, message, error_estimate=None, bound=None, time=None, time_step=None):
        super().__init__(message)
        self.error_estimate = error_estimate
        self.bound = bound
        self.time = time
        self.time_step = time_step


class TimeVaryingSystemError(StableInversionError, ValueError):
    """The system reads the time: at the same state and input its dynamics or output change with
    the context's time (a ``Sine`` or ``TrajectorySource`` inside a Diagram, a ``LeafSystem``
    using ``context.get_time()``).  Stable inversion is for time-invariant systems; the inverse
    of the system frozen at the start time would track exactly, and wrongly.  The message says
    what changed between which times, and what to do.
    """


class EffortLimitError(StableInversionError, ValueError):
    """The inverse needs more input than an actuator of the ``MultibodyPlant`` can give (its
    effort limit, e.g. a URDF's ``<limit effort="...">``): the continuous plant clamps its input
    there, so no input tracks ``y_d`` exactly.  The message names the actuator, the input it
    needs and when, its limit, and what to do.
    """


class SimulationError(RuntimeError):
    """A Drake simulation failed (the integrator gave up), with the time it reached.

    Parameters
    ----------
    message : str
        What failed, where, and what to try.
    time : float, optional
        Simulated time [s] reached when it failed.

    Attributes
    ----------
    time : float or None
    """

    def __init__(self, message, time=None):
        super().__init__(message)
        self.time = time
