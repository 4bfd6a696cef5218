"""Reference outputs with derivatives of any order.

A reference is a rest-to-rest move ``y_d(t)`` whose first derivative has compact support
``[t0, tf]``: ``y_d = y0`` before ``t0`` and ``y_d = yf`` after ``tf``.  Stable inversion needs
``y_d`` and its derivatives up to the relative degree, and (for the exact discretization of the
linear inverse) a few more; every reference here provides them in closed form, vectorized.

Profiles (``tau = (t - t0) / (tf - t0)``):

- :class:`Cycloidal`: ``y0 + (yf - y0) (tau - sin(2 pi tau) / (2 pi))``.  The thesis's reference
  (5.34) of Chapter 5 is the cycloid from 0 to 2 rad on [1, 2] s
  (``drake_stableinv.robots.flexible_joint.ThesisReference``).  It is only C^2 at ``t0`` and
  ``tf`` (the jerk jumps).
- :class:`Quintic`: ``y0 + (yf - y0) (10 tau^3 - 15 tau^4 + 6 tau^5)``.
- :class:`TrajectoryReference`: any pydrake ``Trajectory`` with derivatives (e.g. a
  ``PiecewisePolynomial``), held constant outside its time range.
- :func:`SmoothReference`: a rest-to-rest interpolating spline of waypoints or samples
  (:class:`SplineReference`), smooth to the order a relative degree needs.

:func:`CheckReferenceSmoothness` checks a reference against a relative degree: at rest at both
ends, and no jump below the relative degree at any break (``ReferenceSmoothnessError``).

:func:`MakeReferenceDerivativeTrajectory` samples a reference and its derivatives into a
``PiecewisePolynomial`` (for a ``TrajectorySource`` feeding a controller).
"""

from dataclasses import dataclass, field

import numpy as np
from pydrake.trajectories import (
    BsplineTrajectory,
    PiecewisePolynomial,
    PiecewiseTrajectory,
    Trajectory,
)

__all__ = [
    "Reference",
    "Cycloidal",
    "Quintic",
    "SmoothPolynomial",
    "TrajectoryReference",
    "SplineReference",
    "SmoothReference",
    "CheckReferenceSmoothness",
    "AsReference",
    "ReferenceFromSpec",
    "PROFILES",
    "MakeReferenceDerivativeTrajectory",
]


