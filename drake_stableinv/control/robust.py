"""The robust term ``nu_0`` for matched uncertainty (thesis Sec. 4.3, Theorems 8 and 9).

With matched uncertainty (4.29) ``xdot = f(x) + g(x) (gamma(x) + nu + Delta(x, t))`` and a bound
``||Delta|| <= rho``, the control (4.31)-(4.32) ``u = u_d + gamma(x) - gamma(x_d) + nu_0`` with

    nu_0 = -rho mu / (||mu|| + eps0 exp(-beta0 t))      (4.38), asymptotic tracking
    nu_0 = -rho mu / (||mu|| + eps0)                     (4.47), epsilon-tracking
    mu   = g(x)^T (dV/dx_e)^T rho                        (4.39)

where ``V(x_e) = x_e^T P x_e`` is a Lyapunov function of the linearized error dynamics
``x_e' = A_e x_e`` (4.13) (``A_e^T P + P A_e = -Q``), so ``dV/dx_e = 2 x_e^T P``.  Then
``dV/dt <= -c3 |x_e|^2 + eps0 exp(-beta0 t)`` (4.41) whatever ``Delta`` within the bound.

Here: :func:`LyapunovMatrix`; :func:`LinearizedErrorDynamics` (``A_e`` of the stabilized plant at
an equilibrium); the input matrix ``g(x)`` of a mechanical plant (:func:`MechanicalInputMatrix`,
``g = [0; M(q)^-1 B]``) or of any control-affine system (:func:`InputMatrixFromSystem`);
:class:`RobustTerm` (the ``LeafSystem`` computing ``nu_0``) and :func:`MakeRobustTerm` (all of it
from the plant and ``gamma``); :class:`MatchedUncertainty` (a test uncertainty ``Delta(t, x, u)``
added to the plant's input: input disturbances, actuator gain errors, joint friction).

The term is a smoothed unit-vector control: near ``mu = 0`` its gain is ``rho^2 |2 g^T P| /
eps`` and grows without bound for (4.38) as ``eps0 exp(-beta0 t) -> 0``, so simulations of the
robust loop become stiff late in (4.38)'s transient; ``t_ref`` shifts the exponential's origin
(``exp(-beta0 (t - t_ref))``; the thesis has ``t_ref = 0``).
"""

import numpy as np
import scipy.linalg
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_stableinv.control.approaches import EvalFeedback, MakeStabilizedPlant
from drake_stableinv.inversion.analysis import LinearizeAt, SelectPorts

__all__ = [
    "RobustTerm",
    "LyapunovMatrix",
    "LinearizedErrorDynamics",
    "MechanicalInputMatrix",
    "InputMatrixFromSystem",
    "MakeRobustTerm",
    "MatchedUncertainty",
]


def LyapunovMatrix(A_cl, Q=None) -> np.ndarray:
    """``P`` with ``A_cl^T P + P A_cl = -Q`` (default ``Q = I``).

    Parameters
    ----------
    A_cl : (n, n) array_like
        Hurwitz matrix of the linearized error dynamics (4.13).
    Q : (n, n) array_like, optional
        Symmetric positive definite.

    Returns
    -------
    (n, n) ndarray
        Symmetric positive definite ``P``.

    Raises
    ------
    ValueError
        ``A_cl`` is not square or not Hurwitz (no such ``P > 0``), or ``Q`` is not symmetric
        positive definite.
    """
    A_cl = np.atleast_2d(np.asarray(A_cl, dtype=float))
    if A_cl.ndim != 2 or A_cl.shape[0] != A_cl.shape[1] or not np.all(np.isfinite(A_cl)):
        raise ValueError(f"A_cl must be a finite square matrix, got shape {A_cl.shape}")
    ev = np.linalg.eigvals(A_cl)
    if np.max(ev.real) >= 0.0:
        raise ValueError(
            f"A_cl is not Hurwitz (max Re(lambda) = {np.max(ev.real):.3g}); the feedback gamma must "
            "stabilize the error dynamics before a robust term can be designed"
        )
    n = A_cl.shape[0]
    Q = np.eye(n) if Q is None else np.atleast_2d(np.asarray(Q, dtype=float))
    if Q.shape != (n, n) or not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) <= 0.0:
        raise ValueError(f"Q must be a symmetric positive definite ({n}, {n}) matrix")
    P = scipy.linalg.solve_continuous_lyapunov(A_cl.T, -Q)
    return 0.5 * (P + P.T)


