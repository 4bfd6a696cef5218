"""Relative degree, normal form and zero dynamics of a discrete-time (or sampled) linear system.

For ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k] + D u[k]`` (a Drake system with a periodic
discrete update, linearized at the context's state and input, or a continuous plant sampled through
a zero-order hold of period ``T``) this module computes

- the vector relative degree from the Markov parameters: ``r_i = 0`` if ``D_i != 0``, else the
  smallest ``r`` with ``C_i A^(r - 1) B != 0``, so that ``y_i[k + r_i] = L_i x[k] + beta_i u[k]``
  with ``L_i = C_i A^(r_i)`` and the decoupling matrix ``beta = [C_i A^(r_i - 1) B]`` (``D_i`` for
  ``r_i = 0``), the discrete counterpart of thesis (2.5), (2.12)-(2.13);
- the normal form ``xi = Xi x`` (``xi`` the outputs ``y_i[k], .., y_i[k + r_i - 1]``),
  ``eta = N^T x``, ``x = P xi + N eta`` and the zero dynamics ``eta[k+1] = A_zd eta[k] + E w[k]``
  with ``w = [xi; v]``, ``v_i[k] = y_i[k + r_i]`` (the discrete (2.25), (2.28)); the
  eigenvalues of ``A_zd`` are the invariant zeros (:func:`InvariantZeros` computes them
  independently from the Rosenbrock pencil);
- the dichotomy ``|z| < 1`` (stable, run forward) / ``|z| > 1`` (unstable, run backward) and the
  number of samples after which the inverse has decayed to a tolerance.

Sampled data: :func:`DiscretizeZeroOrderHold` is the exact zero-order-hold discretization
``Phi = exp(A T)``, ``Gamma = int_0^T exp(A s) ds B`` (one matrix exponential of an augmented
matrix).  It creates the sampling zeros of Astrom, Hagander and Sternby (1984): for relative degree
``r`` and fast sampling, ``r - 1`` zeros near the roots of the Euler-Frobenius polynomial
(``-1`` for ``r = 2``; ``-2 +- sqrt(3)`` for ``r = 3``, one of them outside the unit circle).
"""

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.systems.framework import Context, System
from pydrake.systems.primitives import AffineSystem

from drake_stableinv.exceptions import RelativeDegreeError
from drake_stableinv.inversion._inputs import FixInnerInputsFrom
from drake_stableinv.inversion._invariance import CheckTimeInvariant
from drake_stableinv.inversion.analysis import (
    Linearization,
    LinearizeAt,
    LinearNormalForm,
    SelectPorts,
    ZeroDynamicsReport,
    _ContextWithInputs,
)

__all__ = [
    "AnalyzeDiscreteZeroDynamics",
    "DiscreteLinearization",
    "DiscreteReportFromLinearization",
    "DiscreteZeroDynamicsReport",
    "DiscretizeZeroOrderHold",
    "GetDiscreteStateVector",
    "InvariantZeros",
    "IsDiscreteTimeSystem",
    "LinearizeDiscreteAt",
    "MakeDiscreteNormalForm",
    "SetDiscreteStateVector",
]


def IsDiscreteTimeSystem(system: System) -> bool:
    """Whether ``system`` has discrete state (then it is inverted on its sample grid).

    Parameters
    ----------
    system : pydrake.systems.framework.System

    Returns
    -------
    bool
        True when it (and so each of its contexts) has at least one discrete state group.
    """
    if not isinstance(system, System):
        return False
    # the groups its declarations (a Diagram: its subsystems') give every context of it
    return system.num_discrete_state_groups() > 0


def GetDiscreteStateVector(context: Context) -> np.ndarray:
    """The discrete state of ``context`` as one vector (its groups concatenated in index order).

    Parameters
    ----------
    context : Context
        Of a system with discrete state (a Diagram of several discrete systems has several
        groups).

    Returns
    -------
    (n,) ndarray
    """
    groups = [context.get_discrete_state(i).CopyToVector()
              for i in range(context.num_discrete_state_groups())]
    return np.concatenate(groups) if groups else np.zeros(0)