class Reference:
    """Base class of rest-to-rest references ``y_d : R -> R^m``.

    Subclasses set ``t0``, ``tf``, ``y0``, ``yf`` and implement :meth:`_inner_derivatives`.

    Attributes
    ----------
    t0, tf : float
        Start and end [s] of the move (the support of ``y_d'``).
    y0, yf : (m,) ndarray
        Values before ``t0`` and after ``tf`` (SI units: rad, m).
    polynomial_degree : int or None
        Degree of the polynomial pieces (None when not piecewise polynomial).
    """

    t0: float
    tf: float
    y0: np.ndarray
    yf: np.ndarray
    polynomial_degree = None

    @property
    def num_outputs(self) -> int:
        """Number of outputs ``m``."""
        return len(self.y0)

    def breaks(self) -> np.ndarray:
        """Times [s] where the reference may lose smoothness (at least ``t0`` and ``tf``)."""
        return np.array([self.t0, self.tf])

    def Derivatives(self, t, order: int) -> np.ndarray:
        """Values and derivatives ``y_d^(k)(t)`` for ``k = 0..order``.

        Right-continuous at the breaks: at ``t = tf`` the tail (rest at ``yf``) is returned.

        Parameters
        ----------
        t : float or (N,) array_like
            Times [s].
        order : int
            Highest derivative order.

        Returns
        -------
        (order + 1, m, N) ndarray
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if order < 0:
            raise ValueError(f"order must be >= 0, got {order}")
        out = np.zeros((order + 1, self.num_outputs, t.size))
        before = t < self.t0
        after = t >= self.tf
        inner = ~(before | after)
        # (the same values as masked assignments everywhere, without the empty ones)
        if before.any():
            out[0][:, before] = self.y0[:, None]
        if after.any():
            out[0][:, after] = self.yf[:, None]
        if t.size and inner.all():  # (a copy, as t[inner] is: the move may not keep the caller's)
            out[...] = self._inner_derivatives(t.copy(), order)
        elif inner.any():
            out[:, :, inner] = self._inner_derivatives(t[inner], order)
        return out

    def value(self, t) -> np.ndarray:
        """The reference ``y_d(t)``.

        Parameters
        ----------
        t : float or (N,) array_like
            Times [s] (any, also outside ``[t0, tf]``).

        Returns
        -------
        ndarray
            ``(m,)`` for a scalar ``t``, ``(m, N)`` for an array (rad, m).
        """
        v = self.Derivatives(t, 0)[0]
        return v[:, 0] if np.ndim(t) == 0 else v

    def _inner_derivatives(self, t, order):  # pragma: no cover - abstract
        raise NotImplementedError

    def ToPiecewisePolynomial(self, num_segments: int = 200) -> PiecewisePolynomial:
        """A cubic-Hermite ``PiecewisePolynomial`` of the move on ``[t0, tf]``.

        For plotting and for feeding Drake systems; values and first derivatives are exact at
        the knots.

        Parameters
        ----------
        num_segments : int
            Uniform segments on ``[t0, tf]``.

        Returns
        -------
        PiecewisePolynomial
            ``(m, 1)`` valued.
        """
        t = np.linspace(self.t0, self.tf, num_segments + 1)
        d = self.Derivatives(t[:-1], 1)
        end = self._inner_derivatives(np.array([self.tf]), 1)
        y = np.concatenate([d[0], end[0]], axis=1)
        yd = np.concatenate([d[1], end[1]], axis=1)
        return PiecewisePolynomial.CubicHermite(t, y, yd)

    def to_dict(self) -> dict:
        """The reference as the CLI / report object ``{"profile", "t0", "tf", "y0", "yf"}``."""
        return {
            "profile": getattr(self, "profile", type(self).__name__.lower()),
            "t0": float(self.t0),
            "tf": float(self.tf),
            "y0": [float(v) for v in self.y0],
            "yf": [float(v) for v in self.yf],
        }


def _check_move(t0, tf, y0, yf):
    y0 = np.atleast_1d(np.asarray(y0, dtype=float)).copy()
    yf = np.atleast_1d(np.asarray(yf, dtype=float)).copy()
    if y0.shape != yf.shape or y0.ndim != 1:
        raise ValueError(f"y0 and yf must be vectors of the same size, got {y0.shape} and {yf.shape}")
    if not (np.all(np.isfinite(y0)) and np.all(np.isfinite(yf))):
        raise ValueError("y0 and yf must be finite")
    if not (np.isfinite(t0) and np.isfinite(tf)) or not tf > t0:
        raise ValueError(f"the move needs finite t0 < tf, got t0={t0}, tf={tf}")
    y0.setflags(write=False)
    yf.setflags(write=False)
    return float(t0), float(tf), y0, yf


def _FreezeMove(ref):
    """Validate and freeze the move fields of a frozen dataclass reference."""
    t0, tf, y0, yf = _check_move(ref.t0, ref.tf, ref.y0, ref.yf)
    for name, value in (("t0", t0), ("tf", tf), ("y0", y0), ("yf", yf)):
        object.__setattr__(ref, name, value)


def _ScaleShape(ref, s):
    """``y0 + (yf - y0) s`` for a normalized shape and its derivatives ``s (order+1, N)``."""
    out = s[:, None, :] * (ref.yf - ref.y0)[None, :, None]
    out[0] += ref.y0[:, None]
    return out


@dataclass(frozen=True)
class _Move(Reference):
    """A rest-to-rest move ``y0 + (yf - y0) s(tau)`` of a shape ``s`` on ``[t0, tf]``."""

    t0: float
    tf: float
    y0: np.ndarray = field(default_factory=lambda: np.zeros(1))
    yf: np.ndarray = field(default_factory=lambda: np.ones(1))

    def __post_init__(self):
        _FreezeMove(self)

    def _inner_derivatives(self, t, order):
        T = self.tf - self.t0
        return _ScaleShape(self, self._Shape((t - self.t0) / T, T, order))


@dataclass(frozen=True)
class Cycloidal(_Move):
    """Cycloidal rest-to-rest move ``y0 + (yf - y0) (tau - sin(2 pi tau) / (2 pi))``.

    Parameters
    ----------
    t0, tf : float
        Start and end [s].
    y0, yf : (m,) array_like
        Start and end values.
    """

    profile = "cycloidal"

    @staticmethod
    def _Shape(tau, T, order):
        w = 2.0 * np.pi
        s = np.empty((order + 1, tau.size))
        wt = w * tau  # (made once: the same product in every order)
        s[0] = tau - np.sin(wt) / w
        if order >= 1:
            s[1] = (1.0 - np.cos(wt)) / T
        for k in range(2, order + 1):
            # d^k/dtau^k (tau - sin(w tau)/w) = -w^(k-1) sin(w tau + k pi / 2)
            s[k] = -(w ** (k - 1)) * np.sin(wt + k * np.pi / 2.0) / T**k
        return s


@dataclass(frozen=True)
class Quintic(_Move):
    """Quintic rest-to-rest move ``y0 + (yf - y0) (10 tau^3 - 15 tau^4 + 6 tau^5)`` (C^2, zero
    velocity and acceleration at both ends).

    Parameters
    ----------
    t0, tf : float
        Start and end [s].
    y0, yf : (m,) array_like
        Start and end values (as :class:`Cycloidal`).
    """

    profile = "quintic"
    polynomial_degree = 5

    @staticmethod
    def _Shape(tau, T, order):
        p = np.polynomial.Polynomial([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])
        s = np.empty((order + 1, tau.size))
        for k in range(order + 1):
            s[k] = p.deriv(k)(tau) / T**k if k <= 5 else 0.0
        return s


@dataclass(frozen=True)
class SmoothPolynomial(Reference):
    """Rest-to-rest polynomial of degree ``2 k + 1`` whose first ``k`` derivatives vanish at both
    ends (``k = 2``: :class:`Quintic`; larger ``k`` for systems of higher relative degree, so that
    ``u_d`` stays smooth).

    Parameters
    ----------
    t0, tf : float
        Start and end [s].
    y0, yf : (m,) array_like
        Start and end values.
    smoothness : int
        ``k >= 1``.
    """

    t0: float
    tf: float
    y0: np.ndarray = field(default_factory=lambda: np.zeros(1))
    yf: np.ndarray = field(default_factory=lambda: np.ones(1))
    smoothness: int = 3
    profile = "polynomial"

    def __post_init__(self):
        if int(self.smoothness) < 1:
            raise ValueError(f"smoothness must be >= 1, got {self.smoothness}")
        _FreezeMove(self)
        object.__setattr__(self, "smoothness", int(self.smoothness))

    @property
    def polynomial_degree(self):
        """Degree ``2 k + 1`` of the move's polynomial, ``k = smoothness``."""
        return 2 * self.smoothness + 1

    def _shape(self):
        # s(tau) = int_0^tau c x^k (1 - x)^k dx, normalized so that s(1) = 1
        k = self.smoothness
        base = np.polynomial.Polynomial([0.0, 1.0]) ** k * np.polynomial.Polynomial([1.0, -1.0]) ** k
        s = base.integ()
        return s / s(1.0)

    def _inner_derivatives(self, t, order):
        T = self.tf - self.t0
        tau = (t - self.t0) / T
        p = self._shape()
        s = np.empty((order + 1, tau.size))
        for k in range(order + 1):
            s[k] = p.deriv(k)(tau) / T**k if k <= p.degree() else 0.0
        return _ScaleShape(self, s)


