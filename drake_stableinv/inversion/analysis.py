"""Relative degree, normal form and zero dynamics of a (linearized) Drake system.

For ``xdot = A x + B u``, ``y = C x`` (the linearization at the context's state and input) this
module computes the vector relative degree ``r`` (thesis (2.5), (2.12)-(2.13)), the decoupling
matrix ``beta = [C_i A^(r_i - 1) B]`` (2.13), the normal-form coordinates (2.14)-(2.18)

    xi  = Xi x           (the outputs and their first r_i - 1 derivatives, (2.14))
    eta = N^T x          (an orthonormal basis N of ker Xi),      x = P xi + N eta,

and the linearized zero dynamics ``eta' = A_zd eta`` (2.28) whose eigenvalues are the invariant
zeros of ``(A, B, C)``.  With ``w = [xi; y^(r)]`` the reference dynamics (2.25) of the linear
system is ``eta' = A_zd eta + E w`` and the inverse input (2.24) is
``u = beta^-1 (y^(r) - L x)`` with ``L = [C_i A^(r_i)]``.

Hyperbolicity (Assumption 3), the stable / unstable split (by an ordered real Schur
decomposition, not eigenvectors) and the preview time needed for a decay to a tolerance are
reported by :class:`ZeroDynamicsReport`.
"""

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiffTuple
from pydrake.systems.framework import Context, PortDataType, System

from drake_stableinv._limits import CheckContext, CheckPortIndex
from drake_stableinv.exceptions import NotHyperbolicError, RelativeDegreeError
from drake_stableinv.inversion._inputs import FixAllInputsFrom
from drake_stableinv.inversion._invariance import CheckTimeInvariant
from drake_stableinv.inversion.windows import TOLERANCES, _PreviewTable

__all__ = [
    "AnalyzeZeroDynamics",
    "ZeroDynamicsReport",
    "LinearNormalForm",
    "MakeLinearNormalForm",
    "LinearizeAt",
    "Linearization",
    "SelectPorts",
    "ReportFromLinearization",
]


def SelectPorts(system: System, input_port_index=None, output_port_index=None):
    """Resolve the input and output port used for inversion.

    Parameters
    ----------
    system : pydrake.systems.framework.System
    input_port_index, output_port_index : int, str, port index, or None
        An index or a port name.  ``None`` selects the only port, or the port named ``"u"`` /
        ``"y"`` when there are several.

    Returns
    -------
    (InputPort, OutputPort)

    Raises
    ------
    ValueError
        A port does not exist or the choice is ambiguous.
    """
    if not isinstance(system, System):
        raise ValueError(f"system must be a Drake System, got {type(system).__name__}")

    def pick(kind, count, get, by_name, has_name, index, default_name):
        if count == 0:
            raise ValueError(f"system {system.get_name()!r} has no {kind} port")

        def names():  # for the messages only
            return [get(i).get_name() for i in range(count)]

        if index is None:
            if count == 1:
                return get(0)
            if has_name(default_name):
                return by_name(default_name)
            raise ValueError(
                f"system has {count} {kind} ports {names()}; pass {kind}_port_index "
                "(an index or a name)"
            )
        if isinstance(index, str):
            if not has_name(index):
                raise ValueError(
                    f"{kind}_port_index: no {kind} port named {index!r}; ports: {names()}")
            return by_name(index)
        i = CheckPortIndex(index, f"{kind}_port_index")
        if not 0 <= i < count:
            raise ValueError(f"{kind}_port_index {i} out of range; the system has ports {names()}")
        return get(i)

    u_port = pick(
        "input",
        system.num_input_ports(),
        system.get_input_port,
        system.GetInputPort,
        system.HasInputPort,
        input_port_index,
        "u",
    )
    y_port = pick(
        "output",
        system.num_output_ports(),
        system.get_output_port,
        system.GetOutputPort,
        system.HasOutputPort,
        output_port_index,
        "y",
    )
    return u_port, y_port


