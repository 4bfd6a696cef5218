"""ZPETC: the zero phase error tracking controller of Tomizuka (1987), the comparator of
discrete-time stable inversion.

M. Tomizuka, "Zero phase error tracking algorithm for digital control", ASME J. Dyn. Sys. Meas.
Control 109:65-68, 1987.  For the plant (in the paper: the closed loop)

    G(z^-1) = z^-d B(z^-1) / A(z^-1),      B(z^-1) = B^a(z^-1) B^u(z^-1),

with ``d`` the delay (here the relative degree), ``B^a`` the acceptable zeros (cancelled; inside
the circle of radius ``acceptable_radius``, default the unit circle) and
``B^u(z^-1) = b^u_0 + b^u_1 z^-1 + .. + b^u_s z^-s`` the unacceptable ones, the feedforward is

    u(k) = A(z^-1) B^u*(z^-1) / (B^a(z^-1) B^u(1)^2) y_d(k + d + s),

``B^u*(z^-1) = b^u_s + b^u_(s-1) z^-1 + .. + b^u_0 z^-s`` (``B^u(z)`` delayed by ``s`` samples):
the unstable zeros are replaced by their phase-cancelling mirror, normalized to unit static gain,
with a preview of ``d + s`` samples.  The tracking transfer function is

    y(k) / y_d(k) = B^u(z^-1) B^u(z) / B^u(1)^2,

real and non-negative on the unit circle (zero phase error), exact for a plant without
unacceptable zeros, and a low-pass gain error otherwise, which grows as the unacceptable zeros move
away from the unit circle.  (The paper's extension for zeros at ``z = -1``, where ``B^u(1)`` is
fine but the gain vanishes at the Nyquist frequency, is the same formula.)
"""

from dataclasses import dataclass

import numpy as np
import scipy.signal
from pydrake.systems.framework import Context, System
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from drake_stableinv.inversion.analysis import SelectPorts
from drake_stableinv.inversion.discrete_analysis import (
    InvariantZeros,
    LinearizeDiscreteAt,
    MakeDiscreteNormalForm,
)
from drake_stableinv.trajectories import AsReference

__all__ = ["MakeZpetc", "ZpetcFilter", "ZpetcInverse", "ZpetcResult"]


@dataclass
class ZpetcFilter:
    """The ZPETC feedforward filter of a SISO discrete-time plant.

    Attributes
    ----------
    numerator : (q,) ndarray
        Coefficients of ``A(z^-1) B^u*(z^-1)`` in ascending powers of ``z^-1``.
    denominator : (q',) ndarray
        Coefficients of ``B^a(z^-1) B^u(1)^2``.
    preview : int
        ``d + s``: ``u(k)`` uses ``y_d(k + d + s)``.
    delay : int
        ``d``, the relative degree.
    unacceptable : (s,) ndarray
        Coefficients ``b^u_0 = 1, .., b^u_s`` of ``B^u(z^-1)``.
    acceptable_zeros : (k,) complex ndarray
        The cancelled zeros (roots of ``B^a``).
    unacceptable_zeros : (s,) complex ndarray
        The zeros of ``B^u`` (``|z| >= acceptable_radius``).
    sample_period : float
        ``T`` [s].
    """

    numerator: np.ndarray
    denominator: np.ndarray
    preview: int
    delay: int
    unacceptable: np.ndarray
    acceptable_zeros: np.ndarray
    unacceptable_zeros: np.ndarray
    sample_period: float

    def Feedforward(self, y_d) -> np.ndarray:
        """ZPETC input for a sampled reference deviation that is at rest (zero) before it.

        Parameters
        ----------
        y_d : (K + preview,) array_like
            ``y_d(k) - y_d(0)`` at ``k = 0 .. K - 1 + preview`` (the filter starts at rest).

        Returns
        -------
        (K,) ndarray
            ``u(k) - u_eq``: the filter applied to ``y_d(k + preview)``.
        """
        y = np.asarray(y_d, dtype=float).reshape(-1)
        if y.size <= self.preview:
            raise ValueError(f"y_d needs more than preview = {self.preview} samples, got "
                             f"{y.size}")
        return scipy.signal.lfilter(self.numerator, self.denominator, y[self.preview:])

    def TrackingFilter(self) -> np.ndarray:
        """The two-sided FIR ``y(k) = sum_j c_j y_d(k + j)``, ``j = -s .. s``, of
        ``B^u(z^-1) B^u(z) / B^u(1)^2``.

        Returns
        -------
        (2 s + 1,) ndarray
            ``c_(-s) .. c_s`` (symmetric, summing to 1).
        """
        b = self.unacceptable
        return np.convolve(b, b[::-1]) / np.sum(b) ** 2

    def TrackingResponse(self, omega) -> np.ndarray:
        """``B^u(e^-jw) B^u(e^jw) / B^u(1)^2`` (real: zero phase), the closed-loop gain.

        Parameters
        ----------
        omega : (N,) array_like
            Frequencies [rad/sample], ``0 .. pi``.

        Returns
        -------
        (N,) ndarray
        """
        w = np.asarray(omega, dtype=float)
        b = self.unacceptable
        powers = np.exp(-1j * np.outer(w, np.arange(b.size)))
        return np.abs(powers @ b) ** 2 / np.sum(b) ** 2


