"""``ComputeStableInverse``: one entry point for every inversion method."""

import time as _time

import numpy as np
from pydrake.systems.framework import Context, System
from pydrake.systems.primitives import AffineSystem, LinearSystem

from drake_stableinv.inversion.analysis import (
    LinearizeAt,
    ReportFromLinearization,
    SelectPorts,
)
from drake_stableinv.inversion.linear import ComputeLinearStableInverse
from drake_stableinv.inversion.mechanical import IsMechanicalModel
from drake_stableinv.trajectories import AsReference

__all__ = ["ComputeStableInverse", "METHODS", "RegisterMethod"]

#: Registered inversion methods: name -> callable(system, ref, *, report, u_port, y_port, context,
#: window, tolerance, time_step, **options) returning a StableInverseResult.
METHODS = {}


def RegisterMethod(name):
    """Decorator registering a nonlinear inversion method under ``name``.

    The decorated function ``fn`` is stored as ``METHODS[name]`` (replacing a method registered
    under that name before) and returned unchanged.  :func:`ComputeStableInverse` calls it for
    ``method=name`` as ``fn(system, ref, report=..., u_port=..., y_port=..., context=...,
    window=..., tolerance=..., time_step=..., **options)``, with ``ref`` the reference as a
    :class:`~drake_stableinv.trajectories.Reference`, ``report`` the ``ZeroDynamicsReport`` of the
    linearization at ``context``, the selected ports and the caller's remaining keyword
    arguments as ``options``; ``fn`` must return a
    :class:`~drake_stableinv.inversion.result.StableInverseResult` (whose
    ``info["requested_method"]`` and ``runtime_s`` the caller then sets).

    Parameters
    ----------
    name : str
        The value of the ``method`` argument of :func:`ComputeStableInverse` that selects ``fn``
        (:mod:`drake_stableinv.inversion.nonlinear` registers ``"min_energy"`` and ``"sweep"``).
        ``"auto"`` and ``"linear"`` are resolved by :func:`ComputeStableInverse` itself, so a
        method registered under either name is never called.

    Returns
    -------
    callable
        The decorator, ``fn -> fn``.
    """

    def deco(fn):
        METHODS[name] = fn
        return fn

    return deco


def _IsLinear(system):
    return isinstance(system, LinearSystem | AffineSystem)


def ComputeStableInverse(
    system: System,
    y_d,
    *,
    context: Context | None = None,
    input_port_index=None,
    output_port_index=None,
    window=None,
    tolerance: float = 1e-8,
    method: str = "auto",
    time_step: float | None = None,
    **options,
):
    """Stable inverse ``(x_d, u_d)`` of ``system`` for the reference output ``y_d``.

    Parameters
    ----------
    system : pydrake.systems.framework.System
        A continuous-time system ``xdot = f(x) + g(x) u``, ``y = h(x)`` that converts to
        AutoDiffXd (``LinearSystem``, ``AffineSystem``, ``TemplateSystem`` plant, ``Diagram``).
    y_d : pydrake.trajectories.Trajectory or drake_stableinv.trajectories.Reference
        Reference output, a rest-to-rest move: its first derivative has compact support
        ``[t0, tf]`` (a ``Trajectory`` is held at its end values outside its time range).
    context : Context, optional
        The equilibrium the move starts from (state and input); default: zero state and input.
    input_port_index, output_port_index : int, str or None
        Ports ``u`` and ``y``; may be omitted with a single input / output port (or ports named
        ``"u"`` / ``"y"``).
    window : (t_a, t_b), optional
        Time span [s] of the inverse.  Default: ``[t0 - T_pre, tf + T_post]`` from the zero
        dynamics' preview time for ``tolerance`` (lengthened if needed).
    tolerance : float
        Relative decay of the inverse required at the window ends (and, for the iterative
        methods, the convergence tolerance).
    method : {"auto", "linear", "min_energy", "sweep"}
        ``"linear"``: exact inverse of the linearization at ``context`` (exact for LTI / affine
        systems). ``"min_energy"`` (thesis Sec. 3.2) and ``"sweep"`` (Appendix A): nonlinear.
        ``"auto"``: ``"linear"`` for ``LinearSystem`` / ``AffineSystem``, else a nonlinear method.
    time_step : float, optional
        Sample step [s].
    **options
        Method-specific options (see the method's documentation).

    Returns
    -------
    StableInverseResult

    Raises
    ------
    NotHyperbolicError
        The zero dynamics has eigenvalues on the imaginary axis.
    RelativeDegreeError
        The vector relative degree is not defined.
    PreviewWindowError
        A user-given window is too short for the tolerance.
    ConvergenceError
        A nonlinear iteration did not converge.
    ValueError
        Bad ports, sizes, non-finite values, a reference not at rest at its ends.
    """
    start = _time.perf_counter()
    u_port, y_port = SelectPorts(system, input_port_index, output_port_index)
    ref = AsReference(y_d)
    if ref.num_outputs != y_port.size():
        raise ValueError(
            f"y_d has {ref.num_outputs} components but output port {y_port.get_name()!r} has "
            f"size {y_port.size()}"
        )
    lin = LinearizeAt(system, context, u_port, y_port)
    report = ReportFromLinearization(lin)
    requested = method
    if method == "auto":
        if _IsLinear(system):
            method = "linear"
        elif IsMechanicalModel(system) and "sweep" in METHODS:
            method = "sweep"
        elif "min_energy" in METHODS:
            method = "min_energy"
        else:
            method = "linear"
    if method == "linear":
        unknown = set(options) - {"taylor_degree", "extend_window"}
        if unknown:
            raise ValueError(f"unknown options for method 'linear': {sorted(unknown)}")
        result = ComputeLinearStableInverse(
            report, ref, window=window, tolerance=tolerance, time_step=time_step, **options
        )
    elif method in METHODS:
        result = METHODS[method](
            system,
            ref,
            report=report,
            u_port=u_port,
            y_port=y_port,
            context=context,
            window=window,
            tolerance=tolerance,
            time_step=time_step,
            **options,
        )
    else:
        valid = ["auto", "linear", *sorted(METHODS)]
        raise ValueError(f"unknown method {method!r}; valid methods: {valid}")
    result.info["requested_method"] = requested
    result.runtime_s = _time.perf_counter() - start
    if not (np.all(np.isfinite(result.u_samples)) and np.all(np.isfinite(result.x_samples))):
        raise ValueError("the inverse contains non-finite values")  # never silent garbage
    return result
