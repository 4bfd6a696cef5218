"""The result of a stable inversion: ``(x_d, u_d)`` as Drake trajectories, plus diagnostics."""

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
        Desired state trajectory on ``window``.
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
