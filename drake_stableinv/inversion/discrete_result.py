"""The result of a discrete-time stable inversion: the samples as zero-order-hold Drake
trajectories, Drake's negative-time rule (:meth:`DiscreteStableInverseResult.Shifted`), and the
exact response of a continuous plant between the samples (:func:`SimulateHeldInput`)."""

import math
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.signal
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.inversion.discrete_analysis import DiscretizeZeroOrderHold
from drake_stableinv.inversion.result import StableInverseResult
from drake_stableinv.trajectories import Reference

__all__ = ["DiscreteStableInverseResult", "SimulateHeldInput"]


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
    error_estimate : float or None
        None: a discrete inverse is exact at its samples and checked there by the recursion
        residual (``residual``), not by the continuous-time estimate between samples.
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