def MakeZpetc(system: System, *, context: Context | None = None, input_port_index=None,
              output_port_index=None, sample_period: float | None = None,
              acceptable_radius: float = 1.0) -> ZpetcFilter:
    """The ZPETC filter of a SISO plant (Tomizuka 1987).

    Parameters
    ----------
    system : System
        A discrete-time system, or a continuous one with ``sample_period`` (exact zero-order
        hold); linearized at ``context``.
    context : Context, optional
        The operating point (default: zero state and input).
    input_port_index, output_port_index : int, str or None
        Ports (see :func:`SelectPorts`).
    sample_period : float, optional
        ``T`` [s] for a continuous plant.
    acceptable_radius : float
        Zeros with ``|z| < acceptable_radius`` are cancelled; the others are unacceptable
        (the paper also counts stable zeros near ``-1`` as unacceptable: pass e.g. 0.9).

    Returns
    -------
    ZpetcFilter

    Raises
    ------
    ValueError
        A plant that is not SISO, an unacceptable zero at ``z = 1`` (``B^u(1) = 0``), a bad
        ``acceptable_radius``.
    RelativeDegreeError
        The output is not reached by the input.
    """
    if not (np.isfinite(acceptable_radius) and acceptable_radius > 0):
        raise ValueError(f"acceptable_radius must be positive, got {acceptable_radius}")
    u_port, y_port = SelectPorts(system, input_port_index, output_port_index)
    if u_port.size() != 1 or y_port.size() != 1:
        raise ValueError(f"ZPETC is for single-input single-output plants; got {u_port.size()} "
                         f"inputs and {y_port.size()} outputs")
    lin = LinearizeDiscreteAt(system, context, u_port, y_port, sample_period=sample_period)
    nf = MakeDiscreteNormalForm(lin.A, lin.B, lin.C, lin.D)
    d = nf.relative_degree[0]
    b0 = float(nf.beta[0, 0])  # C A^(d-1) B (D for d = 0): the leading coefficient of B(z^-1)
    n = lin.A.shape[0]
    zeros = InvariantZeros(lin.A, lin.B, lin.C, lin.D, num_zeros=n - d)
    acceptable = zeros[np.abs(zeros) < acceptable_radius]
    bad = zeros[np.abs(zeros) >= acceptable_radius]
    b_u = np.real(np.poly(bad)) if bad.size else np.array([1.0])
    if abs(np.sum(b_u)) < 1e-12 * np.sum(np.abs(b_u)):
        raise ValueError("an unacceptable zero at z = 1: B^u(1) = 0, the ZPETC normalization is "
                         "undefined")
    b_a = b0 * (np.real(np.poly(acceptable)) if acceptable.size else np.array([1.0]))
    a = np.real(np.poly(np.linalg.eigvals(lin.A))) if n else np.array([1.0])
    s = b_u.size - 1
    return ZpetcFilter(
        numerator=np.convolve(a, b_u[::-1]), denominator=b_a * np.sum(b_u) ** 2, preview=d + s,
        delay=d, unacceptable=b_u, acceptable_zeros=acceptable, unacceptable_zeros=bad,
        sample_period=lin.sample_period)