def SetDiscreteStateVector(context: Context, x) -> None:
    """Set the discrete state of ``context`` from one vector (groups in index order), e.g. the
    state ``result.x_d.value(t_a)`` of a discrete-time stable inverse.

    Parameters
    ----------
    context : Context
        Of a system with discrete state (modified in place).
    x : (n,) array_like
        The concatenated discrete state.

    Raises
    ------
    ValueError
        ``x`` does not have the size of the discrete state, or is not finite.
    """
    x = np.asarray(x, dtype=float).reshape(-1)
    sizes = [context.get_discrete_state(i).size()
             for i in range(context.num_discrete_state_groups())]
    if x.size != sum(sizes):
        raise ValueError(f"the discrete state has {sum(sizes)} entries (groups {sizes}); got "
                         f"{x.size}")
    if not np.all(np.isfinite(x)):
        raise ValueError("the discrete state must be finite")
    offset = 0
    for i, size in enumerate(sizes):
        context.SetDiscreteState(i, x[offset:offset + size])
        offset += size


def DiscretizeZeroOrderHold(A, B, sample_period: float):
    """Exact zero-order-hold discretization of ``xdot = A x + B u``.

    ``Phi = exp(A T)`` and ``Gamma = int_0^T exp(A s) ds B`` from one matrix exponential of the
    augmented matrix ``[[A, B], [0, 0]] T`` (Van Loan): ``x[k+1] = Phi x[k] + Gamma u[k]`` is the
    continuous flow over one period under the held input, with no integration error.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    sample_period : float
        ``T`` [s], positive.

    Returns
    -------
    Phi : (n, n) ndarray
    Gamma : (n, m) ndarray
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    F = scipy.linalg.expm(M * float(sample_period))
    return F[:n, :n], F[:n, n:]


def InvariantZeros(A, B, C, D=None, *, num_zeros: int | None = None) -> np.ndarray:
    """Invariant zeros of ``(A, B, C, D)``: the finite generalized eigenvalues of the Rosenbrock
    system pencil ``[[A, B], [C, D]] - z [[I, 0], [0, 0]]`` (QZ, ``scipy.linalg.eig``).

    An independent computation of the zeros (the normal form gives them as the eigenvalues of
    ``A_zd``); the same for continuous and discrete time.  The pencil's infinite eigenvalues of
    a chain of length ``k`` (relative degree ``k``) are perturbed by round-off to finite values
    of size about ``eps^(-1/k)``: when the number of finite zeros is known (``n - sum(r)`` for a
    square system with vector relative degree ``r``), pass it as ``num_zeros`` and the
    ``num_zeros`` eigenvalues of smallest modulus are returned; otherwise eigenvalues with
    ``|beta| <= 1e-10 |alpha| / ||S||`` count as infinite.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    C : (m, n) array_like
    D : (m, m) array_like, optional
        Default zero.
    num_zeros : int, optional
        The number of finite zeros.

    Returns
    -------
    (k,) complex ndarray
        Sorted by real, then imaginary part.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    C = np.asarray(C, dtype=float).reshape(-1, n)
    m, p = B.shape[1], C.shape[0]
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float).reshape(p, m)
    S = np.block([[A, B], [C, D]])
    E = np.zeros_like(S)
    E[:n, :n] = np.eye(n)
    alpha, beta = scipy.linalg.eig(S, E, right=False, homogeneous_eigvals=True)
    if num_zeros is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            size = np.where(np.abs(beta) > 0, np.abs(alpha) / np.abs(beta), np.inf)
        keep = np.argsort(size, kind="stable")[:int(num_zeros)]
        z = (alpha[keep] / beta[keep]).astype(complex)
    else:
        scale = max(1.0, np.linalg.norm(S, 2))
        finite = np.abs(beta) > 1e-10 * np.abs(alpha) / scale
        z = (alpha[finite] / beta[finite]).astype(complex)
    return z[np.lexsort((z.imag, z.real))]


