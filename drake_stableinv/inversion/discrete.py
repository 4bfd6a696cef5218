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

Drake's trajectories: ``u_d`` is a zero-order-hold ``PiecewisePolynomial`` with breaks at the
sample times (``u_d(t) = u[k]`` on ``[t_k, t_{k+1})``), so a ``TrajectorySource`` drives the
discrete plant's update at ``t_k`` with ``u[k]`` and a continuous plant with the held input.  Drake
runs no periodic event before its offset (``t = 0``): :meth:`DiscreteStableInverseResult.Shifted`
moves an inverse whose window starts earlier by whole samples.

Nonlinear discrete systems are inverted by Newton's method on the recursion
(:mod:`.discrete_newton`).
"""

import math
import time as _time
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.linalg
import scipy.signal
from pydrake.systems.framework import Context, System
from pydrake.systems.primitives import AffineSystem, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.exceptions import NotHyperbolicError, PreviewWindowError
from drake_stableinv.inversion.analysis import SelectPorts
from drake_stableinv.inversion.discrete_analysis import (
    DiscreteReportFromLinearization,
    DiscreteZeroDynamicsReport,
    DiscretizeZeroOrderHold,
    LinearizeDiscreteAt,
)
from drake_stableinv.inversion.result import StableInverseResult
from drake_stableinv.trajectories import AsReference, Reference

__all__ = [
    "ComputeDiscreteStableInverse",
    "ComputeLinearDiscreteStableInverse",
    "DISCRETE_METHODS",
    "DiscreteStableInverseResult",
    "SimulateHeldInput",
]

#: Valid ``method`` values for discrete-time systems and sampled data.
DISCRETE_METHODS = ("auto", "linear", "newton")

_LINEAR_OPTIONS = {"extend_window", "intersample_points"}
_NEWTON_OPTIONS = {"extend_window", "max_iterations", "continuation"}
_MAX_SAMPLES = 10_000_000


class _ShiftedReference(Reference):
    """``y_d(t - shift)`` of a reference (the move delayed by ``shift`` seconds)."""

    def __init__(self, base: Reference, shift: float):
        if isinstance(base, _ShiftedReference):
            base, shift = base.base, base.shift + shift
        self.base = base
        self.shift = float(shift)
        self.t0 = base.t0 + self.shift
        self.tf = base.tf + self.shift
        self.y0 = base.y0
        self.yf = base.yf
        self.polynomial_degree = base.polynomial_degree
        self.profile = getattr(base, "profile", type(base).__name__.lower())

    def breaks(self):
        """The base reference's breaks [s], shifted."""
        return np.asarray(self.base.breaks()) + self.shift

    def _inner_derivatives(self, t, order):
        return self.base._inner_derivatives(np.asarray(t) - self.shift, order)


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


def _Recursion(M, F, z0, max_condition=1e4):
    """``z[0] = z0``, ``z[j+1] = M z[j] + F[:, j]``: ``(k, J + 1)`` for ``F`` of shape ``(k, J)``.

    One first-order IIR filter per mode (``scipy.signal.lfilter``) in the eigenbasis of ``M``
    when its eigenvectors are well conditioned; otherwise a plain loop.
    """
    k, J = F.shape
    Z = np.empty((k, J + 1))
    Z[:, 0] = z0
    if k == 0:
        return Z
    lam, V = np.linalg.eig(M)
    if np.linalg.cond(V) > max_condition:
        z = np.asarray(z0, dtype=float).copy()
        for j in range(J):
            z = M @ z + F[:, j]
            Z[:, j + 1] = z
        return Z
    g = np.linalg.solve(V, F.astype(complex))
    w0 = np.linalg.solve(V, np.asarray(z0, dtype=complex))
    w = np.empty((k, J), dtype=complex)
    for i in range(k):
        w[i] = scipy.signal.lfilter([1.0], [1.0, -lam[i]], g[i], zi=[lam[i] * w0[i]])[0]
    Z[:, 1:] = np.real(V @ w)
    return Z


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