class TrajectoryReference(Reference):
    """A pydrake ``Trajectory`` (column vector valued) as a rest-to-rest reference.

    The trajectory's time range is the move ``[t0, tf]``; before and after it the reference is
    held at its end values.  Its derivatives up to the order needed must vanish at both ends
    and be continuous at its breaks below the relative degree (checked by
    :func:`drake_stableinv.ComputeStableInverse` with :func:`CheckReferenceSmoothness`).

    Derivatives come from the trajectory itself: ``MakeDerivative`` for a
    ``PiecewisePolynomial`` (vectorized), ``EvalDerivative`` for any other trajectory with
    ``has_derivative()``.  A trajectory without derivatives (a ``FunctionHandleTrajectory``
    without ``set_derivative``) is refused with a ``ValueError`` when a derivative is first
    needed (Drake itself would abort the process).

    Parameters
    ----------
    trajectory : pydrake.trajectories.Trajectory
        E.g. a ``PiecewisePolynomial``, ``BsplineTrajectory``, ``CompositeTrajectory`` or a
        ``FunctionHandleTrajectory`` with ``set_derivative``; ``cols() == 1``.

    Raises
    ------
    ValueError
        Not a column vector, or an empty time range.
    """

    profile = "trajectory"

    def __init__(self, trajectory: Trajectory):
        if trajectory.cols() != 1:
            raise ValueError(f"y_d must be a column-vector trajectory, got cols() = {trajectory.cols()}")
        self.trajectory = trajectory
        self.t0 = float(trajectory.start_time())
        self.tf = float(trajectory.end_time())
        if not self.tf > self.t0:
            raise ValueError(f"y_d must span a positive time range, got [{self.t0}, {self.tf}]")
        self.y0 = np.asarray(trajectory.value(self.t0), dtype=float).reshape(-1)
        self.yf = np.asarray(trajectory.value(self.tf), dtype=float).reshape(-1)
        self._derivs = [trajectory]
        self._is_pp = isinstance(trajectory, PiecewisePolynomial)
        if self._is_pp:
            self.polynomial_degree = max(
                trajectory.getSegmentPolynomialDegree(i)
                for i in range(trajectory.get_number_of_segments())
            )
        self._breaks = _TrajectoryBreaks(trajectory, self.t0, self.tf)

    def breaks(self):
        """Times [s] where the reference may lose smoothness: the segment times of a
        ``PiecewiseTrajectory`` (``PiecewisePolynomial``, ``CompositeTrajectory``), the distinct
        knots of a ``BsplineTrajectory``, else ``t0`` and ``tf``."""
        return self._breaks

    def _CheckDerivative(self, k):
        """``ValueError`` (instead of Drake's abort) for a trajectory without derivatives."""
        if k > 0 and not self.trajectory.has_derivative():
            raise ValueError(
                f"y_d is a {type(self.trajectory).__name__} without derivatives (has_derivative() "
                f"is False), but stable inversion needs y_d^({k}). Give it derivatives (e.g. "
                "FunctionHandleTrajectory.set_derivative), or use a PiecewisePolynomial or "
                "drake_stableinv.trajectories.SmoothReference")

    def _derivative(self, k):
        """The ``k``-th derivative of a ``PiecewisePolynomial`` (cached ``MakeDerivative``)."""
        self._CheckDerivative(k)
        while len(self._derivs) <= k:
            self._derivs.append(self.trajectory.MakeDerivative(len(self._derivs)))
        return self._derivs[k]

    def _inner_derivatives(self, t, order):
        out = np.empty((order + 1, self.num_outputs, t.size))
        for k in range(order + 1):
            if k == 0 or self._is_pp:
                out[k] = self._derivative(k).vector_values(t)
                continue
            self._CheckDerivative(k)
            try:
                out[k] = np.column_stack([
                    np.asarray(self.trajectory.EvalDerivative(ti, k), dtype=float).reshape(-1)
                    for ti in t])
            except (RuntimeError, ValueError, TypeError, ArithmeticError) as err:
                raise ValueError(
                    f"y_d: its derivative of order {k} cannot be evaluated ({err}); stable "
                    f"inversion needs the derivatives up to the relative degree") from err
        return out


