"""``ComputeStableInverse``: one entry point for every inversion method.

A plain dispatch on ``method``: the exact inverse of the linearization
(:mod:`drake_stableinv.inversion.linear`) or a nonlinear inverse
(:mod:`drake_stableinv.inversion.nonlinear`, options in :mod:`drake_stableinv.inversion.options`).
"""

import time as _time

import numpy as np
from pydrake.symbolic import MakeVectorVariable, Polynomial, Variables
from pydrake.systems.framework import Context, System
from pydrake.systems.primitives import AffineSystem, LinearSystem

from drake_stableinv._limits import CheckArguments
from drake_stableinv.inversion._reuse import (
    _PER_OBJECT,
    _CallScope,
    _PerObject,
    _ReusedAffinity,
    _ReusedLinearization,
)
from drake_stableinv.inversion.analysis import (
    SelectPorts,
    _ContextWithInputs,
)
from drake_stableinv.inversion.codegen import _AsExpressions, _CheckTreeSize
from drake_stableinv.inversion.discrete import ComputeDiscreteStableInverse
from drake_stableinv.inversion.discrete_analysis import IsDiscreteTimeSystem
from drake_stableinv.inversion.linear import ComputeLinearStableInverse
from drake_stableinv.inversion.mechanical_view import (
    CheckMultibodyPlants,
    FindMultibodyPlants,
    MechanicalViewOf,
)
from drake_stableinv.inversion.nonlinear import ComputeNonlinearStableInverse
from drake_stableinv.inversion.options import NONLINEAR_METHODS, NonlinearOptions
from drake_stableinv.inversion.symbolic_model import SymbolicModelOf
from drake_stableinv.trajectories import AsReference

__all__ = ["ComputeStableInverse", "METHODS"]

#: Valid values of the ``method`` argument of :func:`ComputeStableInverse`.
METHODS = ("auto", "linear", *NONLINEAR_METHODS)

_LINEAR_OPTIONS = {"taylor_degree", "extend_window"}


#: The key under which a system keeps that it passed :func:`CheckMultibodyPlants`.
_MULTIBODY_CHECKED = ("multibody plants checked",)


def _CheckMultibody(system):
    """:func:`CheckMultibodyPlants`, run once per system object whose structure is final (every
    ``MultibodyPlant`` in it finalized: its ``time_step``, positions, velocities and states, and
    a Diagram's subsystems, can no longer change), its pass then kept on the object; a system
    with a plant still being built is checked on every call, and so is one that fails."""
    store = getattr(system, _PER_OBJECT, None)
    if store is not None and store.get(_MULTIBODY_CHECKED) is True:
        return
    CheckMultibodyPlants(system)
    if all(plant.is_finalized() for plant in FindMultibodyPlants(system)):
        _PerObject(system, _MULTIBODY_CHECKED, lambda: True)


def _IsLinear(system):
    """Whether ``system`` is a ``LinearSystem`` or an ``AffineSystem``."""
    return isinstance(system, LinearSystem | AffineSystem)


def _ResolveMethod(system, method, context, u_port, y_port, lin):
    """``method`` with ``"auto"`` resolved: linear for LTI / affine systems (also Diagrams and
    MultibodyPlants whose dynamics and output are exactly affine in ``(x, u)``, decided
    symbolically), else the sweep for a mechanical system, else min_energy."""
    if method != "auto":
        return method
    affine, view = _ReusedAffinity(system, context, u_port, y_port, lin, lambda: _IsAffineSystem(
        system, context, u_port, y_port, lin))
    if affine:
        return "linear"
    return "sweep" if view is not None else "min_energy"


def _IsAffineSystem(system, context, u_port, y_port, lin):
    """``(affine, view)``: whether the dynamics and the output are exactly affine in ``(x, u)``
    (True, False, or None when it cannot be decided symbolically) and the mechanical view of the
    system (or None)."""
    if _IsLinear(system):
        return True, None
    full = _ContextWithInputs(system, context)
    view = MechanicalViewOf(system, full, u_port, y_port, lin)
    if view is not None:
        return _IsAffineMechanics(view), view
    model = SymbolicModelOf(system, full, u_port, y_port)
    if model is None:
        return None, None
    return model.IsAffine(), None