@dataclass
class DiscreteLinearization(Linearization):
    """``x[k+1] - x0 = A (x[k] - x0) + B (u[k] - u0) + f0``, ``y = C (x - x0) + D (u - u0) + y0``
    on the sample grid ``t_k = sample_offset + k sample_period``.

    Attributes
    ----------
    A, B, C, D : ndarray
        Jacobians of the discrete update and the output at ``(x0, u0)``; shapes ``(n, n)``,
        ``(n, m)``, ``(p, n)``, ``(p, m)``.
    x0 : (n,) ndarray
        State of the expansion point (the discrete state, groups concatenated).
    u0 : (m,) ndarray
    y0 : (p,) ndarray
        Output at ``(x0, u0)``.
    f0 : (n,) ndarray
        ``x[k+1] - x[k]`` at ``(x0, u0)`` (zero at an equilibrium); for sampled data the
        continuous ``xdot`` at ``(x0, u0)``.
    sample_period : float
        ``T`` [s].
    sample_offset : float
        Time [s] of the sample ``k = 0`` (Drake's periodic-event offset; 0 for ``LinearSystem``
        and ``DiscreteTimeApproximation``).
    continuous : Linearization or None
        For sampled data, the continuous linearization that was discretized (the plant between
        the samples); None for a discrete-time system.
    """

    sample_period: float = 0.0
    sample_offset: float = 0.0
    continuous: Linearization | None = None


def _CheckDiscreteSystem(system, context):
    """``(period, offset)`` of a system updated by one periodic discrete event; ``ValueError``
    for hybrid systems, abstract state or other update schedules."""
    if context.num_continuous_states() > 0:
        raise ValueError(
            f"system {system.get_name()!r} has both continuous and discrete state (a hybrid "
            "system); invert a continuous plant with sample_period=T (the exact zero-order hold) "
            "or a fully discrete plant (e.g. DiscreteTimeApproximation(plant, T))")
    if context.num_abstract_states() > 0:
        raise ValueError(f"system {system.get_name()!r} has abstract state; stable inversion "
                         "needs numeric discrete state")
    attribute = system.GetUniquePeriodicDiscreteUpdateAttribute()
    if attribute is None:
        raise ValueError(
            f"system {system.get_name()!r} has discrete state but no unique periodic discrete "
            "update (all discrete states must be updated by one periodic event, as in a "
            "LinearSystem with time_period > 0 or DiscreteTimeApproximation)")
    return float(attribute.period_sec()), float(attribute.offset_sec())


