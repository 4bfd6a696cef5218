"""The result of a stable inversion: ``(x_d, u_d)`` as Drake trajectories, plus diagnostics."""

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

__all__ = ["StableInverseResult", "InverseMetrics"]


def _HermiteFromSamples(segments) -> PiecewisePolynomial:
    """Concatenated cubic-Hermite pieces, one per smooth segment ``(times (K,), values (d, K),
    left_derivs (d, K), right_derivs (d, K))`` (derivatives seen from the left / right)."""
    pp = None
    for times, values, left, right in segments:
        # Cubic Hermite needs one derivative per knot: use the right derivative at the first knot,
        # the left one at the last, and (the two agree there) either in between.
        d = right.copy()
        d[:, -1] = left[:, -1]
        piece = PiecewisePolynomial.CubicHermite(times, values, d)
        if pp is None:
            pp = piece
        else:
            pp.ConcatenateInTime(piece)
    return pp


#: Drake's ``PiecewiseTrajectory::kEpsilonTime`` [s]: ``CubicHermite`` refuses closer breaks.
_EPSILON_TIME = 1e-10


class _LazyHermite:
    """The cubic-Hermite trajectory of :func:`_HermiteFromSamples`, kept as its samples and built
    into the ``PiecewisePolynomial`` on the first :meth:`Build` (then kept).

    ``segs`` are the indices of the boundaries of the smooth segments in ``times (K,)``; the
    values ``values_r``, ``values_l`` and derivatives ``d_r``, ``d_l`` ``(d, K)`` are seen from
    the right / left (the left ones count only at the segment ends).  :meth:`StepValues`
    evaluates the same polynomials from these arrays, bit for bit as Drake evaluates the built
    trajectory, at points inside the steps."""

    def __init__(self, times, segs, values_r, values_l, d_r, d_l):
        self.times = np.array(times, dtype=float)
        self.segs = [int(s) for s in segs]
        self.values_r = np.array(values_r, dtype=float)
        self.values_l = np.array(values_l, dtype=float)
        self.d_r = np.array(d_r, dtype=float)
        self.d_l = np.array(d_l, dtype=float)
        self._built = None

    def Pieces(self):
        """The ``(times, values, left_derivs, right_derivs)`` of each smooth segment."""
        pieces = []
        for a, b in zip(self.segs[:-1], self.segs[1:], strict=True):
            v = self.values_r[:, a : b + 1].copy()
            v[:, -1] = self.values_l[:, b]
            pieces.append((self.times[a : b + 1], v, self.d_l[:, a : b + 1],
                           self.d_r[:, a : b + 1]))
        return pieces

    def Build(self) -> PiecewisePolynomial:
        """The ``PiecewisePolynomial`` (built once)."""
        if self._built is None:
            self._built = _HermiteFromSamples(self.Pieces())
        return self._built

    def Buildable(self) -> bool:
        """Whether the build cannot fail (more than one knot, breaks at least Drake's
        ``kEpsilonTime`` apart): only then may it wait."""
        return self.times.size >= 2 and bool(np.all(np.diff(self.times) >= _EPSILON_TIME))

    def StepValues(self, tau, powers=None, terms=None):
        """``(d, 2 S)``: the trajectory at ``tau (2 S,)``, two points strictly inside each of the
        ``S`` steps ``[times[k], times[k+1]]``, step by step (the check points of
        :mod:`~drake_stableinv.inversion.verification`); None when they are not (then evaluate
        the built trajectory).  ``powers``: :func:`_Powers` of ``tau``, ``terms``:
        :func:`_StepTerms` of the knots (each shared by the trajectories of one result).

        The same numbers, in the same (column-major) layout, as ``Build().vector_values(tau)``:
        Drake's ``CubicHermite`` gives the step the coefficients ``ComputeCubicSplineCoeffs(dt,
        y0, y1, yd0, yd1)`` (``dt = t1 - t0``; below) and its ``Polynomial::EvaluateUnivariate``
        sums ``c0 + c1 s + c2 pow(s, 2) + c3 pow(s, 3)`` from zero in this order at ``s = t -
        t0`` (``pow`` the C library's, as Python's ``math.pow``)."""
        t = self.times
        steps = t.size - 1
        if np.shape(tau) != (2 * steps,):
            return None
        s2, s3, s = _Powers(t, tau) if powers is None else powers
        if s is None:
            return None
        y1, yd1 = self.values_r[:, 1:].copy(), self.d_r[:, 1:].copy()
        for b in self.segs[1:]:  # the last knot of a segment: its left value and derivative
            y1[:, b - 1], yd1[:, b - 1] = self.values_l[:, b], self.d_l[:, b]
        y0, yd0 = self.values_r[:, :-1], self.d_r[:, :-1]
        dt, two_over_dt, over_dt2 = _StepTerms(t) if terms is None else terms
        # Drake's coefficients, each operation as it does them (y1 - y0 - dt yd0 made once)
        rest = y1 - y0 - dt * yd0
        common = yd1 - yd0 - two_over_dt * rest
        c3 = over_dt2 * common
        c2 = over_dt2 * (rest - dt * common)
        out = np.zeros((y0.shape[0], 2, steps))  # (component, point in the step, step)
        out += y0[:, None, :]
        out += yd0[:, None, :] * s
        out += c2[:, None, :] * s2
        out += c3[:, None, :] * s3
        # in Drake's memory order too (column-major): what a batch hook computes from the
        # values can depend on the layout (numpy's reductions, matrix products)
        return np.asfortranarray(out.transpose(0, 2, 1).reshape(y0.shape[0], 2 * steps))