@dataclass
class Linearization:
    """``xdot = A (x - x0) + B (u - u0) + f0``, ``y = C (x - x0) + D (u - u0) + y0``.

    Attributes
    ----------
    A, B, C, D : ndarray
        Jacobians at ``(x0, u0)``; shapes ``(n, n)``, ``(n, m)``, ``(p, n)``, ``(p, m)``.
    x0 : (n,) ndarray
    u0 : (m,) ndarray
    y0 : (p,) ndarray
        Output at ``(x0, u0)``.
    f0 : (n,) ndarray
        ``xdot`` at ``(x0, u0)`` (zero at an equilibrium).
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    x0: np.ndarray
    u0: np.ndarray
    y0: np.ndarray
    f0: np.ndarray


def _NotHyperbolic(where, bad, tail=""):
    """The ``NotHyperbolicError`` for the zero-dynamics eigenvalues ``bad`` on the imaginary axis."""
    return NotHyperbolicError(
        f"the zero dynamics is not hyperbolic{where}: eigenvalues "
        + ", ".join(f"{v.real:.6g}{v.imag:+.6g}j" for v in bad)
        + " lie on the imaginary axis" + tail, bad)


def _ContextWithInputs(system, context):
    """A copy of ``context`` (None: a default context) with every unset vector-valued input port
    fixed to zero; abstract-valued ones (a MultibodyPlant's ``geometry_query``) are left alone."""
    context = system.CreateDefaultContext() if context is None else context.Clone()
    for i in range(system.num_input_ports()):
        port = system.get_input_port(i)
        if port.get_data_type() != PortDataType.kVectorValued:
            continue
        if not port.HasValue(context):
            port.FixValue(context, np.zeros(port.size()))
    return context


def _UnconnectedPortError(system, err):
    """A ``ValueError`` for a Drake evaluation error ``err`` that names an unconnected
    abstract-valued input port of ``system`` (or None when ``err`` is about something else)."""
    text = str(err)
    for i in range(system.num_input_ports()):
        port = system.get_input_port(i)
        if port.get_data_type() == PortDataType.kVectorValued:
            continue
        if port.get_name() in text:
            return ValueError(
                f"evaluating system {system.get_name()!r} needs its abstract input port "
                f"{port.get_name()!r}, which is not connected ({text.strip()}). Fix a value of "
                "that port in the context, or invert the Diagram that connects it (e.g. a "
                "MultibodyPlant with its SceneGraph)")
    return None


def _PrepareContext(system, context, u_port):
    """A context of ``system`` with the inversion input fixed (zero if it was not)."""
    if context is not None and not isinstance(context, Context):
        raise ValueError(f"context must be a Drake Context, got {type(context).__name__}")
    from drake_stableinv.inversion.mechanical_view import CheckMultibodyPlants

    CheckMultibodyPlants(system)
    CheckContext(system, context)
    context = _ContextWithInputs(system, context)
    x = context.get_continuous_state_vector().CopyToVector()
    if not np.all(np.isfinite(x)):
        raise ValueError("context: the state contains non-finite values")
    if u_port.get_data_type() != PortDataType.kVectorValued:
        raise ValueError(f"the inversion input {u_port.get_name()!r} must be vector-valued")
    u = u_port.Eval(context)
    if not np.all(np.isfinite(u)):
        raise ValueError("context: the input value contains non-finite values")
    if context.num_discrete_state_groups() > 0 or context.num_abstract_states() > 0:
        raise ValueError(
            "system has discrete or abstract state; stable inversion needs a continuous-time system"
        )
    return context


def LinearizeAt(system: System, context: Context | None, u_port, y_port) -> Linearization:
    """First-order Taylor approximation (AutoDiff) of ``system`` at ``context``.

    Parameters
    ----------
    system : System convertible to AutoDiffXd
    context : Context or None
        State and input of the expansion point (default: zero state and input).
    u_port, y_port : InputPort, OutputPort
        Ports of ``system`` (see :func:`SelectPorts`).

    Returns
    -------
    Linearization

    Raises
    ------
    ValueError
        A context the system cannot be linearized at (non-finite values, discrete state), or
        whose plant parameters move a point output
        (:func:`~drake_stableinv.multibody.CheckMultibodyOutputs`).
    TimeVaryingSystemError
        The system reads the time (:func:`~drake_stableinv.inversion._invariance.CheckTimeInvariant`).
    """
    from drake_stableinv.multibody import CheckMultibodyOutputs  # (imports this package)

    context = _PrepareContext(system, context, u_port)
    CheckMultibodyOutputs(system, context)
    x0 = context.get_continuous_state_vector().CopyToVector()
    u0 = np.asarray(u_port.Eval(context), dtype=float).copy()
    y0 = np.asarray(y_port.Eval(context), dtype=float).copy()
    try:
        xdot, y = _AutoDiffAt(system, context, u_port, y_port, x0, u0)
    except RuntimeError as err:
        port_error = _UnconnectedPortError(system, err)
        if port_error is not None:
            raise port_error from err
        raise ValueError(
            f"cannot linearize system {system.get_name()!r}: {err}. The system must convert to "
            "AutoDiffXd (e.g. a TemplateSystem plant) and be continuous-time"
        ) from err
    CheckTimeInvariant(system, context, u_port, y_port)
    n, m = x0.size, u0.size
    AB = _Gradient(xdot, n + m)
    CD = _Gradient(y, n + m)
    f0 = np.array([v.value() for v in xdot], dtype=float).reshape(n)
    # column-major, as Eigen's matrices come to numpy: the normal form's products (and so the
    # eigenvalues' last digits) depend on the memory order of A, B, C, D
    return Linearization(AB[:, :n].copy(order="F"), AB[:, n:].copy(order="F"),
                         CD[:, :n].copy(order="F"), CD[:, n:].copy(order="F"), x0, u0, y0, f0)


def _AutoDiffSystem(system):
    """``system.ToAutoDiffXd()``, converted once per system object (kept on it,
    :func:`~drake_stableinv.inversion._reuse._PerObject`; a system that does not convert raises
    the same ``RuntimeError`` again).  The converted system holds no context values: every use
    makes its own context from the float one.  Converted afresh on every call for a system
    with a MultibodyPlant that has collision geometry: its contact settings
    (``set_penetration_allowance``, ``set_stiction_tolerance``) may change after ``Finalize``
    outside any context, and a converted copy would keep the old ones."""
    from drake_stableinv.inversion._reuse import _PerObject

    if _PerObject(system, ("has contact",), lambda: _HasContact(system)):
        return system.ToAutoDiffXd()
    return _PerObject(system, ("autodiff",), system.ToAutoDiffXd, failures=(RuntimeError,))


def _HasContact(system):
    """Whether ``system`` is, or a Diagram containing, a MultibodyPlant with collision geometry."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.framework import Diagram

    if isinstance(system, MultibodyPlant):
        return system.num_collision_geometries() > 0
    return isinstance(system, Diagram) and any(_HasContact(s) for s in system.GetSystems())


def _AutoDiffAt(system, context, u_port, y_port, x0, u0):
    """``(xdot, y)`` as AutoDiffXd arrays with the derivatives with respect to ``(x, u)`` at
    ``context`` (``x0``, ``u0`` its state and inversion input): what Drake's
    ``FirstOrderTaylorApproximation`` computes, in the same order, on the system converted once
    (:func:`_AutoDiffSystem`) instead of on every call."""
    ad = _AutoDiffSystem(system)
    ad_context = ad.CreateDefaultContext()
    ad_context.SetTimeStateAndParametersFrom(context)
    FixAllInputsFrom(system, context, ad, ad_context)
    x_ad, u_ad = InitializeAutoDiffTuple(x0, u0)
    ad.get_input_port(u_port.get_index()).FixValue(ad_context, u_ad.reshape(-1))
    ad_context.get_mutable_continuous_state_vector().SetFromVector(x_ad.reshape(-1))
    xdot = ad.EvalTimeDerivatives(ad_context).CopyToVector()
    y = np.asarray(ad.get_output_port(y_port.get_index()).Eval(ad_context)).copy()
    return xdot, y


def _Gradient(values, num):
    """The ``(len(values), num)`` derivatives of an AutoDiffXd array (zeros where none)."""
    values = np.asarray(values, dtype=object).reshape(-1)
    if values.size == 0:
        return np.zeros((0, num))
    grad = np.asarray(ExtractGradient(values.reshape(-1, 1)), dtype=float)
    return grad if grad.shape[1] == num else np.zeros((values.size, num))


@dataclass
class LinearNormalForm:
    """Normal form (2.14)-(2.18) of ``xdot = A x + B u``, ``y = C x``.

    Attributes
    ----------
    relative_degree : tuple of int
        Vector relative degree ``r``.
    Xi : (rho, n) ndarray
        ``xi = Xi x`` with ``rho = sum(r)``, ordered ``[y_1, y_1', .., y_2, ..]`` as (2.14).
    N : (n, n - rho) ndarray
        Orthonormal basis of ``ker Xi``; ``eta = N^T x``.
    P : (n, rho) ndarray
        ``x = P xi + N eta``.
    beta : (m, m) ndarray
        Decoupling matrix (2.13).
    L : (m, n) ndarray
        ``y^(r) = L x + beta u``.
    A_zd : (n - rho, n - rho) ndarray
        Linearized zero dynamics (2.28).
    E : (n - rho, rho + m) ndarray
        ``eta' = A_zd eta + E w`` with ``w = [xi; y^(r)]``.
    """

    relative_degree: tuple
    Xi: np.ndarray
    N: np.ndarray
    P: np.ndarray
    beta: np.ndarray
    L: np.ndarray
    A_zd: np.ndarray
    E: np.ndarray

    def Input(self, x, v):
        """Inverse input (2.24) ``u = beta^-1 (v - L x)``.

        Parameters
        ----------
        x : (n, K) ndarray
            States, one per column.
        v : (m, K) ndarray
            ``y^(r)``, the outputs' derivatives of the relative-degree orders.

        Returns
        -------
        (m, K) ndarray
        """
        return np.linalg.solve(self.beta, v - self.L @ x)


def MakeLinearNormalForm(A, B, C, D=None, *, rtol=1e-9) -> LinearNormalForm:
    """Normal form of ``(A, B, C)``; see :class:`LinearNormalForm`.

    Parameters
    ----------
    A : (n, n) array_like
    B : (n, m) array_like
    C : (m, n) array_like
    D : (m, m) array_like, optional
        Must be zero (or None): stable inversion needs no direct feedthrough.
    rtol : float
        Relative tolerance of the decisions: direct feedthrough, relative degree (a Markov
        parameter counts as zero), singular decoupling matrix.

    Returns
    -------
    LinearNormalForm

    Raises
    ------
    RelativeDegreeError
        Non-square system, direct feedthrough, an output no input reaches, or a singular
        decoupling matrix.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.asarray(C, dtype=float)
    n, m = B.shape
    p = C.shape[0]
    if p != m:
        raise RelativeDegreeError(
            f"stable inversion needs as many inputs as outputs; the system has {m} inputs and "
            f"{p} outputs"
        )
    if D is not None and np.any(np.abs(np.asarray(D)) > rtol * max(1.0, np.abs(D).max())):
        raise RelativeDegreeError(
            "the output has a direct feedthrough of the input (D != 0, relative degree 0); "
            "stable inversion here needs relative degree >= 1"
        )
    scale_b = max(np.linalg.norm(B, 2), 1e-300)
    abs_a, abs_b = np.abs(A), np.abs(B)
    r = []
    rows_xi = []
    rows_beta = []
    rows_L = []
    for i in range(m):
        ci = C[i]
        row = ci.copy()
        magnitude = np.abs(ci)  # |C_i| |A|^(k-1): bounds the round-off of row = C_i A^(k-1)
        found = None
        chain = []
        for k in range(1, n + 1):
            chain.append(row.copy())
            markov = row @ B
            # nonzero beyond both cancellation in row @ B and the round-off accumulated in
            # row = C_i A^(k-1), relative to the magnitudes that enter it (companion forms are
            # badly scaled; a stiff spring is not: its large entries never meet the output row)
            noise = max(
                rtol * 0.1 * np.linalg.norm(row) * scale_b,
                1e3 * k * np.finfo(float).eps * np.linalg.norm(magnitude @ abs_b),
            )
            if np.linalg.norm(markov) > noise:
                found = k
                break
            row = row @ A
            magnitude = magnitude @ abs_a
        if found is None:
            raise RelativeDegreeError(
                f"output {i} is not affected by any input (C_i A^k B = 0 for all k < n): the "
                "relative degree is not defined"
            )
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
            f"the decoupling matrix beta = [C_i A^(r_i-1) B] (thesis (2.13)) is singular "
            f"(condition number {cond:.3g}) for relative degrees {tuple(r)}: the vector relative "
            "degree is not defined. Choose other outputs, or extend the dynamics (dynamic "
            "extension) so that beta is invertible"
        )
    rho = Xi.shape[0]
    if np.linalg.matrix_rank(Xi) < rho:
        raise RelativeDegreeError("the output derivatives xi = Xi x are linearly dependent")
    if rho > n:  # cannot happen for a well-defined relative degree
        raise RelativeDegreeError(f"sum of relative degrees {rho} exceeds the state size {n}")
    N = scipy.linalg.null_space(Xi) if rho < n else np.zeros((n, 0))
    P = np.linalg.pinv(Xi)
    Kfb = np.linalg.solve(beta, L)
    A_cl = A - B @ Kfb
    A_zd = N.T @ A_cl @ N
    E = np.hstack([N.T @ A_cl @ P, N.T @ B @ np.linalg.inv(beta)])
    return LinearNormalForm(tuple(int(k) for k in r), Xi, N, P, beta, L, A_zd, E)


def _StableUnstableSplit(A_zd):
    """Ordered real Schur form of ``A_zd`` with the stable block first, block-diagonalized by a
    Sylvester equation.

    Returns ``(V, Vinv, A_s, A_u)`` with ``Vinv A_zd V = diag(A_s, A_u)``.
    """
    k = A_zd.shape[0]
    if k == 0:
        return np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0)), np.zeros((0, 0))
    T, Q, ns = scipy.linalg.schur(A_zd, output="real", sort="lhp")
    T11, T12, T22 = T[:ns, :ns], T[:ns, ns:], T[ns:, ns:]
    if 0 < ns < k:
        X = scipy.linalg.solve_sylvester(T11, -T22, -T12)
    else:
        X = np.zeros((ns, k - ns))
    W = np.eye(k)
    W[:ns, ns:] = X
    Winv = np.eye(k)
    Winv[:ns, ns:] = -X
    V = Q @ W
    Vinv = Winv @ Q.T
    return V, Vinv, T11.copy(), T22.copy()