def LinearizedErrorDynamics(plant, feedback, context, *, input_port=None, output_port=None,
                            state_port: str = "state") -> np.ndarray:
    """``A_e = dF/dx`` (4.13) of the stabilized plant ``F(x) = f(x) + g(x) gamma(x)`` at the state of
    ``context`` (an equilibrium of the plant with the input fixed in ``context``).

    Parameters
    ----------
    plant : System
        Scalar-convertible plant (cloned).
    feedback : PdGains, (m, n) array_like, System or callable
        ``gamma`` (see :func:`drake_stableinv.control.approaches.MakeApproachIIDiagram`).
    context : Context of ``plant``
        State ``x_eq`` and input ``u_eq`` of the expansion point.
    input_port, output_port : int, str or None
        The plant's input / output port (index or name; default as
        :func:`~drake_stableinv.inversion.analysis.SelectPorts`).
    state_port : str
        The plant's full-state output port read by ``gamma``.

    Returns
    -------
    (n, n) ndarray
    """
    u_port, _ = SelectPorts(plant, input_port, output_port)
    u_eq = (np.asarray(u_port.Eval(context), dtype=float) if u_port.HasValue(context)
            else np.zeros(u_port.size()))
    x_eq = context.get_continuous_state_vector().CopyToVector()
    stabilized = MakeStabilizedPlant(plant, feedback, input_port=input_port,
                                     output_port=output_port, state_port=state_port)
    ctx = stabilized.CreateDefaultContext()
    stabilized.GetSubsystemByName("plant").GetMyMutableContextFromRoot(ctx).SetContinuousState(x_eq)
    gamma = stabilized.GetSubsystemByName("gamma")
    stabilized.GetInputPort("nu").FixValue(ctx, u_eq - EvalFeedback(gamma, x_eq))
    lin = LinearizeAt(stabilized, ctx, stabilized.GetInputPort("nu"), stabilized.GetOutputPort("y"))
    return lin.A


def MechanicalInputMatrix(plant):
    """``g(x) = [0; M(q)^-1 B]`` of a mechanical plant (the MechanicalModel protocol:
    ``num_positions()``, ``MassMatrix(q)``, ``InputMatrix()``).

    Parameters
    ----------
    plant : MechanicalModel
        A plant with ``num_positions()``, ``MassMatrix(q)`` and ``InputMatrix()``.

    Returns
    -------
    callable
        ``g(x) -> (2 n_q, m) ndarray`` for a state ``x = [q, v]``.

    Raises
    ------
    ValueError
        A protocol method is missing, or ``InputMatrix()`` has the wrong number of rows.
    """
    for name in ("num_positions", "MassMatrix", "InputMatrix"):
        if not hasattr(plant, name):
            raise ValueError(f"MechanicalInputMatrix: the plant has no method {name}()")
    nq = int(plant.num_positions())
    B = np.atleast_2d(np.asarray(plant.InputMatrix(), dtype=float))
    if B.shape[0] != nq:
        raise ValueError(f"MechanicalInputMatrix: InputMatrix() must have {nq} rows, got {B.shape}")

    def g(x):
        q = np.asarray(x, dtype=float)[:nq]
        M = np.asarray(plant.MassMatrix(q), dtype=float)
        return np.vstack([np.zeros_like(B), np.linalg.solve(M, B)])

    return g


