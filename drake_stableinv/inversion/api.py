"""``ComputeStableInverse``: one entry point for every inversion method.

A plain dispatch on ``method``: the exact inverse of the linearization
(:mod:`drake_stableinv.inversion.linear`) or a nonlinear inverse
(:mod:`drake_stableinv.inversion.nonlinear`, options in :mod:`drake_stableinv.inversion.options`).
"""

import time as _time

import numpy as np
from pydrake.systems.framework import Context, System
from pydrake.systems.primitives import AffineSystem, LinearSystem

from drake_stableinv._limits import CheckArguments, CheckLinearization
from drake_stableinv.inversion.analysis import (
    LinearizeAt,
    ReportFromLinearization,
    SelectPorts,
)
from drake_stableinv.inversion.linear import ComputeLinearStableInverse
from drake_stableinv.inversion.mechanical import IsMechanicalModel
from drake_stableinv.inversion.nonlinear import ComputeNonlinearStableInverse
from drake_stableinv.inversion.options import NONLINEAR_METHODS, NonlinearOptions
from drake_stableinv.trajectories import AsReference

__all__ = ["ComputeStableInverse", "METHODS"]

#: Valid values of the ``method`` argument of :func:`ComputeStableInverse`.
METHODS = ("auto", "linear", *NONLINEAR_METHODS)

_LINEAR_OPTIONS = {"taylor_degree", "extend_window"}


def _IsLinear(system):
    """Whether ``system`` is a ``LinearSystem`` or an ``AffineSystem``."""
    return isinstance(system, LinearSystem | AffineSystem)


def _ResolveMethod(system, method):
    """``method`` with ``"auto"`` resolved: linear for LTI / affine systems, else the sweep for a
    MechanicalModel, else min_energy."""
    if method != "auto":
        return method
    if _IsLinear(system):
        return "linear"
    return "sweep" if IsMechanicalModel(system) else "min_energy"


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
        systems). ``"min_energy"`` (thesis Sec. 3.2) and ``"sweep"`` (Appendix A): nonlinear
        (:mod:`drake_stableinv.inversion.nonlinear`).  ``"auto"``: ``"linear"`` for
        ``LinearSystem`` / ``AffineSystem``, else ``"sweep"`` for a system with the
        MechanicalModel methods, else ``"min_energy"``.  The valid values are :data:`METHODS`.
    time_step : float, optional
        Sample step [s]; default: from the duration of the move and the eigenvalues of the zero
        dynamics (see the methods).
    **options
        Keyword options of the method; an unknown one is a ``ValueError`` naming the valid ones.
        ``"linear"``: ``taylor_degree``, ``extend_window``
        (:func:`~drake_stableinv.inversion.linear.ComputeLinearStableInverse`).  ``"min_energy"``
        and ``"sweep"``, each documented in
        :class:`~drake_stableinv.inversion.options.NonlinearOptions`:

        - ``feedback``: pre-stabilizing feedback of Approach I (Sec. 4.1), a gain ``K`` for
          ``gamma(x) = -K (x - x_eq,a)`` or a callable ``gamma(x)``; the inverse is the same,
          ``"min_energy"`` then minimizes ``|nu| = |u - gamma(x)|``, ``info["nu_d"]`` drives the
          stabilized plant;
        - ``continuation``: steps in the amplitude of the move (None, an int or ``"auto"``:
          retried with 4 and 16 steps after a failure);
        - ``max_iterations``: Newton iterations per continuation step (default 30);
        - ``reference_dynamics``: ``"auto"``, ``"mechanical"``, ``"system"`` or a hand-made
          ``ReferenceDynamics``;
        - ``fast_path``: ``"auto"``, ``"hooks"``, ``"symbolic"`` or ``"none"``, how the model is
          evaluated at many samples (:mod:`drake_stableinv.inversion.evaluation`);
        - ``decoupling_tolerance``: relative smallest singular value of the decoupling matrix
          (2.13) below which the relative degree counts as lost (default 1e-8);
        - ``extend_window``: lengthen a default window on which the inverse has not decayed
          (default True);
        - ``solve_window``: ``"min_energy"`` only, the window of the optimization;
        - ``initial_guess``: a previous inverse as the Newton starting iterate (continuation in
          the duration).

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
        Bad ports, sizes, non-finite values, a reference not at rest at its ends, an unknown
        method or option.
    """
    start = _time.perf_counter()
    CheckArguments(window, tolerance, time_step)
    u_port, y_port = SelectPorts(system, input_port_index, output_port_index)
    ref = AsReference(y_d)
    if ref.num_outputs != y_port.size():
        raise ValueError(
            f"y_d has {ref.num_outputs} components but output port {y_port.get_name()!r} has "
            f"size {y_port.size()}"
        )
    lin = LinearizeAt(system, context, u_port, y_port)
    CheckLinearization(lin)
    report = ReportFromLinearization(lin)
    requested = method
    method = _ResolveMethod(system, method)
    if method == "linear":
        unknown = set(options) - _LINEAR_OPTIONS
        if unknown:
            raise ValueError(f"unknown options for method 'linear': {sorted(unknown)}")
        result = ComputeLinearStableInverse(
            report, ref, window=window, tolerance=tolerance, time_step=time_step, **options
        )
    elif method in NONLINEAR_METHODS:
        opts = NonlinearOptions.FromKeywords(method, tolerance=tolerance, window=window,
                                             time_step=time_step, **options)
        result = ComputeNonlinearStableInverse(system, ref, report=report, u_port=u_port,
                                               y_port=y_port, context=context, options=opts)
    else:
        raise ValueError(f"unknown method {method!r}; valid methods: {list(METHODS)}")
    result.info["requested_method"] = requested
    result.runtime_s = _time.perf_counter() - start
    if not (np.all(np.isfinite(result.u_samples)) and np.all(np.isfinite(result.x_samples))):
        raise ValueError("the inverse contains non-finite values")  # never silent garbage
    return result