def SimulateHeldInput(A, B, C, D, sample_period: float, x0, u_samples, *, t_start: float = 0.0,
                      points_per_sample: int = 16):
    """Exact response of ``xdot = A x + B u``, ``y = C x + D u`` to a zero-order-held input.

    On each period ``[t_k, t_k + T)`` the input is ``u[k]``; the state at ``t_k + s`` is
    ``exp(A s) x[k] + int_0^s exp(A q) dq B u[k]``, computed at ``s = j T / M`` by the exact
    zero-order-hold maps of one period and of one sub-step (no integration error): the plant
    between the samples of a sampled-data loop.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    C : (p, n) array_like
    D : (p, m) array_like
    sample_period : float
        ``T`` [s].
    x0 : (n,) array_like
        State at ``t_start``.
    u_samples : (m, K) array_like
        The held inputs.
    t_start : float
        Time [s] of the first sample.
    points_per_sample : int
        ``M >= 1`` points per period (the sample itself and ``M - 1`` between).

    Returns
    -------
    times : (K M + 1,) ndarray
        ``t_start + (k + j / M) T``, up to ``t_start + K T``.
    x : (n, K M + 1) ndarray
    y : (p, K M + 1) ndarray
        At the last time the input is held at ``u[K - 1]``.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    U = np.atleast_2d(np.asarray(u_samples, dtype=float))
    B = np.asarray(B, dtype=float).reshape(n, U.shape[0])
    C = np.asarray(C, dtype=float).reshape(-1, n)
    D = np.asarray(D, dtype=float).reshape(C.shape[0], U.shape[0])
    M = int(points_per_sample)
    if M < 1:
        raise ValueError(f"points_per_sample must be >= 1, got {points_per_sample}")
    K = U.shape[1]
    T = float(sample_period)
    Phi, Gamma = DiscretizeZeroOrderHold(A, B, T)
    X = _Recursion(Phi, Gamma @ U, np.asarray(x0, dtype=float).reshape(n))  # (n, K + 1)
    xs = np.empty((n, K, M))
    xs[:, :, 0] = X[:, :K]
    if M > 1:
        Phi_h, Gamma_h = DiscretizeZeroOrderHold(A, B, T / M)  # the exact map of a sub-step
        GU = Gamma_h @ U
        for j in range(1, M):
            xs[:, :, j] = Phi_h @ xs[:, :, j - 1] + GU
    x = np.concatenate([xs.reshape(n, K * M), X[:, K:]], axis=1)
    u_held = np.concatenate([np.repeat(U, M, axis=1), U[:, -1:]], axis=1)
    y = C @ x + D @ u_held
    times = t_start + T * (np.repeat(np.arange(K), M) + np.tile(np.arange(M) / M, K))
    times = np.append(times, t_start + K * T)
    return times, x, y


@dataclass
class DiscreteStableInverseResult(StableInverseResult):
    """A stable inverse on a sample grid: ``u_d`` is held between the samples.

    Besides the fields of :class:`StableInverseResult` (``times`` are the sample times
    ``t_k = sample_offset + k T`` of the window, ``x_samples`` / ``u_samples`` the values there):

    Attributes
    ----------
    u_d : PiecewisePolynomial
        Zero-order hold: ``u_d(t) = u[k]`` on ``[t_k, t_{k+1})``, breaks at the sample times
        (computed as ``offset + k T``, the times of Drake's periodic events), held at the last
        sample after the window (its last break is ``t_b + T``).
    x_d : PiecewisePolynomial
        ``x_d(t_k) = x[k]``: zero-order hold for a discrete-time plant (the state its update at
        ``t_k`` reads), first-order hold through the exact samples of the continuous state for
        sampled data.
    window, method, iterations, history, residual, times, x_samples, u_samples, reference
        As :class:`StableInverseResult` (``window`` spans the first and last sample).
    zero_dynamics : DiscreteZeroDynamicsReport
    runtime_s, info
        As :class:`StableInverseResult`.
    sample_period : float
        ``T`` [s].
    sample_offset : float
        Time [s] of the sample ``k = 0``.
    sample_indices : (K,) int ndarray
        ``k`` of each sample of the window.
    sampled_data : bool
        True for a continuous plant behind a zero-order hold (``sample_period=T``).
    y_samples : (m, K) ndarray
        ``y_d(t_k)``, the tracked samples.
    intersample_error : list of float or None
        Sampled data: per output, the largest ``|y(t) - y_d(t)|`` between the samples of the
        window, for the plant's linearization driven by ``u_d`` from ``x_d(t_a)`` (exact,
        :func:`SimulateHeldInput` on ``info["intersample_points"]`` points per period); None for a
        discrete-time plant.
    """

    sample_period: float = 0.0
    sample_offset: float = 0.0
    sample_indices: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    sampled_data: bool = False
    y_samples: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    intersample_error: list | None = None

    def _Continuous(self):
        """The continuous linearization of a sampled-data inverse (None otherwise)."""
        if not self.sampled_data:
            return None
        return getattr(self.zero_dynamics.linearization, "continuous", None)

    def _ShiftNeeded(self):
        """Samples to shift so that the window starts at or after the first periodic event."""
        t_a = self.window[0]
        return max(0, math.ceil((self.sample_offset - t_a) / self.sample_period - 1e-9))

    def _CheckStartTime(self):
        if self.sampled_data:
            return
        m = self._ShiftNeeded()
        if m > 0:
            t_a = self.window[0]
            dt = m * self.sample_period
            raise ValueError(
                f"the inverse starts at t_a = {t_a:g} s, before t = {self.sample_offset:g} s: Drake "
                "runs no periodic discrete update before its offset (the plant would hold its "
                "state there instead of applying u_d). Shift the inverse by whole samples: "
                f"result.Shifted() returns it {m} samples ({dt:g} s) later, starting at "
                f"t = {t_a + dt:g} s (or start the reference y_d at least {dt:g} s later)")

    def MakeFeedforwardSource(self) -> TrajectorySource:
        """A ``TrajectorySource`` of the zero-order-hold ``u_d``.

        Returns
        -------
        TrajectorySource
            Named ``"u_d"``; holds the last sample after the window.

        Raises
        ------
        ValueError
            For a discrete-time plant whose window starts before Drake's first periodic event
            (``t = 0``): use :meth:`Shifted`.
        """
        self._CheckStartTime()
        return super().MakeFeedforwardSource()

    def MakeDesiredStateSource(self) -> TrajectorySource:
        """A ``TrajectorySource`` of ``x_d`` (see :attr:`x_d`).

        Returns
        -------
        TrajectorySource
            Named ``"x_d"``.

        Raises
        ------
        ValueError
            As :meth:`MakeFeedforwardSource`.
        """
        self._CheckStartTime()
        return super().MakeDesiredStateSource()

    def Shifted(self, offset: float | None = None) -> "DiscreteStableInverseResult":
        """The same inverse ``offset`` seconds later (a whole number of samples).

        For a discrete-time plant in Drake the window must start at or after ``t = 0`` (Drake's
        periodic events never fire earlier); the reference is shifted too, so the shifted
        inverse tracks ``y_d(t - offset)``.

        Parameters
        ----------
        offset : float, optional
            Shift [s], a multiple of ``sample_period`` (negative moves earlier).  Default: the
            smallest ``m T >= 0`` with ``t_a + m T >= sample_offset``.

        Returns
        -------
        DiscreteStableInverseResult
            With ``info["time_shift"]`` the accumulated shift [s].

        Raises
        ------
        ValueError
            ``offset`` is not finite or not a whole number of samples.
        """
        T = self.sample_period
        if offset is None:
            m = self._ShiftNeeded()
        else:
            offset = float(offset)
            m = round(offset / T) if np.isfinite(offset) else None
            if m is None or abs(m * T - offset) > 1e-9 * max(T, abs(offset)):
                raise ValueError(f"offset must be a whole number of samples (T = {T:g} s), got "
                                 f"{offset}")
        info = dict(self.info)
        info["time_shift"] = info.get("time_shift", 0.0) + m * T
        ref = _ShiftedReference(self.reference, m * T) if m else self.reference
        return _BuildResult(
            ks=self.sample_indices + m, x=self.x_samples, u=self.u_samples, T=T,
            offset=self.sample_offset, continuous=self._Continuous(), template=self, reference=ref,
            info=info)

    def HeldInputResponse(self, points_per_sample: int = 16):
        """Sampled data: the plant's (linearization's) response between the samples.

        Parameters
        ----------
        points_per_sample : int
            Points per period (see :func:`SimulateHeldInput`).

        Returns
        -------
        times : (K M + 1,) ndarray
            From ``t_a`` to ``t_b + T`` [s].
        y : (m, K M + 1) ndarray
            Output of the plant driven by ``u_d`` from ``x_d(t_a)``.

        Raises
        ------
        ValueError
            For a discrete-time plant (it has no response between its samples).
        """
        lin_c = self._Continuous()
        if lin_c is None:
            raise ValueError("HeldInputResponse is for sampled data (a continuous plant with "
                             "sample_period=T); a discrete-time plant has only its samples")
        times, _, y = SimulateHeldInput(
            lin_c.A, lin_c.B, lin_c.C, lin_c.D, self.sample_period,
            self.x_samples[:, 0] - lin_c.x0, self.u_samples - lin_c.u0[:, None],
            t_start=float(self.times[0]), points_per_sample=points_per_sample)
        return times, y + lin_c.y0[:, None]


def _BuildResult(*, ks, x, u, T, offset, continuous, template=None, reference=None, info=None,
                 **fields):
    """A :class:`DiscreteStableInverseResult` with the trajectories built on the samples ``ks``
    (the other fields from ``template`` or ``fields``)."""
    ks = np.asarray(ks, dtype=np.int64)
    breaks = offset + np.append(ks, ks[-1] + 1).astype(float) * T
    times = breaks[:-1].copy()
    u_d = PiecewisePolynomial.ZeroOrderHold(breaks, np.hstack([u, u[:, -1:]]))
    if continuous is None:
        x_d = PiecewisePolynomial.ZeroOrderHold(breaks, np.hstack([x, x[:, -1:]]))
    else:
        Phi, Gamma = DiscretizeZeroOrderHold(continuous.A, continuous.B, T)
        x_next = continuous.x0 + Phi @ (x[:, -1] - continuous.x0) + Gamma @ (
            u[:, -1] - continuous.u0)
        x_d = PiecewisePolynomial.FirstOrderHold(breaks, np.hstack([x, x_next[:, None]]))
    if template is not None:
        return replace(template, u_d=u_d, x_d=x_d, times=times, sample_indices=ks,
                       window=(float(times[0]), float(times[-1])), reference=reference,
                       info=info)
    return DiscreteStableInverseResult(
        u_d=u_d, x_d=x_d, window=(float(times[0]), float(times[-1])), times=times,
        x_samples=x, u_samples=u, reference=reference, info=info, sample_period=T,
        sample_offset=offset, sample_indices=ks, sampled_data=continuous is not None, **fields)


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