def InputMatrixFromSystem(plant, *, input_port=None, step: float = 1.0):
    """``g(x) = df/du`` of a control-affine system ``xdot = f(x) + g(x) u`` by central differences
    of its time derivatives (exact up to rounding for a control-affine system: the difference
    quotient of an affine function does not depend on the step).

    Parameters
    ----------
    plant : System
        Continuous-time, with the input ``input_port``.
    input_port : int, str or None
        The input (index or name; default: the only one or ``"u"``).
    step : float
        Input perturbation [input units].

    Returns
    -------
    callable
        ``g(x) -> (n, m) ndarray``.
    """
    u_port, _ = SelectPorts(plant, input_port, None)
    ctx = plant.CreateDefaultContext()
    m = u_port.size()
    fixed = u_port.FixValue(ctx, np.zeros(m))
    deriv = plant.AllocateTimeDerivatives()

    def g(x):
        ctx.SetContinuousState(np.asarray(x, dtype=float))
        cols = []
        for j in range(m):
            e = np.zeros(m)
            e[j] = step
            fixed.GetMutableData().set_value(e)
            plant.CalcTimeDerivatives(ctx, deriv)
            fp = deriv.CopyToVector()
            fixed.GetMutableData().set_value(-e)
            plant.CalcTimeDerivatives(ctx, deriv)
            cols.append((fp - deriv.CopyToVector()) / (2.0 * step))
        return np.column_stack(cols)

    return g


class RobustTerm(LeafSystem):
    """``nu_0`` of (4.38) (``beta0 > 0``) or (4.47) (``beta0 = 0``).

    .. pydrake_system::

        name: RobustTerm
        input_ports:
        - x
        - x_d
        output_ports:
        - nu0

    Parameters
    ----------
    P : (n, n) ndarray
        Lyapunov matrix of the error dynamics (symmetric positive definite).
    input_matrix : callable
        ``g(x) -> (n, m) ndarray``, the plant's input matrix at the state ``x``.
    rho : float or callable
        Bound on ``||Delta||`` [input units] (>= 0); a callable ``rho(x_e, t)``.
    eps0 : float
        ``epsilon_0 > 0``.
    beta0 : float
        ``beta_0 >= 0``; zero gives the epsilon-tracking variant (4.47).
    num_inputs : int, optional
        ``m``; default from ``input_matrix(0)``.
    t_ref : float
        Origin of the exponential of (4.38), ``eps = eps0 exp(-beta0 (t - t_ref))`` [s].
    """

    def __init__(self, P, input_matrix, rho, eps0=1e-3, beta0=0.0, *, num_inputs=None,
                 t_ref=0.0):
        super().__init__()
        P = np.atleast_2d(np.asarray(P, dtype=float))
        if P.ndim != 2 or P.shape[0] != P.shape[1] or not np.all(np.isfinite(P)):
            raise ValueError(f"P must be a finite square matrix, got shape {P.shape}")
        if not np.allclose(P, P.T, rtol=1e-10, atol=1e-12 * np.abs(P).max()) or \
                np.min(np.linalg.eigvalsh(0.5 * (P + P.T))) <= 0.0:
            raise ValueError("P must be symmetric positive definite (a Lyapunov matrix)")
        if not (np.isfinite(eps0) and eps0 > 0) or not (np.isfinite(beta0) and beta0 >= 0):
            raise ValueError(f"need eps0 > 0 and beta0 >= 0, got eps0={eps0}, beta0={beta0}")
        if not callable(input_matrix):
            raise ValueError("input_matrix must be a callable g(x) -> (n, m) array")
        if not callable(rho):
            if not (np.isfinite(rho) and rho >= 0):
                raise ValueError(f"rho must be a finite bound >= 0, got {rho}")
            rho_value = float(rho)

            def rho_fn(x_e, t):
                return rho_value

            self._rho = rho_fn
        else:
            self._rho = rho
        self._P = 0.5 * (P + P.T)
        self._g = input_matrix
        self._eps0 = float(eps0)
        self._beta0 = float(beta0)
        self._t_ref = float(t_ref)
        n = P.shape[0]
        m = (np.atleast_2d(np.asarray(input_matrix(np.zeros(n)))).shape[1] if num_inputs is None
             else int(num_inputs))
        self._n, self._m = n, m
        self._x = self.DeclareVectorInputPort("x", n)
        self._x_d = self.DeclareVectorInputPort("x_d", n)
        self._out = self.DeclareVectorOutputPort("nu0", BasicVector(m), self._Calc)

    def get_x_input_port(self):
        """The input port ``x``, the plant's state ``(n,)``."""
        return self._x

    def get_x_d_input_port(self):
        """The input port ``x_d``, the desired state ``(n,)``."""
        return self._x_d

    def get_nu0_output_port(self):
        """The output port ``nu0``, the robust term ``(m,)`` [input units]."""
        return self._out

    @property
    def P(self) -> np.ndarray:
        """The Lyapunov matrix ``P`` ``(n, n)``."""
        return self._P.copy()

    def Epsilon(self, t: float) -> float:
        """``eps0 exp(-beta0 (t - t_ref))`` of (4.38), or ``eps0`` for (4.47).

        Parameters
        ----------
        t : float
            Time [s].

        Returns
        -------
        float
        """
        if self._beta0 == 0.0:
            return self._eps0
        return self._eps0 * float(np.exp(-self._beta0 * (t - self._t_ref)))

    def Evaluate(self, x, x_d, t: float) -> np.ndarray:
        """``nu_0(x_e, t) = -rho mu / (||mu|| + eps(t))``, ``mu = rho g(x)^T 2 P x_e``.

        Parameters
        ----------
        x, x_d : (n,) array_like
            Plant and desired state; ``x_e = x - x_d``.
        t : float
            Time [s].

        Returns
        -------
        (m,) ndarray
            [input units]; zero when ``mu = 0``.

        Raises
        ------
        ValueError
            ``rho(x_e, t)`` negative or not finite, or ``g(x)`` of the wrong shape.
        """
        x = np.asarray(x, dtype=float)
        x_e = x - np.asarray(x_d, dtype=float)
        rho = float(self._rho(x_e, t))
        if rho < 0 or not np.isfinite(rho):
            raise ValueError(f"rho(x_e, t) must be finite and >= 0, got {rho} at t = {t}")
        g = np.atleast_2d(np.asarray(self._g(x), dtype=float))
        if g.shape != (self._n, self._m):
            raise ValueError(f"input_matrix(x) must be ({self._n}, {self._m}), got {g.shape}")
        mu = g.T @ (2.0 * self._P @ x_e) * rho
        norm = float(np.linalg.norm(mu))
        if norm == 0.0:  # x_e = 0 or rho = 0: nu_0 = 0 (also when eps underflows to 0)
            return np.zeros(self._m)
        return -rho * mu / (norm + self.Epsilon(t))

    def _Calc(self, context, output):
        output.SetFromVector(self.Evaluate(self._x.Eval(context), self._x_d.Eval(context),
                                           context.get_time()))