def _Powers(times, tau):
    """``(pow(s, 2), pow(s, 3), s)`` ``(2, S)`` of the offsets ``s = tau - times[k]`` of two
    points ``tau (2 S,)`` inside each step ``k`` (C library ``pow``, once per distinct offset),
    or ``(None, None, None)`` when a point is not strictly inside its step."""
    if np.shape(tau) != (2 * (times.size - 1),):
        return None, None, None
    tt = np.reshape(tau, (-1, 2)).T  # (point in the step, step)
    lo, hi = times[:-1], times[1:]
    if not (np.all(tt > lo) and np.all(tt < hi)):
        return None, None, None
    s = tt - lo
    # the distinct offsets (a few on a uniform grid) and where each offset is among them: every
    # offset is one of them exactly, so the sorted search finds its own value (a third of the
    # cost of np.unique's return_inverse, which sorts all offsets with their indices)
    distinct = np.unique(s)
    inverse = np.searchsorted(distinct, s)
    values = distinct.tolist()
    s2 = np.array([math.pow(v, 2) for v in values])[inverse]
    s3 = np.array([math.pow(v, 3) for v in values])[inverse]
    return s2, s3, s


def _StepTerms(times):
    """``(dt, 2 / dt, 1 / dt^2)`` ``(S,)`` of the steps of the knots ``times`` (the factors of
    Drake's cubic-Hermite coefficients, :meth:`_LazyHermite.StepValues`)."""
    dt = np.diff(times)
    return dt, 2.0 / dt, 1.0 / (dt * dt)


def _StepValues(result, names, tau):
    """``[getattr(result, name).vector_values(tau) for name in names]`` at the check points
    ``tau`` (two inside each step of ``result.times``, step by step), from the samples for a
    trajectory not built yet (:meth:`_LazyHermite.StepValues`)."""
    out, powers, terms = [], None, None
    for name in names:
        lazy = None if name in result.__dict__ else result.__dict__.get("_lazy", {}).get(name)
        values = None
        if lazy is not None and np.array_equal(lazy.times, result.times):
            if powers is None:  # the knots are result.times for each: the same for all
                powers, terms = _Powers(lazy.times, tau), _StepTerms(lazy.times)
            values = lazy.StepValues(tau, powers, terms)
        out.append(getattr(result, name).vector_values(tau) if values is None else values)
    return out