def _LinearizeDiscreteSystem(system, context, u_port, y_port):
    """:class:`DiscreteLinearization` of a discrete-time system (AutoDiff of the periodic update
    and the output; the matrices of a discrete ``AffineSystem`` / ``LinearSystem`` directly)."""
    if context is not None and not isinstance(context, Context):
        raise ValueError(f"context must be a Drake Context, got {type(context).__name__}")
    context = _ContextWithInputs(system, context)
    period, offset = _CheckDiscreteSystem(system, context)
    x0 = GetDiscreteStateVector(context)
    u0 = np.asarray(u_port.Eval(context), dtype=float).copy()
    if not (np.all(np.isfinite(x0)) and np.all(np.isfinite(u0))):
        raise ValueError("context: the state or the input value contains non-finite values")
    y0 = np.asarray(y_port.Eval(context), dtype=float).copy()
    n, m, p = x0.size, u0.size, y0.size
    if isinstance(system, AffineSystem) and system.time_period() > 0:
        A = np.asarray(system.A(), dtype=float).reshape(n, n)
        B = np.asarray(system.B(), dtype=float).reshape(n, m)
        C = np.asarray(system.C(), dtype=float).reshape(p, n)
        D = np.asarray(system.D(), dtype=float).reshape(p, m)
        x_next = A @ x0 + B @ u0 + np.asarray(system.f0(), dtype=float).reshape(n)
    else:
        try:
            ad = system.ToAutoDiffXd()
        except RuntimeError as err:
            raise ValueError(
                f"cannot linearize system {system.get_name()!r}: {err}. The system must convert "
                "to AutoDiffXd") from err
        ad_context = ad.CreateDefaultContext()
        ad_context.SetTimeStateAndParametersFrom(context)
        for i in range(system.num_input_ports()):
            if i != u_port.get_index():
                ad.get_input_port(i).FixValue(ad_context, system.get_input_port(i).Eval(context))
        FixInnerInputsFrom(system, context, ad, ad_context)
        xu = InitializeAutoDiff(np.concatenate([x0, u0]))[:, 0]
        _SetDiscreteStateAutoDiff(ad_context, xu[:n])
        ad.get_input_port(u_port.get_index()).FixValue(ad_context, xu[n:])
        try:
            values = ad.EvalUniquePeriodicDiscreteUpdate(ad_context)
            y = ad.get_output_port(y_port.get_index()).Eval(ad_context)
        except RuntimeError as err:
            raise ValueError(f"cannot evaluate the discrete update of {system.get_name()!r} in "
                             f"AutoDiffXd: {err}") from err
        nxt = np.concatenate([values.get_vector(i).CopyToVector()
                              for i in range(values.num_groups())])
        J = _Gradient(nxt, n + m)
        A, B = J[:, :n], J[:, n:]
        Jy = _Gradient(y, n + m)
        C, D = Jy[:, :n], Jy[:, n:]
        x_next = np.asarray(ExtractValue(nxt), dtype=float).reshape(n)
    CheckTimeInvariant(system, context, u_port, y_port, discrete=True)
    return DiscreteLinearization(A, B, C, D, x0, u0, y0, x_next - x0, sample_period=period,
                                 sample_offset=offset)


def _Gradient(values, size):
    """``(len(values), size)`` Jacobian of AutoDiff ``values`` (zeros where no derivatives)."""
    values = np.asarray(values).reshape(-1)
    if values.size == 0:
        return np.zeros((0, size))
    J = np.asarray(ExtractGradient(values), dtype=float)
    if J.shape[1] == 0:  # constant outputs carry no derivatives
        return np.zeros((values.size, size))
    return J.reshape(values.size, size)


def _SetDiscreteStateAutoDiff(context, x):
    """:func:`SetDiscreteStateVector` for an AutoDiffXd context (no size or finiteness checks)."""
    offset = 0
    for i in range(context.num_discrete_state_groups()):
        size = context.get_discrete_state(i).size()
        context.SetDiscreteState(i, x[offset:offset + size])
        offset += size


def LinearizeDiscreteAt(system: System, context: Context | None, u_port, y_port, *,
                        sample_period: float | None = None) -> DiscreteLinearization:
    """Discrete-time linearization of ``system`` at ``context``.

    A system with discrete state is linearized on its own sample grid (AutoDiff of its periodic
    update, so a ``Diagram`` of discrete systems and ``DiscreteTimeApproximation`` of a
    nonlinear plant work too); a continuous system is linearized (:func:`LinearizeAt`) and
    discretized exactly with a zero-order hold of period ``sample_period``.

    Parameters
    ----------
    system : System
        Discrete-time (one periodic discrete update, no continuous state), or continuous-time
        with ``sample_period``.
    context : Context or None
        State and input of the expansion point (default: zero state and input).
    u_port, y_port : InputPort, OutputPort
        Ports of ``system`` (see :func:`SelectPorts`).
    sample_period : float, optional
        ``T`` [s] of the zero-order hold for a continuous plant; for a discrete plant it may be
        given only if it equals the plant's own period.

    Returns
    -------
    DiscreteLinearization

    Raises
    ------
    ValueError
        A non-positive or non-finite ``sample_period``; a discrete plant with another period; a
        continuous plant without ``sample_period``; hybrid systems; non-finite values.
    """
    if sample_period is not None:
        try:
            sample_period = float(sample_period)
        except (TypeError, ValueError) as err:
            raise ValueError(f"sample_period must be a number, got {sample_period!r}") from err
        if not (np.isfinite(sample_period) and sample_period > 0):
            raise ValueError(f"sample_period must be positive and finite, got {sample_period}")
    if IsDiscreteTimeSystem(system):
        lin = _LinearizeDiscreteSystem(system, context, u_port, y_port)
        if sample_period is not None and abs(sample_period - lin.sample_period) > (
                1e-12 * lin.sample_period):
            raise ValueError(
                f"system {system.get_name()!r} is discrete-time with period "
                f"{lin.sample_period:g} s; sample_period={sample_period:g} s differs (omit "
                "sample_period for a discrete-time system)")
    else:
        if sample_period is None:
            raise ValueError(f"system {system.get_name()!r} is continuous-time; pass "
                             "sample_period=T for its zero-order-hold discretization")
        cont = LinearizeAt(system, context, u_port, y_port)
        Phi, Gamma = DiscretizeZeroOrderHold(cont.A, cont.B, sample_period)
        lin = DiscreteLinearization(Phi, Gamma, cont.C, cont.D, cont.x0, cont.u0, cont.y0,
                                    cont.f0, sample_period=sample_period, sample_offset=0.0,
                                    continuous=cont)
    for name, M in (("A", lin.A), ("B", lin.B), ("C", lin.C), ("D", lin.D)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"the discrete linearization has non-finite entries in {name}")
    return lin