def MakeRobustTerm(plant, feedback, context, rho, *, eps0: float = 1e-3, beta0: float = 0.0,
                   Q=None, input_matrix=None, t_ref: float = 0.0, input_port=None,
                   output_port=None, state_port: str = "state") -> RobustTerm:
    """The robust term of (4.38) / (4.47) designed from the plant and its feedback ``gamma``.

    ``P`` solves the Lyapunov equation of the linearized error dynamics ``A_e`` (4.13)
    (:func:`LinearizedErrorDynamics` at ``context``); ``g(x)`` is :func:`MechanicalInputMatrix`
    for a mechanical plant, else :func:`InputMatrixFromSystem`.

    Parameters
    ----------
    plant : System
    feedback : PdGains, (m, n) array_like, System or callable
    context : Context of ``plant``
        The equilibrium of the linearization (e.g. the start of the move).
    rho : float or callable
        The user-supplied bound ``||Delta(x, t)|| <= rho(x_e, t)``.
    eps0, beta0, t_ref
        See :class:`RobustTerm`.
    Q : (n, n) array_like, optional
        Of the Lyapunov equation (default identity).
    input_matrix : callable, optional
        ``g(x)`` (overrides the default).
    input_port, output_port, state_port
        Ports of the plant, as :func:`LinearizedErrorDynamics`.

    Returns
    -------
    RobustTerm
    """
    A_e = LinearizedErrorDynamics(plant, feedback, context, input_port=input_port,
                                  output_port=output_port, state_port=state_port)
    P = LyapunovMatrix(A_e, Q)
    if input_matrix is None:
        try:
            input_matrix = MechanicalInputMatrix(plant)
        except ValueError:
            input_matrix = InputMatrixFromSystem(plant, input_port=input_port)
    u_port, _ = SelectPorts(plant, input_port, output_port)
    return RobustTerm(P, input_matrix, rho, eps0=eps0, beta0=beta0, num_inputs=u_port.size(),
                      t_ref=t_ref)