def _TrajectoryBreaks(trajectory, t0, tf):
    """The possible breaks of a Drake trajectory in ``[t0, tf]`` (both ends included)."""
    if isinstance(trajectory, PiecewiseTrajectory):
        times = np.asarray(trajectory.get_segment_times(), dtype=float)
    elif isinstance(trajectory, BsplineTrajectory):
        times = np.asarray(trajectory.basis().knots(), dtype=float)
    else:
        times = np.zeros(0)
    times = times[(times > t0) & (times < tf)]
    return np.unique(np.concatenate([[t0], times, [tf]]))


def _LeftEpsilon(ref, t):
    """The offset [s] before a break ``t`` at which the left limits of ``ref`` are evaluated
    (``1e-11`` relative: the error of the limit is that times the next derivative)."""
    return 1e-11 * max(1.0, abs(t), ref.tf - ref.t0)


def CheckReferenceSmoothness(ref: Reference, order: int, rtol: float = 1e-6) -> None:
    """Check that ``ref`` can be tracked exactly by a system of relative degree ``order``.

    Exact tracking needs ``xi_d = (y_d, .., y_d^(r - 1))`` continuous: the derivatives of orders
    ``1 .. r - 1`` must vanish at both ends ``t0``, ``tf`` of the move (a rest-to-rest move) and
    the derivatives of orders ``0 .. r - 1`` must be continuous at every interior break
    (:meth:`Reference.breaks`).  ``y_d^(r)`` may jump at a break (the inverse input jumps there;
    the inverses evaluate both one-sided limits).

    Parameters
    ----------
    ref : Reference
    order : int
        The relative degree ``r`` (the largest one of a vector relative degree), ``>= 1``.
    rtol : float
        A jump counts when it exceeds ``rtol`` times the scale of that derivative, ``max(|y_d^(k)|
        over the move, amp / T^k)`` (``amp = max(|yf - y0|, |y0|, 1)``, ``T = tf - t0``); the end
        values of orders ``1 .. r - 1`` when they exceed ``1e-9 amp / T^k``.

    Raises
    ------
    ReferenceSmoothnessError
        A derivative that does not vanish at an end, or that jumps at an interior break (with the
        ``time``, the ``order`` and the ``jump``); also a ``ValueError``.
    ValueError
        Non-finite values or derivatives, or a trajectory without derivatives.
    """
    from drake_stableinv.exceptions import ReferenceSmoothnessError

    order = int(order)
    T = ref.tf - ref.t0
    amp = max(float(np.max(np.abs(ref.yf - ref.y0))), float(np.max(np.abs(ref.y0))), 1.0)
    ends = ref._inner_derivatives(np.array([ref.t0, ref.tf]), order)
    for col, label, t in ((0, "t0", ref.t0), (1, "tf", ref.tf)):
        for k in range(1, order):
            val = float(np.max(np.abs(ends[k, :, col])))
            if val > 1e-9 * amp / T**k:
                raise ReferenceSmoothnessError(
                    f"y_d must be at rest at both ends of its time range: |y_d^({k})({label})| = "
                    f"{val:.3g}. Stable inversion with relative degree {order} needs y_d and its "
                    f"first {order - 1} derivatives to be continuous and at rest outside "
                    "[t0, tf] (a rest-to-rest move; drake_stableinv.trajectories.SmoothReference "
                    "makes one from waypoints or samples)", time=t, order=k, jump=val)
    grid = np.linspace(ref.t0, ref.tf, 257)
    values = ref.Derivatives(grid, order)
    if not np.all(np.isfinite(values)):
        raise ValueError("y_d has non-finite values or derivatives")
    breaks = ref.breaks()
    flat = np.asarray(breaks).ravel()
    if not np.any((flat > ref.t0) & (flat < ref.tf)):
        return  # no break inside the move (the usual case: no np.unique to make)
    inner = [float(b) for b in np.unique(breaks) if ref.t0 < b < ref.tf]
    scale = [max(float(np.max(np.abs(values[k]))), amp / T**k) for k in range(order)]
    scale[0] = amp
    times = np.array(inner)
    eps = np.array([_LeftEpsilon(ref, t) for t in inner])
    right = ref.Derivatives(times, order - 1)
    left = ref.Derivatives(times - eps, order - 1)
    jumps = np.abs(right - left).max(axis=1)  # (order, breaks)
    for j, t in enumerate(inner):  # the earliest break first, the lowest order first
        for k in range(order):
            if jumps[k, j] > rtol * scale[k]:
                raise ReferenceSmoothnessError(
                    f"y_d^({k}) jumps by {jumps[k, j]:.3g} at the break t = {t:.9g} s: exact "
                    f"tracking needs y_d and its derivatives below the relative degree {order} to "
                    f"be continuous (only y_d^({order}) may jump). Use a reference of class "
                    f"C^{order - 1} (e.g. drake_stableinv.trajectories.SmoothReference of the "
                    "samples, or a PiecewisePolynomial spline of degree >= "
                    f"{order})", time=t, order=k, jump=float(jumps[k, j]))