def MakeDiscreteNormalForm(A, B, C, D=None, *, rtol=1e-9) -> LinearNormalForm:
    """Normal form of the discrete-time ``(A, B, C, D)`` from its Markov parameters.

    The fields of the returned :class:`LinearNormalForm` have their discrete meaning:
    ``y_i[k + r_i] = L_i x[k] + beta_i u[k]``, ``eta[k+1] = A_zd eta[k] + E w[k]`` with
    ``w = [xi; v]``, ``xi`` the rows ``y_i[k + j]`` (``j < r_i``, ordered output by output),
    ``v_i = y_i[k + r_i]``; ``Input(x, v)`` is ``u[k] = beta^-1 (v[k] - L x[k])``.  An output
    with a direct feedthrough (``D_i != 0``) has ``r_i = 0``.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    C : (m, n) array_like
    D : (m, m) array_like, optional
        Default zero.
    rtol : float
        Relative tolerance of the decisions (a Markov parameter counts as zero; singular
        decoupling matrix).

    Returns
    -------
    LinearNormalForm

    Raises
    ------
    RelativeDegreeError
        Non-square system, an output that no input reaches (``D_i = 0`` and ``C_i A^k B = 0``
        for all ``k < n``), or a singular decoupling matrix.
    """
    A = np.atleast_2d(np.asarray(A, dtype=float))
    n = A.shape[0]
    B = np.asarray(B, dtype=float).reshape(n, -1)
    C = np.asarray(C, dtype=float).reshape(-1, n)
    m, p = B.shape[1], C.shape[0]
    if p != m:
        raise RelativeDegreeError(
            f"stable inversion needs as many inputs as outputs; the system has {m} inputs and "
            f"{p} outputs")
    D = np.zeros((p, m)) if D is None else np.asarray(D, dtype=float).reshape(p, m)
    scale_a = max(np.linalg.norm(A, 2), 1e-300)
    scale_b = max(np.linalg.norm(B, 2), 1e-300)
    scale_d = max(np.linalg.norm(C, 2) * scale_b, np.abs(D).max(), 1e-300)
    eps = np.finfo(float).eps
    r, rows_xi, rows_beta, rows_L = [], [], [], []
    for i in range(m):
        if np.linalg.norm(D[i]) > rtol * scale_d:
            r.append(0)
            rows_beta.append(D[i])
            rows_L.append(C[i])
            continue
        row = C[i].copy()
        scale_c = max(np.linalg.norm(row), 1e-300)
        found = None
        chain = []
        for k in range(1, n + 1):
            chain.append(row.copy())
            markov = row @ B  # the Markov parameter C_i A^(k-1) B
            noise = max(rtol * 0.1 * np.linalg.norm(row) * scale_b,
                        1e3 * eps * scale_c * scale_a ** (k - 1) * scale_b)
            if np.linalg.norm(markov) > noise:
                found = k
                break
            row = row @ A
        if found is None:
            raise RelativeDegreeError(
                f"output {i} is not affected by any input (D_i = 0 and the Markov parameters "
                "C_i A^k B = 0 for all k < n): the relative degree is not defined")
        r.append(found)
        rows_xi.extend(chain)
        rows_beta.append(row @ B)
        rows_L.append(row @ A)
    Xi = np.array(rows_xi).reshape(-1, n)
    beta = np.array(rows_beta).reshape(m, m)
    L = np.array(rows_L).reshape(m, n)
    cond = np.linalg.cond(beta)
    if not np.isfinite(cond) or cond > 1.0 / (rtol * 1e-3):
        raise RelativeDegreeError(
            f"the decoupling matrix beta = [C_i A^(r_i-1) B] is singular (condition number "
            f"{cond:.3g}) for relative degrees {tuple(r)}: the vector relative degree is not "
            "defined. Choose other outputs, or delay an input (dynamic extension) so that beta "
            "is invertible")
    rho = Xi.shape[0]
    if rho and np.linalg.matrix_rank(Xi) < rho:
        raise RelativeDegreeError("the output samples xi = Xi x are linearly dependent")
    N = scipy.linalg.null_space(Xi) if 0 < rho < n else (np.eye(n) if rho == 0 else
                                                          np.zeros((n, 0)))
    P = np.linalg.pinv(Xi) if rho else np.zeros((n, 0))
    beta_inv = np.linalg.inv(beta)
    A_cl = A - B @ (beta_inv @ L)
    A_zd = N.T @ A_cl @ N
    E = np.hstack([N.T @ A_cl @ P, N.T @ B @ beta_inv])
    return LinearNormalForm(tuple(int(k) for k in r), Xi, N, P, beta, L, A_zd, E)