@dataclass
class InverseMetrics:
    """Scalar summaries of ``u_d`` (the report's ``inverse`` keys).

    Attributes
    ----------
    u_d_peak : list of float
        Per input, ``max |u_d|`` over the window [N m, N].
    u_d_l2 : float
        ``sqrt(integral |u_d|^2 dt)`` over the window (not squared).
    preactuation_s : list of float
        Per input, ``t0`` minus the first time ``|u_d - u_d(t_a)|`` reaches ``threshold`` times
        its peak.
    postactuation_s : list of float
        Per input, the last time ``|u_d - u_d(t_b)|`` is at least ``threshold`` times its peak,
        minus ``tf``.
    num_samples : int
        Sample times of the result (``times``); the collocated nodes of a nonlinear inverse are
        ``info["mesh"]["nodes"]``.
    tolerance_table : list of dict
        For the tolerances 1e-3 .. 1e-8: ``tolerance``, the default ``window`` [s], the
        ``collocated_window`` [s] and the ``samples`` an inverse for that tolerance would need
        (predicted from this result, :mod:`drake_stableinv.inversion.tradeoff`); empty if not
        recorded.
    error_estimate : float or None
        The inverse's a-posteriori error estimate (dimensionless, relative;
        :mod:`drake_stableinv.inversion.verification`), None if it was not checked.
    """

    u_d_peak: list
    u_d_l2: float
    preactuation_s: list
    postactuation_s: list
    num_samples: int = 0
    tolerance_table: list = field(default_factory=list)
    error_estimate: float | None = None


