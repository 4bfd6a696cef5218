"""Discrete-time stable inversion: exact tracking at the samples for digital controllers.

For ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` (a Drake system with a periodic
discrete update, or a continuous plant behind a zero-order hold of period ``T``, discretized
exactly) and the reference sampled at ``t_k = offset + k T``, the zero dynamics of
:mod:`.discrete_analysis` is split into its part inside the unit circle, run forward from the start
equilibrium,

    z_s[k+1] = A_s z_s[k] + E_s w[k],

and its part outside, run backward from the end equilibrium,

    z_u[k] = A_u^-1 (z_u[k+1] - E_u w[k]),

(the discrete boundary conditions of thesis (2.30)); then ``x = P xi + N V z`` and
``u[k] = beta^-1 (y_d[k + r] - L x[k])``.  Every step is an exact identity of the recursion, so the
plant driven by ``u_d`` from ``x_d(t_a)`` reproduces ``y_d(t_k)`` at every sample to round-off.
Before the move ``z_u`` decays as ``A_u^-j``, after it ``z_s - z_s,end`` as ``A_s^j``: the window
is the move plus the samples these geometric tails need to reach the tolerance (checked exactly).

Drake's trajectories (:mod:`.discrete_result`): ``u_d`` is a zero-order-hold
``PiecewisePolynomial`` with breaks at the sample times (``u_d(t) = u[k]`` on ``[t_k, t_{k+1})``),
so a ``TrajectorySource`` drives the discrete plant's update at ``t_k`` with ``u[k]`` and a
continuous plant with the held input.  Drake runs no periodic event before its offset (``t = 0``):
:meth:`~.discrete_result.DiscreteStableInverseResult.Shifted` moves an inverse whose window starts
earlier by whole samples.

Nonlinear discrete systems are inverted by Newton's method on the recursion
(:mod:`.discrete_newton`).
"""

import math
import time as _time

import numpy as np
from pydrake.systems.framework import Context, System
from pydrake.systems.primitives import AffineSystem

from drake_stableinv.exceptions import NotHyperbolicError, PreviewWindowError
from drake_stableinv.inversion.analysis import SelectPorts
from drake_stableinv.inversion.discrete_analysis import (
    DiscreteReportFromLinearization,
    DiscreteZeroDynamicsReport,
    LinearizeDiscreteAt,
)
from drake_stableinv.inversion.discrete_result import (
    DiscreteStableInverseResult,
    SimulateHeldInput,
    _BuildResult,
    _Recursion,
)
from drake_stableinv.trajectories import AsReference

__all__ = [
    "ComputeDiscreteStableInverse",
    "ComputeLinearDiscreteStableInverse",
    "DISCRETE_METHODS",
]

#: Valid ``method`` values for discrete-time systems and sampled data.
DISCRETE_METHODS = ("auto", "linear", "newton")

_LINEAR_OPTIONS = {"extend_window", "intersample_points"}
_NEWTON_OPTIONS = {"extend_window", "max_iterations", "continuation"}
_MAX_SAMPLES = 10_000_000


def _NotOnUnitCircle(report):
    """``NotHyperbolicError`` naming the zeros on the unit circle (and what a zero at -1 is)."""
    bad = report.unit_circle_eigenvalues
    listed = ", ".join(f"{v.real:.6g}{v.imag:+.6g}j" for v in bad)
    hint = ""
    if np.any(np.abs(bad + 1.0) <= 1e-3):
        hint = (" z = -1 is the sampling zero of a relative-degree-2 plant behind a zero-order "
                "hold: its inverse alternates in sign without decaying.")
    return NotHyperbolicError(
        f"the zero dynamics of the discrete-time system is not hyperbolic: zeros {listed} lie on "
        f"the unit circle |z| = 1 (within {report.hyperbolicity_tolerance:.3g}), so no bounded "
        f"inverse tracks every sample.{hint} Choose another output or sample period, or add "
        "damping", bad)