def _SplitInsideUnitCircle(A_zd):
    """Ordered real Schur form of ``A_zd`` with the eigenvalues inside the unit circle first,
    block-diagonalized by a Sylvester equation: ``(V, Vinv, A_s, A_u)``,
    ``Vinv A_zd V = diag(A_s, A_u)``."""
    k = A_zd.shape[0]
    if k == 0:
        return np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0))
    T, Q, ns = scipy.linalg.schur(A_zd, output="real", sort="iuc")
    T11, T12, T22 = T[:ns, :ns], T[:ns, ns:], T[ns:, ns:]
    X = scipy.linalg.solve_sylvester(T11, -T22, -T12) if 0 < ns < k else np.zeros((ns, k - ns))
    W = np.eye(k)
    W[:ns, ns:] = X
    Winv = np.eye(k)
    Winv[:ns, ns:] = -X
    return Q @ W, Winv @ Q.T, T11.copy(), T22.copy()


@dataclass
class DiscreteZeroDynamicsReport(ZeroDynamicsReport):
    """Zero dynamics of a discrete-time (or sampled) system linearized at a state and input.

    The fields of :class:`ZeroDynamicsReport` with their discrete meaning: the eigenvalues are
    the invariant zeros ``z`` of the discrete system, stable means ``|z| < 1``, hyperbolic means
    no ``z`` on the unit circle (within ``hyperbolicity_tolerance`` of ``|z| = 1``).

    Attributes
    ----------
    relative_degree : tuple of int
        Vector relative degree from the Markov parameters (0 for an output with feedthrough).
    eigenvalues : (n - rho,) complex ndarray
        Invariant zeros ``z`` (eigenvalues of ``A_zd``), sorted by real part.
    num_stable, num_unstable : int
        Zeros with ``|z| < 1`` / ``|z| > 1`` (beyond the tolerance).
    is_hyperbolic : bool
        No zero on the unit circle.
    decoupling_matrix : (m, m) ndarray
        ``beta``.
    normal_form : LinearNormalForm
        From :func:`MakeDiscreteNormalForm`.
    linearization : DiscreteLinearization
    hyperbolicity_tolerance : float
        Absolute tolerance on ``| |z| - 1 |``.
    sample_period : float
        ``T`` [s].
    sample_offset : float
        Time [s] of the sample ``k = 0``.
    """

    sample_period: float = 0.0
    sample_offset: float = 0.0

    @property
    def unit_circle_eigenvalues(self) -> np.ndarray:
        """The zeros on (or numerically at) the unit circle, which violate hyperbolicity."""
        ev = self.eigenvalues
        return ev[np.abs(np.abs(ev) - 1.0) <= self.hyperbolicity_tolerance]

    @property
    def imaginary_axis_eigenvalues(self) -> np.ndarray:
        """For a discrete-time system: the zeros on the unit circle (:attr:`unit_circle_eigenvalues`)."""
        return self.unit_circle_eigenvalues

    @property
    def slowest_unstable_rate(self) -> float:
        """``min ln|z_u| / T`` [1/s] over the unstable zeros (``inf`` without any)."""
        mag = np.abs(self.eigenvalues)
        mag = mag[mag > 1.0 + self.hyperbolicity_tolerance]
        return float(np.log(mag.min()) / self.sample_period) if mag.size else np.inf

    @property
    def slowest_stable_rate(self) -> float:
        """``min -ln|z_s| / T`` [1/s] over the stable zeros (``inf`` without any, or when they
        are all at ``z = 0``)."""
        mag = np.abs(self.eigenvalues)
        mag = mag[mag < 1.0 - self.hyperbolicity_tolerance]
        if not mag.size or mag.max() == 0.0:
            return np.inf
        return float(-np.log(mag.max()) / self.sample_period)

    def preview_samples(self, tol: float = 1e-8) -> tuple[int, int]:
        """Samples of pre- and post-actuation after which the inverse has decayed to ``tol``.

        ``K_pre = ceil(ln(1/tol) / ln min|z_u|)`` (the unstable part runs backward before the
        move) and ``K_post = ceil(ln(1/tol) / -ln max|z_s|)``; zero without unstable (stable)
        zeros.  An estimate from the slowest zero (defective zeros decay more slowly; the
        inverse checks the decay and lengthens its window).

        Parameters
        ----------
        tol : float
            Relative decay, ``0 < tol < 1``.

        Returns
        -------
        (K_pre, K_post) : tuple of int

        Raises
        ------
        ValueError
            ``tol`` outside ``(0, 1)``, or zeros on the unit circle (no finite preview).
        """
        if not 0.0 < tol < 1.0:
            raise ValueError(f"tol must be in (0, 1), got {tol}")
        if not self.is_hyperbolic:
            raise ValueError("zeros on the unit circle: the inverse does not decay")
        decades = np.log(1.0 / tol)
        su = self.slowest_unstable_rate * self.sample_period
        ss = self.slowest_stable_rate * self.sample_period
        return (int(np.ceil(decades / su - 1e-9)) if np.isfinite(su) else 0,
                int(np.ceil(decades / ss - 1e-9)) if np.isfinite(ss) else 0)

    def preview_time(self, tol: float = 1e-8) -> tuple[float, float]:
        """Pre- and post-actuation times [s]: :meth:`preview_samples` times ``T`` (``inf``
        when not hyperbolic).

        Parameters
        ----------
        tol : float
            Relative decay, ``0 < tol < 1``.

        Returns
        -------
        (T_pre, T_post) : tuple of float
        """
        if not 0.0 < tol < 1.0:
            raise ValueError(f"tol must be in (0, 1), got {tol}")
        if not self.is_hyperbolic:
            return (np.inf, np.inf)
        pre, post = self.preview_samples(tol)
        return (pre * self.sample_period, post * self.sample_period)

    def split(self):
        """Block-diagonal split of the zero dynamics into ``|z| < 1`` and ``|z| > 1``.

        Returns
        -------
        V, Vinv : ndarray
            ``Vinv A_zd V = diag(A_s, A_u)``; ``eta = V z``, ``z = [z_s; z_u]``.
        A_s, A_u : ndarray
        """
        return _SplitInsideUnitCircle(self.normal_form.A_zd)