class MatchedUncertainty(LeafSystem):
    """A matched uncertainty ``Delta(t, x, u)`` added to the plant's input (4.29).

    .. pydrake_system::

        name: MatchedUncertainty
        input_ports:
        - x
        - u
        output_ports:
        - delta

    Parameters
    ----------
    num_states, num_inputs : int
        Sizes of the plant's state ``x`` and input ``u``.
    function : callable
        ``Delta(t, x, u) -> (m,)`` [input units]; ``u`` is the commanded input (an actuator gain
        error ``(k - 1) u``, an input disturbance ``d(t)``, joint friction ``-b v``).
    """

    def __init__(self, num_states: int, num_inputs: int, function):
        super().__init__()
        if not callable(function):
            raise ValueError("MatchedUncertainty: function must be a callable Delta(t, x, u)")
        self._fn = function
        self._m = int(num_inputs)
        self._x = self.DeclareVectorInputPort("x", int(num_states))
        self._u = self.DeclareVectorInputPort("u", self._m)
        self.DeclareVectorOutputPort("delta", BasicVector(self._m), self._Calc)

    def _Calc(self, context, output):
        d = np.asarray(self._fn(context.get_time(), self._x.Eval(context), self._u.Eval(context)),
                       dtype=float).reshape(-1)
        if d.size != self._m:
            raise ValueError(f"MatchedUncertainty: Delta must have {self._m} entries, got {d.size}")
        output.SetFromVector(d)

    @classmethod
    def InputDisturbance(cls, num_states: int, disturbance) -> "MatchedUncertainty":
        """``Delta = d(t)``, an input disturbance.

        Parameters
        ----------
        num_states : int
            Size of the plant's state.
        disturbance : callable or array_like
            ``d(t) -> (m,)`` or a constant ``(m,)`` vector [input units].

        Returns
        -------
        MatchedUncertainty
        """
        if callable(disturbance):
            m = np.atleast_1d(np.asarray(disturbance(0.0))).size
            return cls(num_states, m, lambda t, x, u: disturbance(t))
        d = np.atleast_1d(np.asarray(disturbance, dtype=float)).copy()
        return cls(num_states, d.size, lambda t, x, u: d)

    @classmethod
    def ActuatorGainError(cls, num_states: int, gain) -> "MatchedUncertainty":
        """``Delta = (k - 1) u``: the actuators deliver ``k u``.

        Parameters
        ----------
        num_states : int
            Size of the plant's state.
        gain : float or (m,) array_like
            ``k`` per input (1: exact actuators).

        Returns
        -------
        MatchedUncertainty
        """
        k = np.atleast_1d(np.asarray(gain, dtype=float)).copy()
        return cls(num_states, k.size, lambda t, x, u: (k - 1.0) * u)

    @classmethod
    def ViscousFriction(cls, num_states: int, coefficients, velocity_indices) -> "MatchedUncertainty":
        """``Delta_i = -b_i x[velocity_indices[i]]``: unmodelled viscous friction on the actuated
        joints' rates.

        Parameters
        ----------
        num_states : int
            Size of the plant's state.
        coefficients : (m,) array_like
            ``b_i`` [N m s/rad] (per input).
        velocity_indices : (m,) array_like of int
            Index in ``x`` of the rate each input acts on.

        Returns
        -------
        MatchedUncertainty

        Raises
        ------
        ValueError
            Different numbers of coefficients and indices.
        """
        b = np.atleast_1d(np.asarray(coefficients, dtype=float)).copy()
        idx = np.atleast_1d(np.asarray(velocity_indices, dtype=int)).copy()
        if b.size != idx.size:
            raise ValueError("ViscousFriction: one coefficient per velocity index")
        return cls(num_states, b.size, lambda t, x, u: -b * x[idx])