def _PowerSamples(M, v, measure, target):
    """Smallest ``J >= 0`` with ``measure(M^J v) <= target`` (``M`` with spectral radius < 1),
    by a spectral estimate refined with ``numpy.linalg.matrix_power``; None beyond
    ``_MAX_SAMPLES``."""
    if measure(v) <= target:
        return 0
    rho = max(float(np.max(np.abs(np.linalg.eigvals(M)))), 1e-300)
    if rho == 0.0:
        rho = 1e-300
    J = max(1, int(math.ceil(math.log(target / measure(v)) / math.log(rho)))) if rho < 1 else 1
    while J <= _MAX_SAMPLES:
        if measure(np.linalg.matrix_power(M, J) @ v) <= target:
            # back off to the smallest J (the estimate may overshoot for non-normal M)
            lo, hi = 0, J
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if measure(np.linalg.matrix_power(M, mid) @ v) <= target:
                    hi = mid
                else:
                    lo = mid
            return hi
        J = int(J * 1.25) + 1
    return None


def _SampleBounds(ref, T, offset):
    """``(k0, kf)``: the last sample index at or before ``t0`` and the first at or after ``tf``."""
    k0 = math.floor((ref.t0 - offset) / T)
    while offset + (k0 + 1) * T <= ref.t0:
        k0 += 1
    while offset + k0 * T > ref.t0:
        k0 -= 1
    kf = math.ceil((ref.tf - offset) / T)
    while offset + (kf - 1) * T >= ref.tf:
        kf -= 1
    while offset + kf * T < ref.tf:
        kf += 1
    return int(k0), int(kf)


def _WMatrix(Y, r, K):
    """``w[k] = [xi[k]; v[k]]`` for the ``K`` window samples from ``Y (m, K + max(r))``."""
    rows = [Y[i, j:j + K] for i in range(len(r)) for j in range(r[i])]
    rows += [Y[i, r[i]:r[i] + K] for i in range(len(r))]
    return np.array(rows).reshape(len(rows), K)


def _CheckEquilibrium(lin, sampled):
    scale = max(1.0, float(np.linalg.norm(lin.x0)), float(np.linalg.norm(lin.A @ lin.x0)))
    if np.linalg.norm(lin.f0) > 1e-8 * scale:
        what = "|xdot|" if sampled else "|x[k+1] - x[k]|"
        raise ValueError(
            f"context is not an equilibrium: {what} = {np.linalg.norm(lin.f0):.3g}. The move must "
            "start at rest; set the context's state and input to an equilibrium")


def _CheckReferenceStart(ref, lin, m):
    if ref.num_outputs != m:
        raise ValueError(f"y_d has {ref.num_outputs} outputs but the system output has {m}")
    scale_y = max(1.0, float(np.max(np.abs(ref.y0))))
    if np.max(np.abs(ref.y0 - lin.y0)) > 1e-9 * scale_y:
        raise ValueError(
            f"y_d starts at {ref.y0.tolist()} but the output at the start equilibrium (context) is "
            f"{lin.y0.tolist()}; start the move where the system rests")


def _UserWindow(window, T, offset, k_lo, k_hi):
    """Sample indices ``(k_a, k_b)`` of a window [s] that must contain ``[k_lo, k_hi]``."""
    try:
        t_a, t_b = (float(window[0]), float(window[1]))
    except (TypeError, ValueError, IndexError) as err:
        raise ValueError(f"window must be a pair (t_a, t_b) of times [s], got {window!r}") from err
    if not (np.isfinite(t_a) and np.isfinite(t_b)):
        raise ValueError(f"window must be finite, got {window}")
    k_a = math.ceil((t_a - offset) / T - 1e-9)
    k_b = math.floor((t_b - offset) / T + 1e-9)
    if k_a > k_lo or k_b < k_hi:
        raise ValueError(
            f"window {window} must contain the samples of the move, t = {offset + k_lo * T:g} .. "
            f"{offset + k_hi * T:g} s (from r samples before t0 to the first sample after tf)")
    return int(k_a), int(k_b)