def DiscreteReportFromLinearization(lin: DiscreteLinearization,
                                    hyperbolicity_tolerance=None) -> DiscreteZeroDynamicsReport:
    """:class:`DiscreteZeroDynamicsReport` of a :class:`DiscreteLinearization`.

    Parameters
    ----------
    lin : DiscreteLinearization
        ``(A, B, C, D)`` of the discrete system at an equilibrium.
    hyperbolicity_tolerance : float, optional
        ``| |z| - 1 |`` below which a zero counts as on the unit circle (default
        ``1e-8 * max(1, ||A_zd||)``).

    Returns
    -------
    DiscreteZeroDynamicsReport

    Raises
    ------
    RelativeDegreeError
        ``(A, B, C, D)`` has no vector relative degree.
    """
    nf = MakeDiscreteNormalForm(lin.A, lin.B, lin.C, lin.D)
    ev = np.linalg.eigvals(nf.A_zd).astype(complex) if nf.A_zd.size else np.zeros(0, complex)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    if hyperbolicity_tolerance is None:
        scale = max(1.0, np.linalg.norm(nf.A_zd, 2) if nf.A_zd.size else 1.0)
        hyperbolicity_tolerance = 1e-8 * scale
    tol = float(hyperbolicity_tolerance)
    if not (np.isfinite(tol) and tol >= 0):
        raise ValueError(f"hyperbolicity_tolerance must be >= 0, got {hyperbolicity_tolerance}")
    mag = np.abs(ev)
    ns = int(np.sum(mag < 1.0 - tol))
    nu = int(np.sum(mag > 1.0 + tol))
    return DiscreteZeroDynamicsReport(
        relative_degree=nf.relative_degree, eigenvalues=ev, num_stable=ns, num_unstable=nu,
        is_hyperbolic=ns + nu == ev.size, decoupling_matrix=nf.beta, normal_form=nf,
        linearization=lin, hyperbolicity_tolerance=tol, sample_period=lin.sample_period,
        sample_offset=lin.sample_offset)