@dataclass
class StableInverseResult:
    """A stable inverse ``(x_d, u_d)`` of a reference output ``y_d``.

    Attributes
    ----------
    u_d : PiecewisePolynomial
        Nominal (feedforward) input, full input (not a deviation), on ``window``.
    x_d : PiecewisePolynomial
        Desired state trajectory on ``window``.  The nonlinear methods build ``u_d`` and ``x_d``
        (Drake's ``PiecewisePolynomial`` of their cubic-Hermite samples) when they are first
        read, not inside the call: the checks inside the call evaluate the same polynomials
        from the samples, bit for bit; the object read is the same ``PiecewisePolynomial``
        every time (and in a ``copy.copy``), with the same values as one built in the call.
    window : (float, float)
        ``(t_a, t_b)`` [s]: the time span on which the inverse is computed; outside it the
        sources hold the end values.
    method : str
        Method used (``"linear"``, ``"min_energy"``, ``"sweep"``).
    iterations : int
        Iterations of the nonlinear method (1 for the exact linear inverse).
    history : list of float
        Convergence measure of each iteration.
    residual : float
        Final max residual of the dynamics / output equations.
    times : (N,) ndarray
        Sample times [s].
    x_samples : (n, N) ndarray
    u_samples : (m, N) ndarray
    reference : Reference
    zero_dynamics : ZeroDynamicsReport
        Of the linearization at the start equilibrium.
    runtime_s : float
        Wall time of the computation [s].
    info : dict
        Method-specific extras (e.g. ``{"requested_method": "auto"}``; ``"verification"``: the
        a-posteriori check as a dict, :class:`~drake_stableinv.inversion.verification.InverseVerification`).
    error_estimate : float or None
        A-posteriori error estimate (dimensionless, relative) from the dynamics and output
        residuals of ``x_d``, ``u_d`` between the samples
        (:mod:`drake_stableinv.inversion.verification`); the methods refuse a result whose estimate
        exceeds 1000 times the tolerance (``AccuracyError``).  None if it was not checked.
    """

    u_d: PiecewisePolynomial
    x_d: PiecewisePolynomial
    window: tuple
    method: str
    iterations: int
    history: list
    residual: float
    times: np.ndarray
    x_samples: np.ndarray
    u_samples: np.ndarray
    reference: object
    zero_dynamics: object
    runtime_s: float = 0.0
    info: dict = field(default_factory=dict)
    error_estimate: float | None = None

    def __post_init__(self):
        # a nonlinear inverse hands u_d, x_d over as their samples (_LazyHermite): Drake's
        # PiecewisePolynomial is built on their first access (__getattr__), not in the call
        for name in ("u_d", "x_d"):
            value = self.__dict__.get(name)
            if isinstance(value, _LazyHermite):
                self.__dict__.setdefault("_lazy", {})[name] = self.__dict__.pop(name)

    def __getattr__(self, name):
        # only for what is not an attribute: u_d or x_d before their first access
        lazy = self.__dict__.get("_lazy")
        if lazy is None or name not in lazy:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        value = lazy[name].Build()  # kept by the _LazyHermite too: a copy gets the same object
        self.__dict__[name] = value
        return value

    @property
    def convergence_history(self):
        """Alias of :attr:`history`."""
        return self.history

    def MakeFeedforwardSource(self) -> TrajectorySource:
        """A ``TrajectorySource`` of ``u_d`` (holds the end values outside the window)."""
        src = TrajectorySource(self.u_d)
        src.set_name("u_d")
        return src

    def MakeDesiredStateSource(self) -> TrajectorySource:
        """A ``TrajectorySource`` of ``x_d`` (holds the end values outside the window)."""
        src = TrajectorySource(self.x_d)
        src.set_name("x_d")
        return src

    def Metrics(self, threshold: float = 0.01, num_samples: int = 20001) -> InverseMetrics:
        """Peak, L2 norm, pre- and post-actuation of ``u_d`` (see :class:`InverseMetrics`),
        evaluated on a uniform grid of ``num_samples`` points over the window.

        Parameters
        ----------
        threshold : float
            Relative level that counts as actuation, per input: the pre-actuation starts at the
            first grid time where ``|u_d - u_d(t_a)|`` reaches ``threshold`` times its maximum over
            the window, the post-actuation ends at the last one where ``|u_d - u_d(t_b)|`` is at
            least ``threshold`` times its maximum.
        num_samples : int
            Points of the uniform grid on ``window`` (both ends included); the L2 norm is the
            trapezoidal rule on this grid.

        Returns
        -------
        InverseMetrics
            Peaks in the units of ``u_d`` (N m, N); ``preactuation_s`` and ``postactuation_s``
            in [s], clipped at 0 (an input that settles inside ``[t0, tf]`` gives 0).
        """
        t_a, t_b = self.window
        t = np.linspace(t_a, t_b, num_samples)
        u = self.u_d.vector_values(t)
        peak = np.max(np.abs(u), axis=1)
        dt = t[1] - t[0]
        sq = np.sum(u**2, axis=0)
        l2 = float(np.sqrt(dt * (np.sum(sq) - 0.5 * (sq[0] + sq[-1]))))
        t0, tf = self.reference.t0, self.reference.tf
        pre, post = [], []
        for i in range(u.shape[0]):
            dev_a = np.abs(u[i] - u[i, 0])
            dev_b = np.abs(u[i] - u[i, -1])
            pk_a, pk_b = dev_a.max(), dev_b.max()
            first = t[np.argmax(dev_a >= threshold * pk_a)] if pk_a > 0 else t0
            last_idx = np.nonzero(dev_b >= threshold * pk_b)[0]
            last = t[last_idx[-1]] if pk_b > 0 and last_idx.size else tf
            # a duration: zero when the input settles inside the move
            pre.append(max(0.0, float(t0 - first)))
            post.append(max(0.0, float(last - tf)))
        estimate = None if self.error_estimate is None else float(self.error_estimate)
        return InverseMetrics([float(p) for p in peak], l2, pre, post,
                              num_samples=int(np.size(self.times)),
                              tolerance_table=list(self.info.get("tolerance_table", [])),
                              error_estimate=estimate)

    def ReportDict(self) -> dict:
        """The report's ``inverse`` object (DESIGN.md section 3)."""
        m = self.Metrics()
        return {
            "method": self.method,
            "iterations": int(self.iterations),
            "window": [float(self.window[0]), float(self.window[1])],
            "u_d_peak": m.u_d_peak,
            "u_d_l2": m.u_d_l2,
            "preactuation_s": m.preactuation_s,
            "postactuation_s": m.postactuation_s,
            "runtime_s": float(self.runtime_s),
            "residual": float(self.residual),
            # which zeros set the pre- and post-actuation times ([re, im], or None)
            "preview_zeros": self.info.get("preview_zeros"),
            "error_estimate": m.error_estimate,
        }