def _LooksAffine(view, nq):
    """Whether ``M`` is equal at two random configurations and ``c`` affine along a random segment
    (float evaluations: a necessary condition, decided before the symbolic test)."""
    rng = np.random.default_rng(2)
    q, v = rng.standard_normal((3, nq)), rng.standard_normal((3, nq))
    try:
        M = [np.asarray(view.MassMatrix(q[k]), dtype=float) for k in range(2)]
        c = [np.asarray(view.BiasTerm(q[k], v[k]), dtype=float) for k in range(2)]
        mid = np.asarray(view.BiasTerm(0.5 * (q[0] + q[1]), 0.5 * (v[0] + v[1])), dtype=float)
    except (RuntimeError, ValueError, TypeError, np.linalg.LinAlgError):
        return True  # not decidable numerically: the symbolic test decides
    scale_m = 1.0 + np.abs(M[0]).max()
    scale_c = 1.0 + np.abs(c[0]).max() + np.abs(c[1]).max()
    return bool(np.abs(M[0] - M[1]).max() <= 1e-12 * scale_m
                and np.abs(c[0] + c[1] - 2.0 * mid).max() <= 1e-12 * scale_c)


def _IsAffineMechanics(view):
    """Whether ``M(q)`` is constant, ``c(q, v)`` affine and the output linear (symbolically; None
    when the model does not convert or is too large to decide)."""
    if not view.linear_output:
        return False
    nq = view.num_positions()
    if not _LooksAffine(view, nq):
        return False  # decided numerically (cheap): M varies or c is not affine
    q = MakeVectorVariable(nq, "q")
    v = MakeVectorVariable(nq, "v")
    try:
        with np.errstate(all="ignore"):
            M = _AsExpressions(view.MassMatrix(q))
            c = _AsExpressions(view.BiasTerm(q, v))
        _CheckTreeSize(list(M) + list(c))
    except (RuntimeError, ValueError, TypeError):
        return None
    variables = Variables(np.concatenate([q, v]))
    if any(not e.is_polynomial() or Polynomial(e, variables).TotalDegree() > 0 for e in M):
        return False
    return all(e.is_polynomial() and Polynomial(e, variables).TotalDegree() <= 1 for e in c)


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
    sample_period: float | None = None,
    **options,
):
    """Stable inverse ``(x_d, u_d)`` of ``system`` for the reference output ``y_d``.

    Parameters
    ----------
    system : pydrake.systems.framework.System
        A continuous-time system ``xdot = f(x) + g(x) u``, ``y = h(x)`` that converts to
        AutoDiffXd (``LinearSystem``, ``AffineSystem``, ``TemplateSystem`` plant, ``Diagram``; a
        continuous ``MultibodyPlant`` in a Diagram with an output, e.g. from
        :func:`drake_stableinv.multibody.MakeMultibodyInversionDiagram`).  The output may be
        nonlinear in the state (the nonlinear normal form; it needs the system to convert to
        ``Expression`` for the Lie derivatives).  A system with discrete state
        (``x[k+1] = f(x[k], u[k])``) is inverted on its sample grid
        (:func:`~drake_stableinv.inversion.discrete.ComputeDiscreteStableInverse`).
    y_d : pydrake.trajectories.Trajectory or drake_stableinv.trajectories.Reference
        Reference output, a rest-to-rest move: its first derivative has compact support
        ``[t0, tf]`` (a ``Trajectory`` is held at its end values outside its time range; it must
        have derivatives).  Its derivatives below the relative degree must be continuous
        (``y_d^(r)`` may jump at a break: ``u_d`` jumps there); see
        :func:`drake_stableinv.trajectories.CheckReferenceSmoothness` and
        :func:`~drake_stableinv.trajectories.SmoothReference`.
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
        systems; ``info["exact"]`` records whether the system is exactly affine: True, False, or
        None when that cannot be decided symbolically).  ``"min_energy"`` (thesis Sec. 3.2) and
        ``"sweep"`` (Appendix A): nonlinear (:mod:`drake_stableinv.inversion.nonlinear`).
        ``"auto"``: ``"linear"`` for ``LinearSystem`` / ``AffineSystem`` and any system whose
        dynamics and output are affine in ``(x, u)`` (decided symbolically: Diagrams,
        MultibodyPlants), else ``"sweep"`` for a
        mechanical system (the MechanicalModel methods, or a ``MultibodyPlant`` inside a
        Diagram), else ``"min_energy"``.  The valid values are :data:`METHODS`.
    time_step : float, optional
        Sample step [s] of a uniform grid; default: ``"linear"`` from the duration of the move
        and the eigenvalues of the zero dynamics, the nonlinear methods an error-controlled grid
        (see the methods).
    sample_period : float, optional
        ``T`` [s]: invert the continuous plant behind a zero-order hold of period ``T`` (exact
        tracking at the samples ``k T``), see
        :func:`~drake_stableinv.inversion.discrete.ComputeDiscreteStableInverse` (its methods
        and options apply then, and to discrete-time systems).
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
          the duration);
        - ``mesh``: ``"auto"``, ``"adaptive"`` (error-controlled samples, the default without a
          ``time_step``) or ``"uniform"``;
        - ``tails``: ``"auto"``, ``"exact"`` (``"sweep"``: closed form where the reference rests,
          the default with an adaptive mesh) or ``"collocated"``.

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
    CoordinateChartError
        The normal-form coordinates of a nonlinear output do not reach part of the move.
    ReferenceSmoothnessError
        ``y_d`` is not at rest at its ends, or a derivative below the relative degree jumps (also a
        ``ValueError``).
    ValueError
        Bad ports, sizes, non-finite values, a reference not at rest at its ends, an unknown
        method or option.
    """
    with _CallScope():  # the context's fingerprint (inversion._reuse) taken once in the call
        return _ComputeStableInverse(system, y_d, context, input_port_index, output_port_index,
                                     window, tolerance, method, time_step, sample_period, options)