@dataclass
class ZpetcResult:
    """A ZPETC feedforward on a sample window.

    Attributes
    ----------
    filter : ZpetcFilter
    times : (K,) ndarray
        Sample times ``offset + k T`` [s] of the window.
    u_samples : (1, K) ndarray
        The input (full, not a deviation).
    y_samples : (1, K) ndarray
        ``y_d`` at the samples.
    y_predicted : (1, K) ndarray
        The plant output the tracking filter predicts, ``y0 + sum_j c_j (y_d(k + j) - y0)``.
    u_d : PiecewisePolynomial
        Zero-order hold of ``u_samples`` (breaks at the sample times, one more at the end).
    x_start : (n,) ndarray
        The state at rest at the start (the equilibrium of ``context``).
    """

    filter: ZpetcFilter
    times: np.ndarray
    u_samples: np.ndarray
    y_samples: np.ndarray
    y_predicted: np.ndarray
    u_d: PiecewisePolynomial
    x_start: np.ndarray

    def MakeFeedforwardSource(self) -> TrajectorySource:
        """A ``TrajectorySource`` of the zero-order-hold ``u_d``.

        Returns
        -------
        TrajectorySource
            Named ``"u_zpetc"``.
        """
        src = TrajectorySource(self.u_d)
        src.set_name("u_zpetc")
        return src


def ZpetcInverse(system: System, y_d, window, *, context: Context | None = None,
                 input_port_index=None, output_port_index=None,
                 sample_period: float | None = None, acceptable_radius: float = 1.0
                 ) -> ZpetcResult:
    """The ZPETC feedforward of a rest-to-rest reference on the samples of ``window``.

    Parameters
    ----------
    system : System
        SISO plant, discrete-time or continuous with ``sample_period``.
    y_d : Reference or pydrake Trajectory
        Rest-to-rest reference starting at the output of ``context``.
    window : (t_a, t_b)
        Time span [s]; the samples ``offset + k T`` inside it (at least ``preview`` samples before the
        move, so that the filter starts at rest).
    context : Context, optional
        The start equilibrium.
    input_port_index, output_port_index : int, str or None
        Ports.
    sample_period : float, optional
        ``T`` [s] for a continuous plant.
    acceptable_radius : float
        See :func:`MakeZpetc`.

    Returns
    -------
    ZpetcResult

    Raises
    ------
    ValueError
        A window that does not start ``preview`` samples before the move, and the errors of
        :func:`MakeZpetc`.
    """
    zf = MakeZpetc(system, context=context, input_port_index=input_port_index,
                   output_port_index=output_port_index, sample_period=sample_period,
                   acceptable_radius=acceptable_radius)
    u_port, y_port = SelectPorts(system, input_port_index, output_port_index)
    lin = LinearizeDiscreteAt(system, context, u_port, y_port, sample_period=sample_period)
    ref = AsReference(y_d)
    T, offset = zf.sample_period, lin.sample_offset
    t_a, t_b = float(window[0]), float(window[1])
    k_a = int(np.ceil((t_a - offset) / T - 1e-9))
    k_b = int(np.floor((t_b - offset) / T + 1e-9))
    if ref.t0 < offset + (k_a + zf.preview) * T:
        raise ValueError(f"window {window} must start at least preview = {zf.preview} samples "
                         f"({zf.preview * T:g} s) before the move at t0 = {ref.t0:g} s")
    s = zf.unacceptable.size - 1
    ks = np.arange(k_a - s, k_b + zf.preview + 1)
    dy = ref.value(offset + ks.astype(float) * T)[0] - lin.y0[0]
    K = k_b - k_a + 1
    du = zf.Feedforward(dy[s:])[:K]
    c = zf.TrackingFilter()
    y_pred = lin.y0[0] + np.array([c @ dy[i:i + 2 * s + 1] for i in range(K)])
    times = offset + ks[s:s + K].astype(float) * T
    u = lin.u0[0] + du
    breaks = offset + np.append(ks[s:s + K], k_b + 1).astype(float) * T
    u_d = PiecewisePolynomial.ZeroOrderHold(breaks, np.append(u, u[-1])[None, :])
    return ZpetcResult(filter=zf, times=times, u_samples=u[None, :],
                       y_samples=(dy[s:s + K] + lin.y0[0])[None, :], y_predicted=y_pred[None, :],
                       u_d=u_d, x_start=lin.x0)