def _EndJumps(ref, relative_degree):
    """``(at_t0, at_tf)``: whether some ``y_d,i^(r_i)`` jumps at the start / end of the move (it is
    zero outside it), beyond ``1e-9 amp / T^r_i``."""
    r = [int(k) for k in relative_degree]
    T = ref.tf - ref.t0
    amp = max(float(np.max(np.abs(ref.yf - ref.y0))), float(np.max(np.abs(ref.y0))), 1.0)
    ends = ref._inner_derivatives(np.array([ref.t0, ref.tf - _LeftEpsilon(ref, ref.tf)]), max(r))
    out = []
    for col in (0, 1):
        out.append(any(abs(float(ends[ri, i, col])) > 1e-9 * amp / T**ri for i, ri in enumerate(r)))
    return tuple(out)


class SplineReference(Reference):
    """A rest-to-rest interpolating spline of odd degree (made by :func:`SmoothReference`).

    Parameters
    ----------
    spline : scipy.interpolate.BSpline
        Vector valued ``(m,)``, on ``[t0, tf]`` (its first and last knots).
    y0, yf : (m,) ndarray
        Its values at ``t0`` and ``tf``.

    Attributes
    ----------
    spline : scipy.interpolate.BSpline
    degree : int
        The spline's degree ``k`` (derivatives up to ``k - 1`` are continuous).
    """

    profile = "spline"

    def __init__(self, spline, y0, yf):
        self.spline = spline
        self.degree = int(spline.k)
        self.polynomial_degree = self.degree
        knots = np.asarray(spline.t, dtype=float)
        self.t0, self.tf, self.y0, self.yf = _check_move(knots[0], knots[-1], y0, yf)
        self._breaks = np.unique(knots)

    def breaks(self):
        """The distinct knots [s] (``y_d^(degree)`` jumps there)."""
        return self._breaks

    def _inner_derivatives(self, t, order):
        out = np.zeros((order + 1, self.num_outputs, t.size))
        for k in range(min(order, self.degree) + 1):
            out[k] = np.asarray(self.spline(t, nu=k), dtype=float).reshape(t.size, -1).T
        return out