class _LinearDiscreteSolver:
    """The recursions of the linear discrete inverse for the normal form of ``report``."""

    def __init__(self, report):
        nf = report.normal_form
        self.nf = nf
        self.r = nf.relative_degree
        self.rmax = max(self.r)
        self.rho = nf.Xi.shape[0]
        self.V, Vinv, self.A_s, A_u = report.split()
        self.ns = self.A_s.shape[0]
        self.nz = nf.A_zd.shape[0]
        Ez = Vinv @ nf.E
        self.E_s, self.E_u = Ez[:self.ns], Ez[self.ns:]
        self.A_u = A_u
        self.A_u_inv = np.linalg.inv(A_u) if self.nz - self.ns else np.zeros((0, 0))

    def EndEquilibrium(self, dy_end):
        """``(z_s, z_u, dx, du)`` of the rest at the output deviation ``dy_end (m,)``."""
        ns, nz, nf, rho = self.ns, self.nz, self.nf, self.rho
        w_end = _WMatrix(np.repeat(np.asarray(dy_end, float)[:, None], self.rmax + 1, axis=1),
                         self.r, 1)[:, 0]
        zs = np.linalg.solve(np.eye(ns) - self.A_s, self.E_s @ w_end) if ns else np.zeros(0)
        zu = (np.linalg.solve(np.eye(nz - ns) - self.A_u, self.E_u @ w_end) if nz - ns
              else np.zeros(0))
        dx = nf.P @ w_end[:rho] + nf.N @ (self.V @ np.concatenate([zs, zu]))
        du = nf.Input(dx[:, None], w_end[rho:, None])[:, 0]
        return zs, zu, dx, du

    def Solve(self, Y, zu_end):
        """``(z, dx, du)`` on the ``K = Y.shape[1] - max(r)`` samples of the output deviations
        ``Y``, which rest at 0 at the start; ``z_s`` starts at 0, ``z_u`` ends at ``zu_end``."""
        ns, nz, nf = self.ns, self.nz, self.nf
        K = Y.shape[1] - self.rmax
        W = _WMatrix(Y, self.r, K)
        z = np.zeros((nz, K))
        if ns:
            z[:ns] = _Recursion(self.A_s, self.E_s @ W[:, :K - 1], np.zeros(ns))
        if nz - ns:
            F = -(self.A_u_inv @ (self.E_u @ W[:, :K - 1]))[:, ::-1]
            z[ns:] = _Recursion(self.A_u_inv, F, zu_end)[:, ::-1]
        dx = nf.P @ W[:self.rho] + nf.N @ (self.V @ z)
        du = nf.Input(dx, W[self.rho:])
        return z, dx, du


