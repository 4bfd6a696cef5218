"""Stable inversion is for time-invariant systems: a check that the system does not read the time.

The inverses treat ``xdot = f(x) + g(x) u``, ``y = h(x)`` (or the discrete ``x+ = f(x, u)``) as
functions of the state and the input only: every evaluation works on a context whose time is that
of the context given.  A system that reads the clock (a ``Sine`` or ``TrajectorySource`` feeding
an input inside a Diagram, a ``LeafSystem`` using ``context.get_time()``) would be inverted as if
frozen at that time, and the result would check itself against that frozen system: exact, and
wrong for the Diagram the user simulates.  :func:`CheckTimeInvariant` evaluates the system at the
same state and input at a few other times and refuses one whose dynamics or output change.
"""

import numpy as np

from drake_stableinv.exceptions import TimeVaryingSystemError

__all__ = ["CheckTimeInvariant"]

#: Time offsets [s] of the probes (irrational, so that no periodic source repeats on all of them).
_OFFSETS = (0.6180339887498949, -1.4142135623730951, 2.718281828459045)
#: Relative size of the state and input perturbation of the second probe point (a time-varying
#: coefficient of ``x - x_eq`` does not show at the equilibrium itself).
_PERTURBATION = 1e-3
#: Relative change that counts as a dependence on time.
_TOLERANCE = 1e-10


def CheckTimeInvariant(system, context, u_port, y_port, *, discrete=False):
    """Raise :class:`TimeVaryingSystemError` if ``system`` at ``context`` reads the time.

    Parameters
    ----------
    system : System
    context : Context
        A context of ``system`` with every input it needs fixed (not modified: a clone is
        probed).
    u_port, y_port : InputPort, OutputPort
        The inversion input and output.
    discrete : bool
        Probe the unique periodic discrete update (discrete state) instead of the time
        derivatives.

    Raises
    ------
    TimeVaryingSystemError
        At the context's state and input, or at a state and input ``1e-3`` (relative) from
        them, the dynamics or the output at the times ``t + 0.618``, ``t - 1.414``, ``t + 2.718``
        [s] differ from those at the context's time ``t`` by more than ``1e-10`` relative.  A
        system that cannot be evaluated at the perturbed point is probed at the context's point
        only.
    """
    probe = context.Clone()
    t0 = float(context.get_time())
    if discrete:
        x0 = np.concatenate([context.get_discrete_state(i).get_value()
                             for i in range(context.num_discrete_state_groups())])
    else:
        x0 = context.get_continuous_state_vector().CopyToVector()
    u0 = np.asarray(u_port.Eval(context), dtype=float).copy()
    rng = np.random.default_rng(20261220)
    points = [(x0, u0), (x0 + _PERTURBATION * (1.0 + np.abs(x0)) * rng.standard_normal(x0.size),
                        u0 + _PERTURBATION * (1.0 + np.abs(u0)) * rng.standard_normal(u0.size))]

    def values(t, x, u):
        probe.SetTime(t)
        u_port.FixValue(probe, u)  # a fresh value (never edited in place: Drake caches on it)
        if discrete:
            _SetDiscrete(probe, x)
            f = system.EvalUniquePeriodicDiscreteUpdate(probe)
            f = np.concatenate([f.get_vector(i).CopyToVector() for i in range(f.num_groups())])
        else:
            probe.get_mutable_continuous_state_vector().SetFromVector(x)
            f = system.EvalTimeDerivatives(probe).CopyToVector()
        return np.asarray(f, dtype=float).copy(), np.asarray(y_port.Eval(probe), dtype=float).copy()

    for k, (x, u) in enumerate(points):
        try:
            f0, y0 = values(t0, x, u)
        except (RuntimeError, ValueError):
            if k == 0:
                raise
            continue  # the perturbed point is outside where the system can be evaluated
        for dt in _OFFSETS:
            f, y = values(t0 + dt, x, u)
            for what, a, b in (("dynamics", f0, f), ("output", y0, y)):
                if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
                    continue  # non-finite values are named by the checks of the linearization
                change = float(np.max(np.abs(a - b))) if a.size else 0.0
                if not change <= _TOLERANCE * (1.0 + float(np.max(np.abs(a), initial=0.0))):
                    raise TimeVaryingSystemError(
                        f"system {system.get_name()!r} is time-varying: its {what} at the same "
                        f"state and input changes by {change:.3g} between t = {t0:g} s and "
                        f"t = {t0 + dt:g} s. Stable inversion needs a time-invariant system "
                        "(xdot = f(x) + g(x) u, y = h(x)); a source that reads the clock inside "
                        "a Diagram (Sine, TrajectorySource, ...) should be an exported input "
                        "instead, fixed at its value at the start")
    probe.SetTime(t0)


def _SetDiscrete(context, x):
    """Set the discrete state groups of ``context`` from the stacked vector ``x``."""
    start = 0
    for i in range(context.num_discrete_state_groups()):
        group = context.get_mutable_discrete_state(i)
        size = group.size()
        group.SetFromVector(x[start : start + size])
        start += size