def AnalyzeDiscreteZeroDynamics(system: System, context: Context | None = None,
                                input_port_index=None, output_port_index=None, *,
                                sample_period: float | None = None,
                                hyperbolicity_tolerance: float | None = None,
                                ) -> DiscreteZeroDynamicsReport:
    """Relative degree and zero dynamics of a discrete-time system, or of a continuous plant
    sampled through a zero-order hold.

    :func:`~drake_stableinv.inversion.analysis.AnalyzeZeroDynamics` calls this for a system with
    discrete state or when ``sample_period`` is given.

    Parameters
    ----------
    system : pydrake.systems.framework.System
        A discrete-time system (``LinearSystem`` / ``AffineSystem`` with ``time_period > 0``, a
        ``Diagram`` of them, ``DiscreteTimeApproximation`` of a plant, a ``LeafSystem`` with one
        periodic discrete update) that converts to AutoDiffXd, or a continuous-time system with
        ``sample_period``.
    context : Context, optional
        State and input at which to linearize (default: zero state and input).
    input_port_index, output_port_index : int, str or None
        The input ``u`` and output ``y``; see :func:`SelectPorts`.
    sample_period : float, optional
        ``T`` [s] of the zero-order hold of a continuous plant.
    hyperbolicity_tolerance : float, optional
        ``| |z| - 1 |`` below which a zero counts as on the unit circle.

    Returns
    -------
    DiscreteZeroDynamicsReport

    Raises
    ------
    RelativeDegreeError
        The vector relative degree is not defined.
    ValueError
        Bad ports, non-finite values, a bad ``sample_period``, hybrid systems.
    """
    u_port, y_port = SelectPorts(system, input_port_index, output_port_index)
    lin = LinearizeDiscreteAt(system, context, u_port, y_port, sample_period=sample_period)
    return DiscreteReportFromLinearization(lin, hyperbolicity_tolerance)