def ComputeLinearDiscreteStableInverse(
    report: DiscreteZeroDynamicsReport,
    ref,
    *,
    window=None,
    tolerance: float = 1e-8,
    extend_window: bool = True,
    intersample_points: int = 16,
) -> DiscreteStableInverseResult:
    """Exact stable inverse of the discrete linearization in ``report`` for the reference ``ref``.

    Parameters
    ----------
    report : DiscreteZeroDynamicsReport
        From :func:`~drake_stableinv.inversion.discrete_analysis.AnalyzeDiscreteZeroDynamics` at
        the start equilibrium.
    ref : Reference
        Rest-to-rest reference starting at the output of the start equilibrium; only its values
        at the samples are used (no smoothness is needed).
    window : (t_a, t_b), optional
        Time span [s]; rounded inwards to the sample grid.  Default: the move plus the preview
        samples of ``report.preview_samples(tolerance)``, lengthened until the inverse has
        decayed to ``tolerance`` at both ends.
    tolerance : float
        Relative decay required at both window ends.
    extend_window : bool
        With the default window, lengthen it when needed instead of raising.
    intersample_points : int
        Sampled data: points per period for :attr:`DiscreteStableInverseResult.intersample_error`.

    Returns
    -------
    DiscreteStableInverseResult

    Raises
    ------
    NotHyperbolicError
        Zeros on the unit circle (also ``z = -1``).
    PreviewWindowError
        A given window is too short for the tolerance (the message names the window needed).
    ValueError
        Not an equilibrium, a reference of the wrong size or start, a bad tolerance or window.
    """
    start = _time.perf_counter()
    lin = report.linearization
    nf = report.normal_form
    sampled = lin.continuous is not None
    if not report.is_hyperbolic:
        raise _NotOnUnitCircle(report)
    if not (isinstance(tolerance, float | int) and 0.0 < tolerance < 1.0):
        raise ValueError(f"tolerance must be in (0, 1), got {tolerance}")
    intersample_points = int(intersample_points)
    if intersample_points < 1:
        raise ValueError(f"intersample_points must be >= 1, got {intersample_points}")
    _CheckEquilibrium(lin, sampled)
    r = nf.relative_degree
    m = len(r)
    _CheckReferenceStart(ref, lin, m)
    T, offset = report.sample_period, report.sample_offset
    rmax = max(r)
    k0, kf = _SampleBounds(ref, T, offset)
    k_lo = k0 - rmax  # w[k] = 0 (rest at the start) for k <= k_lo; w[k] = w_end for k >= kf

    solver = _LinearDiscreteSolver(report)
    V, ns, nz, A_s = solver.V, solver.ns, solver.nz, solver.A_s
    zs_end, zu_end, dx_end, du_end = solver.EndEquilibrium(ref.yf - lin.y0)

    def solve_on(k_a, k_b):
        K = k_b - k_a + 1
        ks = np.arange(k_a, k_b + rmax + 1)
        Y = ref.Derivatives(offset + ks.astype(float) * T, 0)[0] - lin.y0[:, None]
        z, dx, du = solver.Solve(Y, zu_end)
        return Y[:, :K], z, dx, du

    def decay(dx, du):
        sx = max(float(np.max(np.abs(dx))), 1e-300)
        su = max(float(np.max(np.abs(du - du[:, :1]))), float(np.max(np.abs(du - du[:, -1:]))),
                 1e-300)
        dev_a = max(np.max(np.abs(dx[:, 0])) / sx, np.max(np.abs(du[:, 0])) / su)
        dev_b = max(np.max(np.abs(dx[:, -1] - dx_end)) / sx,
                    np.max(np.abs(du[:, -1] - du_end)) / su)
        return float(dev_a), float(dev_b), sx, su

    def needed(k_a, k_b, z, dev_a, dev_b, sx, su):
        """Sample window on which both geometric tails have decayed to half the tolerance."""
        new_a, new_b = k_a, k_b
        if dev_a > tolerance and nz - ns:
            Nu = nf.N @ V[:, ns:]

            def measure_a(v):
                dx = Nu @ v
                du = -np.linalg.solve(nf.beta, nf.L @ dx)
                return max(np.max(np.abs(dx)) / sx, np.max(np.abs(du)) / su)

            J = _PowerSamples(solver.A_u_inv, z[ns:, k_lo - k_a], measure_a, 0.5 * tolerance)
            new_a = k_lo - J if J is not None else None
        if dev_b > tolerance and ns:
            Ns = nf.N @ V[:, :ns]

            def measure_b(v):
                dx = Ns @ v
                du = -np.linalg.solve(nf.beta, nf.L @ dx)
                return max(np.max(np.abs(dx)) / sx, np.max(np.abs(du)) / su)

            J = _PowerSamples(A_s, z[:ns, kf - k_a] - zs_end, measure_b, 0.5 * tolerance)
            new_b = kf + J if J is not None else None
        if new_a is None or new_b is None:
            raise PreviewWindowError(
                f"the inverse needs more than {_MAX_SAMPLES} samples to decay to {tolerance:g} "
                f"(zeros {report.eigenvalues} are too close to the unit circle); use a larger "
                "tolerance or another sample period", None)
        return min(new_a, k_a), max(new_b, k_b)

    K_pre, K_post = report.preview_samples(tolerance)
    user_window = window is not None
    if user_window:
        k_a, k_b = _UserWindow(window, T, offset, k_lo, kf)
    else:
        k_a, k_b = k_lo - K_pre, kf + max(K_post, 1)
    for _attempt in range(8):
        if k_b - k_a + 1 > _MAX_SAMPLES:
            raise PreviewWindowError(
                f"the inverse needs {k_b - k_a + 1} samples (more than {_MAX_SAMPLES}) to decay to "
                f"{tolerance:g}; use a larger tolerance or another sample period",
                (offset + k_a * T, offset + k_b * T))
        Y, z, dx, du = solve_on(k_a, k_b)
        dev_a, dev_b, sx, su = decay(dx, du)
        if dev_a <= tolerance and dev_b <= tolerance:
            break
        new_a, new_b = needed(k_a, k_b, z, dev_a, dev_b, sx, su)
        if user_window or not extend_window:
            ta, tb = offset + new_a * T, offset + new_b * T
            raise PreviewWindowError(
                f"the stable inverse has not decayed to the tolerance {tolerance:g} at the window "
                f"ends: relative deviation {dev_a:.3g} at t_a = {offset + k_a * T:g} s and "
                f"{dev_b:.3g} at t_b = {offset + k_b * T:g} s. A window of at least [{ta:.6g}, "
                f"{tb:.6g}] s ({new_b - new_a + 1} samples of T = {T:g} s) is needed",
                (ta, tb))
        k_a, k_b = new_a, new_b
    else:  # pragma: no cover - the tails are exact geometric sequences
        raise PreviewWindowError("could not find a window long enough",
                                 (offset + k_a * T, offset + k_b * T))

    dyn = dx[:, 1:] - lin.A @ dx[:, :-1] - lin.B @ du[:, :-1]
    out = lin.C @ dx + lin.D @ du - Y
    residual = max(float(np.max(np.abs(dyn))) if dyn.size else 0.0, float(np.max(np.abs(out))))
    x = lin.x0[:, None] + dx
    u = lin.u0[:, None] + du
    info = {"preview_samples": (K_pre, K_post), "decay": (dev_a, dev_b),
            "intersample_points": intersample_points}
    intersample = None
    if sampled:
        lin_c = lin.continuous
        times, _, y = SimulateHeldInput(lin_c.A, lin_c.B, lin_c.C, lin_c.D, T, dx[:, 0], du,
                                        t_start=offset + k_a * T,
                                        points_per_sample=intersample_points)
        err = np.abs(y - (ref.value(times) - lin.y0[:, None]))
        between = np.ones(times.size, dtype=bool)
        between[::intersample_points] = False  # the samples themselves (and the last one)
        intersample = ([float(v) for v in np.max(err[:, between], axis=1)]
                       if np.any(between) else [0.0] * m)
        info["sample_error_continuous"] = [float(v) for v in
                                           np.max(err[:, ~between][:, :-1], axis=1)]
    return _BuildResult(
        ks=np.arange(k_a, k_b + 1), x=x, u=u, T=T, offset=offset,
        continuous=lin.continuous if sampled else None, reference=ref, info=info,
        method="linear", iterations=1, history=[], residual=residual, zero_dynamics=report,
        runtime_s=_time.perf_counter() - start, y_samples=Y + lin.y0[:, None],
        intersample_error=intersample)