def _ComputeStableInverse(system, y_d, context, input_port_index, output_port_index, window,
                          tolerance, method, time_step, sample_period, options):
    """:func:`ComputeStableInverse` (its arguments, the keyword ``options`` as a dict)."""
    _CheckMultibody(system)  # a discrete MultibodyPlant: use time_step=0 (issue 15)
    if sample_period is not None or IsDiscreteTimeSystem(system):
        return ComputeDiscreteStableInverse(
            system, y_d, context=context, input_port_index=input_port_index,
            output_port_index=output_port_index, window=window, tolerance=tolerance,
            method=method, sample_period=sample_period, time_step=time_step, **options)
    start = _time.perf_counter()
    CheckArguments(window, tolerance, time_step)
    u_port, y_port = SelectPorts(system, input_port_index, output_port_index)
    ref = AsReference(y_d)
    if ref.num_outputs != y_port.size():
        raise ValueError(
            f"y_d has {ref.num_outputs} components but output port {y_port.get_name()!r} has "
            f"size {y_port.size()}"
        )
    # (checked by CheckLinearization where it is made: a reused one is a copy of a checked one)
    lin, report = _ReusedLinearization(system, context, u_port, y_port)
    requested = method
    method = _ResolveMethod(system, method, context, u_port, y_port, lin)
    if method == "linear":
        unknown = set(options) - _LINEAR_OPTIONS
        if unknown:
            raise ValueError(f"unknown options for method 'linear': {sorted(unknown)}")
        result = ComputeLinearStableInverse(
            report, ref, window=window, tolerance=tolerance, time_step=time_step, **options
        )
        # exact only for an affine system; else the inverse of the linearization at the start
        result.info["exact"] = _IsAffineSystem(system, context, u_port, y_port, lin)[0]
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