@dataclass
class ZeroDynamicsReport:
    """Zero dynamics of a system linearized at a state and input.

    Attributes
    ----------
    relative_degree : tuple of int
        Vector relative degree (thesis (2.5)).
    eigenvalues : (n - rho,) complex ndarray
        Eigenvalues of the linearized zero dynamics (the invariant zeros), sorted by real part.
    num_stable, num_unstable : int
        Eigenvalues with negative / positive real part (beyond the hyperbolicity tolerance).
    is_hyperbolic : bool
        No eigenvalue within ``hyperbolicity_tolerance`` of the imaginary axis (Assumption 3).
    decoupling_matrix : (m, m) ndarray
        ``beta`` of (2.13).
    normal_form : LinearNormalForm
    linearization : Linearization
    hyperbolicity_tolerance : float
        Absolute tolerance [1/s] used for ``Re(lambda) = 0``.
    """

    relative_degree: tuple
    eigenvalues: np.ndarray
    num_stable: int
    num_unstable: int
    is_hyperbolic: bool
    decoupling_matrix: np.ndarray
    normal_form: LinearNormalForm = field(repr=False)
    linearization: Linearization = field(repr=False)
    hyperbolicity_tolerance: float = 0.0

    @property
    def imaginary_axis_eigenvalues(self) -> np.ndarray:
        """The eigenvalues that violate hyperbolicity."""
        ev = self.eigenvalues
        return ev[np.abs(ev.real) <= self.hyperbolicity_tolerance]

    @property
    def slowest_unstable_rate(self) -> float:
        """``min Re(lambda_u)`` [1/s] (``inf`` without unstable zeros)."""
        re = self.eigenvalues.real
        re = re[re > self.hyperbolicity_tolerance]
        return float(re.min()) if re.size else np.inf

    @property
    def slowest_stable_rate(self) -> float:
        """``min |Re(lambda_s)|`` [1/s] (``inf`` without stable zeros)."""
        re = self.eigenvalues.real
        re = -re[re < -self.hyperbolicity_tolerance]
        return float(re.min()) if re.size else np.inf

    def preview_time(self, tol: float = 1e-8) -> tuple[float, float]:
        """Pre- and post-actuation times [s] after which the inverse has decayed to ``tol``.

        ``T_pre = ln(1/tol) / min Re(lambda_u)`` (the unstable zero dynamics runs backward in
        time before the move) and ``T_post = ln(1/tol) / min |Re(lambda_s)|``; zero when there
        are no unstable (stable) zeros; ``inf`` when not hyperbolic.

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
        decades = np.log(1.0 / tol)
        su = self.slowest_unstable_rate
        ss = self.slowest_stable_rate
        return (
            float(decades / su) if np.isfinite(su) else 0.0,
            float(decades / ss) if np.isfinite(ss) else 0.0,
        )

    def preview_table(self, tolerances=TOLERANCES) -> list:
        """Pre- and post-actuation times for a few tolerances, and the zeros that set them.

        Parameters
        ----------
        tolerances : sequence of float
            Relative decays, each in ``(0, 1)`` (default 1e-3, 1e-4, ..., 1e-8).

        Returns
        -------
        list of dict
            Per tolerance: ``tolerance``, ``preactuation_s`` and ``postactuation_s`` [s] of
            :meth:`preview_time`, and ``preview_zeros`` (``{"preactuation": [re, im],
            "postactuation": [re, im]}``, None without such zeros).
        """
        return _PreviewTable(self, tolerances)

    def split(self):
        """Block-diagonal stable / unstable split of the zero dynamics.

        Returns
        -------
        V, Vinv : ndarray
            ``Vinv A_zd V = diag(A_s, A_u)``; ``eta = V z``, ``z = [z_s; z_u]``.
        A_s, A_u : ndarray
        """
        return _StableUnstableSplit(self.normal_form.A_zd)

    def to_list(self):
        """Eigenvalues as ``[[re, im], ...]`` (report format)."""
        return [[float(v.real), float(v.imag)] for v in self.eigenvalues]


def _Classify(eigenvalues, tolerance):
    re = eigenvalues.real
    num_stable = int(np.sum(re < -tolerance))
    num_unstable = int(np.sum(re > tolerance))
    return num_stable, num_unstable, num_stable + num_unstable == eigenvalues.size


def ReportFromLinearization(lin: Linearization, hyperbolicity_tolerance=None) -> ZeroDynamicsReport:
    """:class:`ZeroDynamicsReport` of a :class:`Linearization` (as :func:`AnalyzeZeroDynamics`
    after :func:`LinearizeAt`).

    Parameters
    ----------
    lin : Linearization
        ``(A, B, C, D)`` at an equilibrium.
    hyperbolicity_tolerance : float, optional
        As for :func:`AnalyzeZeroDynamics`.

    Returns
    -------
    ZeroDynamicsReport
        With ``linearization = lin``.

    Raises
    ------
    RelativeDegreeError
        ``(A, B, C)`` has no vector relative degree.
    """
    nf = MakeLinearNormalForm(lin.A, lin.B, lin.C, lin.D)
    ev = np.linalg.eigvals(nf.A_zd) if nf.A_zd.size else np.zeros(0, dtype=complex)
    ev = ev.astype(complex)
    ev = ev[np.lexsort((ev.imag, ev.real))]
    if hyperbolicity_tolerance is None:
        # relative to the eigenvalues themselves, not to |A_zd| (a stiff spring k puts k/m into
        # A_zd but only sqrt(k/m) into its eigenvalues, whose real parts stay well resolved)
        scale = max(1.0, float(np.max(np.abs(ev))) if ev.size else 1.0)
        hyperbolicity_tolerance = 1e-8 * scale
    ns, nu, hyp = _Classify(ev, hyperbolicity_tolerance)
    return ZeroDynamicsReport(
        relative_degree=nf.relative_degree,
        eigenvalues=ev,
        num_stable=ns,
        num_unstable=nu,
        is_hyperbolic=hyp,
        decoupling_matrix=nf.beta,
        normal_form=nf,
        linearization=lin,
        hyperbolicity_tolerance=float(hyperbolicity_tolerance),
    )


def AnalyzeZeroDynamics(
    system: System,
    context: Context | None = None,
    input_port_index=None,
    output_port_index=None,
    *,
    hyperbolicity_tolerance: float | None = None,
    sample_period: float | None = None,
) -> ZeroDynamicsReport:
    """Relative degree and linearized zero dynamics of ``system`` at ``context``.

    Parameters
    ----------
    system : pydrake.systems.framework.System
        Any continuous-time system that converts to AutoDiffXd (``LinearSystem``,
        ``AffineSystem``, a ``TemplateSystem`` plant, a ``Diagram`` of such).
    context : Context, optional
        State and input at which to linearize (default: the default context with zero input).
    input_port_index, output_port_index : int, str or None
        The input ``u`` and output ``y``; see :func:`SelectPorts`.
    hyperbolicity_tolerance : float, optional
        ``|Re(lambda)|`` [1/s] below which an eigenvalue counts as on the imaginary axis
        (default ``1e-8 * max(1, |lambda|_max)``, relative to the largest eigenvalue).
    sample_period : float, optional
        ``T`` [s]: the zeros of the plant behind a zero-order hold.  With it, or for a system with
        discrete state, the result is a ``DiscreteZeroDynamicsReport``
        (:func:`~drake_stableinv.inversion.discrete_analysis.AnalyzeDiscreteZeroDynamics`).

    Returns
    -------
    ZeroDynamicsReport

    Raises
    ------
    RelativeDegreeError
        The vector relative degree is not defined at ``context``.
    ValueError
        Bad ports or non-finite context values.
    """
    from drake_stableinv.inversion import discrete_analysis  # imports this module
    from drake_stableinv.inversion.mechanical_view import CheckMultibodyPlants

    CheckMultibodyPlants(system)  # a discrete MultibodyPlant: use time_step=0
    if sample_period is not None or discrete_analysis.IsDiscreteTimeSystem(system):
        return discrete_analysis.AnalyzeDiscreteZeroDynamics(
            system, context, input_port_index, output_port_index, sample_period=sample_period,
            hyperbolicity_tolerance=hyperbolicity_tolerance)
    u_port, y_port = SelectPorts(system, input_port_index, output_port_index)
    lin = LinearizeAt(system, context, u_port, y_port)
    for name, M in (("A", lin.A), ("B", lin.B), ("C", lin.C)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"the linearization has non-finite entries in {name}")
    return ReportFromLinearization(lin, hyperbolicity_tolerance)