def _ResolveDiscreteMethod(system, method, sampled):
    if method not in DISCRETE_METHODS:
        raise ValueError(
            f"method {method!r} is not a discrete-time method; for discrete-time systems and "
            f"sampled data the methods are {list(DISCRETE_METHODS)} ('min_energy' and 'sweep' "
            "are continuous-time collocations)")
    if method == "auto":
        if isinstance(system, AffineSystem):
            return "linear"
        if sampled:
            raise ValueError(
                "sample_period with a nonlinear (or not LinearSystem / AffineSystem) continuous "
                "plant: its exact zero-order-hold discretization is known only for a linear "
                "plant. Pass method='linear' (the exact sampled inverse of its linearization), or "
                "discretize the plant with pydrake.systems.analysis.DiscreteTimeApproximation("
                "plant, T, integrator_config) (a fixed-step integrator keeps the map smooth) and "
                "invert that discrete system (method 'newton' on its recursion)")
        return "newton"
    if method == "newton" and sampled:
        raise ValueError(
            "method 'newton' runs on a discrete-time system's own recursion; for a continuous "
            "plant with sample_period use method='linear', or discretize a nonlinear plant with "
            "DiscreteTimeApproximation(plant, T, integrator_config) and invert that")
    return method


def ComputeDiscreteStableInverse(
    system: System,
    y_d,
    *,
    context: Context | None = None,
    input_port_index=None,
    output_port_index=None,
    window=None,
    tolerance: float = 1e-8,
    method: str = "auto",
    sample_period: float | None = None,
    time_step: float | None = None,
    **options,
) -> DiscreteStableInverseResult:
    """Stable inverse of a discrete-time system, or of a continuous plant sampled at ``T``.

    :func:`~drake_stableinv.inversion.api.ComputeStableInverse` calls this for a system with
    discrete state or when ``sample_period`` is given.

    Parameters
    ----------
    system : pydrake.systems.framework.System
        Discrete-time: ``LinearSystem`` / ``AffineSystem`` with ``time_period > 0``, a ``Diagram``
        of discrete systems, ``DiscreteTimeApproximation`` of a plant, a ``LeafSystem`` with one
        periodic discrete update (AutoDiff-convertible).  Or continuous-time with
        ``sample_period``.
    y_d : pydrake.trajectories.Trajectory or drake_stableinv.trajectories.Reference
        Rest-to-rest reference output; tracked at the sample times ``offset + k T``.
    context : Context, optional
        The start equilibrium (state and input); default zero.
    input_port_index, output_port_index : int, str or None
        Ports ``u`` and ``y`` (see :func:`SelectPorts`).
    window : (t_a, t_b), optional
        Time span [s] (rounded inwards to the samples); default from the zeros' decay and
        ``tolerance``.
    tolerance : float
        Relative decay required at the window ends (and the Newton tolerance).
    method : {"auto", "linear", "newton"}
        ``"linear"``: the exact inverse of the linearization at ``context`` (exact for linear
        systems).  ``"newton"``: Newton's method on the nonlinear recursion
        (:mod:`drake_stableinv.inversion.discrete_newton`).  ``"auto"``: linear for
        ``LinearSystem`` / ``AffineSystem``, Newton for other discrete systems (a ``ValueError``
        naming the alternatives for a nonlinear continuous plant with ``sample_period``).
    sample_period : float, optional
        ``T`` [s]: invert a continuous plant behind a zero-order hold (exact discretization of its
        linearization).  For a discrete system only its own period is accepted.
    time_step : None
        Not used in discrete time (the grid is the sample period); anything else is a
        ``ValueError``.
    **options
        ``extend_window`` (bool, default True: lengthen a default window that has not
        decayed); ``"linear"``: ``intersample_points`` (points per period of the sampled-data
        intersample error, default 16); ``"newton"``: ``max_iterations`` (default 30) and
        ``continuation`` (None, or a number of amplitude steps).

    Returns
    -------
    DiscreteStableInverseResult

    Raises
    ------
    NotHyperbolicError
        Zeros on the unit circle (also ``z = -1``).
    RelativeDegreeError
        The vector relative degree (Markov parameters) is not defined.
    PreviewWindowError
        A given window is too short for the tolerance.
    ConvergenceError
        Newton's method did not converge.
    ValueError
        Bad ports, sizes, non-finite values, a bad ``sample_period``, ``time_step``, method or
        option.
    """
    start = _time.perf_counter()
    if time_step is not None:
        raise ValueError("time_step does not apply to discrete-time inversion: the samples are "
                         "the plant's period (or sample_period)")
    u_port, y_port = SelectPorts(system, input_port_index, output_port_index)
    ref = AsReference(y_d)
    if ref.num_outputs != y_port.size():
        raise ValueError(
            f"y_d has {ref.num_outputs} components but output port {y_port.get_name()!r} has "
            f"size {y_port.size()}")
    lin = LinearizeDiscreteAt(system, context, u_port, y_port, sample_period=sample_period)
    report = DiscreteReportFromLinearization(lin)
    sampled = lin.continuous is not None
    resolved = _ResolveDiscreteMethod(system, method, sampled)
    allowed = _LINEAR_OPTIONS if resolved == "linear" else _NEWTON_OPTIONS
    unknown = set(options) - allowed
    if unknown:
        raise ValueError(f"unknown options for discrete method {resolved!r}: {sorted(unknown)}; "
                         f"valid: {sorted(allowed)}")
    if resolved == "linear":
        result = ComputeLinearDiscreteStableInverse(report, ref, window=window,
                                                    tolerance=tolerance, **options)
    else:
        from drake_stableinv.inversion.discrete_newton import ComputeNewtonDiscreteStableInverse

        result = ComputeNewtonDiscreteStableInverse(
            system, ref, report=report, u_port=u_port, y_port=y_port, context=context,
            window=window, tolerance=tolerance, **options)
    result.info["requested_method"] = method
    result.runtime_s = _time.perf_counter() - start
    if not (np.all(np.isfinite(result.u_samples)) and np.all(np.isfinite(result.x_samples))):
        raise ValueError("the inverse contains non-finite values")  # never silent garbage
    return result