def SmoothReference(times, values, order: int = 2, degree: int | None = None) -> SplineReference:
    """A smooth rest-to-rest reference through waypoints or samples, for relative degree ``order``.

    The interpolating spline of odd degree ``k`` (default ``max(3, 2 order - 1)``) through
    ``(times[j], values[:, j])`` whose derivatives of orders ``1 .. (k - 1) / 2`` vanish at the
    first and last time (so that ``y_d^(1..order-1)`` are zero there, a rest-to-rest move) and
    whose derivatives up to ``k - 1 >= order - 1`` are continuous at the samples: the inverse is
    exact, and ``u_d`` is continuous inside the move when ``k > order``.  Built with
    ``scipy.interpolate.make_interp_spline``.

    Parameters
    ----------
    times : (N,) array_like
        Strictly increasing sample times [s], ``N >= 2``; the move is ``[times[0], times[-1]]``.
    values : (N,) or (m, N) array_like
        The output at the sample times (the first and last are the rest values).
    order : int
        The relative degree ``r`` the reference must serve (``>= 1``).
    degree : int, optional
        The spline degree: odd, ``>= 2 order - 1`` (default ``max(3, 2 order - 1)``).

    Returns
    -------
    SplineReference

    Raises
    ------
    ValueError
        Non-increasing or non-finite times, values of the wrong shape, too few samples for the
        degree, an even or too small degree.
    """
    import scipy.interpolate

    t = np.asarray(times, dtype=float).reshape(-1)
    y = np.asarray(values, dtype=float)
    y = y.reshape(1, -1) if y.ndim == 1 else y
    if y.ndim != 2 or y.shape[1] != t.size:
        raise ValueError(f"values must be (N,) or (m, N) with N = {t.size} samples, got "
                         f"{np.shape(values)}")
    if t.size < 2 or not (np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)):
        raise ValueError("times must be finite and strictly increasing, with at least 2 samples")
    if not np.all(np.isfinite(y)):
        raise ValueError("values must be finite")
    order = int(order)
    if order < 1:
        raise ValueError(f"order must be >= 1, got {order}")
    k = max(3, 2 * order - 1) if degree is None else int(degree)
    if k % 2 == 0 or k < 2 * order - 1:
        raise ValueError(f"degree must be odd and >= 2 order - 1 = {2 * order - 1}, got {k}")
    rest = [(j, np.zeros(y.shape[0])) for j in range(1, (k - 1) // 2 + 1)]
    spline = scipy.interpolate.make_interp_spline(t, y.T, k=k, bc_type=(rest, rest))
    return SplineReference(spline, y[:, 0], y[:, -1])


PROFILES = {"cycloidal": Cycloidal, "quintic": Quintic}


def AsReference(y_d) -> Reference:
    """Wrap ``y_d`` as a :class:`Reference`.

    Parameters
    ----------
    y_d : Reference or pydrake.trajectories.Trajectory
        A reference (returned as is) or a column-vector trajectory (wrapped in a
        :class:`TrajectoryReference`).

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        Any other type.
    """
    if isinstance(y_d, Reference):
        return y_d
    if isinstance(y_d, Trajectory):
        return TrajectoryReference(y_d)
    raise ValueError(
        "y_d must be a pydrake Trajectory (e.g. PiecewisePolynomial) or a "
        f"drake_stableinv.trajectories.Reference, got {type(y_d).__name__}"
    )


def ReferenceFromSpec(spec: dict, default: Reference, thesis: Reference | None = None) -> Reference:
    """Build a reference from the CLI object ``{"profile", "t0", "tf", "y0", "yf"}``.

    Missing keys are taken from ``default``; ``profile == "thesis"`` gives ``thesis`` (or
    ``default``) with any given keys overriding its times and values.

    Parameters
    ----------
    spec : dict
        ``{"profile": "thesis" | "cycloidal" | "quintic", "t0": s, "tf": s, "y0": [..],
        "yf": [..]}``, every key optional (SI units).
    default : Reference
        Source of the missing keys.
    thesis : Reference, optional
        The chapter's own reference, for ``profile="thesis"`` (default: ``default``).

    Returns
    -------
    Reference

    Raises
    ------
    ValueError
        Unknown keys or profile, or values of the wrong size.
    """
    allowed = {"profile", "t0", "tf", "y0", "yf"}
    unknown = set(spec) - allowed
    if unknown:
        raise ValueError(f"unknown reference keys {sorted(unknown)}; valid keys: {sorted(allowed)}")
    base = thesis if thesis is not None else default
    profile = spec.get("profile", getattr(base, "profile", "cycloidal"))
    t0 = float(spec.get("t0", base.t0))
    tf = float(spec.get("tf", base.tf))
    y0 = np.asarray(spec.get("y0", base.y0), dtype=float).reshape(-1)
    yf = np.asarray(spec.get("yf", base.yf), dtype=float).reshape(-1)
    m = base.num_outputs
    if y0.size != m or yf.size != m:
        raise ValueError(f"reference y0 and yf must have {m} entries, got {y0.size} and {yf.size}")
    if profile == "thesis":
        cls = type(base) if type(base) in PROFILES.values() else Cycloidal
    elif profile in PROFILES:
        cls = PROFILES[profile]
    else:
        raise ValueError(
            f"unknown reference profile {profile!r}; valid: {['thesis', *sorted(PROFILES)]}"
        )
    return cls(t0, tf, y0, yf)


def MakeReferenceDerivativeTrajectory(reference, order: int, t_start: float, t_end: float,
                                      step: float = 1e-3) -> PiecewisePolynomial:
    """``[y_d, y_d', .., y_d^(order)]`` as a cubic-Hermite ``PiecewisePolynomial`` on
    ``[t_start, t_end]``, with knots at the reference's breaks (derivatives may jump there).

    Parameters
    ----------
    reference : Reference
        The reference (any number of outputs ``m``).
    order : int
        Highest derivative.
    t_start, t_end : float
        Time span [s].
    step : float
        Largest knot spacing [s] (interpolation error ``O(step^4)``).

    Returns
    -------
    PiecewisePolynomial
        Column vector ``[y_d; y_d'; ...; y_d^(order)]`` of size ``(order + 1) * m``.
    """
    if not t_end > t_start:
        raise ValueError(f"need t_start < t_end, got {t_start}, {t_end}")
    pts = [t_start] + [b for b in np.unique(reference.breaks()) if t_start < b < t_end] + [t_end]
    pieces = []
    for lo, hi in zip(pts[:-1], pts[1:], strict=True):
        k = max(1, int(np.ceil((hi - lo) / step - 1e-9)))
        t = lo + (hi - lo) * np.arange(k + 1) / k
        t[-1] = hi  # exactly on the break (the product can miss it by an ulp)
        # Evaluate strictly inside the segment so that one-sided limits are used at its ends.
        eps = 1e-12 * max(1.0, abs(hi), abs(lo))
        te = t.copy()
        te[0] += eps
        te[-1] -= eps
        D = reference.Derivatives(te, order + 1)  # (order + 2, m, K)
        m = D.shape[1]
        vals = np.concatenate([D[j] for j in range(order + 1)], axis=0).reshape(
            (order + 1) * m, -1
        )
        ders = np.concatenate([D[j + 1] for j in range(order + 1)], axis=0).reshape(
            (order + 1) * m, -1
        )
        pieces.append(PiecewisePolynomial.CubicHermite(t, vals, ders))
    for piece in pieces[1:]:
        pieces[0].ConcatenateInTime(piece)
    return pieces[0]
