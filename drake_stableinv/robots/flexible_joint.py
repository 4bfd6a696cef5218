"""Flexible-joint robot on a wobbly platform (thesis Ch. 5, Freeman and Kokotovic's example).

A single link L is attached through a torsional spring to the rotor R of a motor mounted on a
platform P; the platform is held to a fixed base by linear and angular springs.  The motion is
planar; the generalized coordinates (5.3) and the state are

    q = [x_p, y_p, theta_l, theta_r, theta_p]   [m, m, rad, rad, rad],        x = [q, v],  v = qdot.

The input is the motor torque ``u`` [N m], acting with ``+u`` on the rotor and ``-u`` on the
platform; the output (5.14) is the link angle relative to the platform, ``y = theta_l - theta_p``.

Equations implemented (thesis numbering, with the errata of ``DESIGN.md`` Sec. 4):

- kinetic and potential energy (5.1)-(5.2); in (5.1) the bracket reads
  ``m r0 thl' (-xp' sin thl + yp' cos thl)`` and ``I_l`` is about ``(x_p, y_p)``:
  :func:`KineticEnergy`, :func:`PotentialEnergy`;
- the Euler-Lagrange equations (5.5)-(5.11) with the four viscous frictions of Table 5.1, written
  as ``M(q) vdot + c(q, v) = B u`` (5.12)-(5.15): :func:`MassMatrix`, :func:`BiasTerm`,
  :func:`InputMatrix`, :func:`OutputMatrix`.  The term ``-m r0 thl' (xp' cos thl + yp' sin thl)``
  of (5.8) / (5.11) row 3 is a derivation slip of the thesis (it cancels against ``dL/dthl``) and
  is absent here;
- the power removed by friction (twice Rayleigh's dissipation function): :func:`DissipationPower`;
- the coordinate change (5.20)-(5.24): :func:`CoordinateTransformation`;
- the reference dynamics (5.25)-(5.27), (5.30), with the sign of the centrifugal term of (5.27)
  row 1 corrected and the slip term of row 3 dropped; at ``y_d = 0`` the zero dynamics (5.29):
  :func:`ThesisReferenceDynamics`.

Frictions (from (5.11)): ``b1`` acts on ``x_p`` and ``y_p`` (platform-base, linear), ``b2`` on
``theta_p`` (platform-base, angular), ``b3`` on ``theta_l - theta_r`` (link-rotor), ``b4`` on
``theta_r - theta_p`` (rotor-platform).

All functions are generic over ``float``, ``AutoDiffXd`` and symbolic ``Expression`` (numpy object
arrays).  They use scalar arithmetic and ``pydrake.math.sin`` / ``cos`` rather than numpy ufuncs
(numpy ufuncs on ``Expression`` object arrays raise spurious "invalid value" warnings, see
docs/CONVENTIONS.md).  The mass-matrix solve exploits the block structure of (5.15) (a 3x3 block
of the platform translation and the link, and the diagonal rotor and platform inertias): it is
exact and needs no pivoting (so it works for ``Expression``).
"""

from dataclasses import dataclass, fields

import numpy as np
from pydrake.math import cos, sin
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.robots._plant import Equations, MechanicalPlant_
from drake_stableinv.robots._scalar import AsVector
from drake_stableinv.trajectories import Cycloidal

__all__ = [
    "FlexibleJointParams",
    "FlexibleJointPlant_",
    "FlexibleJointPlant",
    "MassMatrix",
    "BiasTerm",
    "InputMatrix",
    "OutputMatrix",
    "KineticEnergy",
    "PotentialEnergy",
    "DissipationPower",
    "CoordinateTransformation",
    "ThesisReferenceDynamics",
    "ThesisReference",
]

_NQ = 5


@dataclass(frozen=True)
class FlexibleJointParams:
    """Physical parameters of the flexible-joint robot, thesis Table 5.1 (SI units).

    Attributes
    ----------
    M : float
        Total mass of link, rotor and platform [kg]. Default 5.0.
    m : float
        Mass of the link [kg]. Default 0.5.
    r0 : float
        Distance from the link's center of mass to ``(x_p, y_p)`` [m]. Default 0.3.
    I_l : float
        Moment of inertia of the link about ``(x_p, y_p)`` (includes ``m r0^2``) [kg m^2].
        Default 0.6.
    I_r : float
        Moment of inertia of the rotor about ``(x_p, y_p)`` [kg m^2]. Default 0.05.
    I_p : float
        Moment of inertia of the platform about ``(x_p, y_p)`` [kg m^2]. Default 5.0.
    k1 : float
        Linear spring constant between platform and base [N/m]. Default 2600.
    k2 : float
        Angular spring constant between platform and base [N m/rad] (the thesis prints N/rad).
        Default 2960.
    k3 : float
        Torsional spring constant between link and rotor [N m/rad]. Default 8.0.
    b1 : float
        Linear viscous friction between platform and base, on ``x_p`` and ``y_p`` [N s/m].
        Default 14.0.
    b2 : float
        Angular viscous friction between platform and base, on ``theta_p`` [N m s/rad].
        Default 15.0.
    b3 : float
        Viscous friction between link and rotor, on ``theta_l - theta_r`` [N m s/rad].
        Default 0.04.
    b4 : float
        Viscous friction between platform and rotor, on ``theta_r - theta_p`` [N m s/rad].
        Default 0.007.

    Raises
    ------
    ValueError
        If a value is not finite, a mass or inertia is not positive, a stiffness or friction is
        negative, ``m > M``, ``I_l < m r0^2``, or the mass matrix (5.15) is not positive definite
        (``I_l - (m r0)^2 / M <= 0``).
    """

    M: float = 5.0
    m: float = 0.5
    r0: float = 0.3
    I_l: float = 0.6
    I_r: float = 0.05
    I_p: float = 5.0
    k1: float = 2600.0
    k2: float = 2960.0
    k3: float = 8.0
    b1: float = 14.0
    b2: float = 15.0
    b3: float = 0.04
    b4: float = 0.007

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if not np.isfinite(value):
                raise ValueError(f"FlexibleJointParams.{f.name} must be finite, got {value!r}")
        for name in ("M", "I_l", "I_r", "I_p"):
            if getattr(self, name) <= 0.0:
                raise ValueError(
                    f"FlexibleJointParams.{name} must be > 0, got {getattr(self, name)}"
                )
        for name in ("m", "r0", "k1", "k2", "k3", "b1", "b2", "b3", "b4"):
            if getattr(self, name) < 0.0:
                raise ValueError(
                    f"FlexibleJointParams.{name} must be >= 0, got {getattr(self, name)}"
                )
        if self.m > self.M:
            raise ValueError(
                f"FlexibleJointParams: the link mass m = {self.m} exceeds the total mass "
                f"M = {self.M}"
            )
        if self.I_l < self.m * self.r0**2:
            raise ValueError(
                f"FlexibleJointParams: I_l = {self.I_l} is about (x_p, y_p) and must be at least "
                f"m r0^2 = {self.m * self.r0**2}"
            )
        if self._link_schur() <= 0.0:
            raise ValueError(
                "FlexibleJointParams: the mass matrix is singular (I_l - (m r0)^2 / M <= 0)"
            )

    def _link_schur(self):
        # Schur complement of the translational block in the (x_p, y_p, theta_l) block of (5.15).
        return self.I_l - (self.m * self.r0) ** 2 / self.M


def MassMatrix(params, q):
    """Mass matrix ``M(q)`` of (5.15).

    Parameters
    ----------
    params : FlexibleJointParams
    q : (5,) array [m, m, rad, rad, rad]
        ``[x_p, y_p, theta_l, theta_r, theta_p]``; float, AutoDiffXd or Expression.

    Returns
    -------
    (5, 5) ndarray [kg, kg m, kg m^2]
        Symmetric positive definite; dtype float for float ``q``, object otherwise.
    """
    q = AsVector(q, _NQ, "q")
    p = params
    mr = p.m * p.r0
    s, c = sin(q[2]), cos(q[2])
    return np.array(
        [
            [p.M, 0.0, -mr * s, 0.0, 0.0],
            [0.0, p.M, mr * c, 0.0, 0.0],
            [-mr * s, mr * c, p.I_l, 0.0, 0.0],
            [0.0, 0.0, 0.0, p.I_r, 0.0],
            [0.0, 0.0, 0.0, 0.0, p.I_p],
        ]
    )


def BiasTerm(params, q, v):
    """Bias term ``c(q, v)`` ``(5,)`` [N, N, N m, N m, N m] of ``M(q) vdot + c(q, v) = B u`` (the
    corrected (5.11)).

    ``c = H(q, v) + M_2 v + M_3 q`` of (5.12): centrifugal, viscous friction and spring terms.

    Parameters
    ----------
    params : FlexibleJointParams
    q, v : (5,) arrays
        Coordinates [m, m, rad, rad, rad] and their rates [m/s, m/s, rad/s, rad/s, rad/s].
    """
    q = AsVector(q, _NQ, "q")
    v = AsVector(v, _NQ, "v")
    p = params
    mr = p.m * p.r0
    s, c = sin(q[2]), cos(q[2])
    w2 = v[2] * v[2]
    f_lr = p.b3 * (v[2] - v[3]) + p.k3 * (q[2] - q[3])  # link-rotor spring and friction
    f_rp = p.b4 * (v[3] - v[4])  # rotor-platform friction
    return np.array(
        [
            -mr * w2 * c + p.b1 * v[0] + p.k1 * q[0],
            -mr * w2 * s + p.b1 * v[1] + p.k1 * q[1],
            f_lr,
            -f_lr + f_rp,
            p.b2 * v[4] + p.k2 * q[4] - f_rp,
        ]
    )


def InputMatrix(params):
    """Input matrix ``B_u`` of (5.12): ``+u`` on the rotor, ``-u`` on the platform.

    Parameters
    ----------
    params : FlexibleJointParams
        Unused (``B`` is parameter-free); kept for a uniform signature.

    Returns
    -------
    (5, 1) ndarray [-]
    """
    del params
    return np.array([[0.0], [0.0], [0.0], [1.0], [-1.0]])


def OutputMatrix(params):
    """Output matrix ``C`` of (5.14): ``y = C q = theta_l - theta_p``.

    Parameters
    ----------
    params : FlexibleJointParams
        Unused; kept for a uniform signature.

    Returns
    -------
    (1, 5) ndarray [-]
    """
    del params
    return np.array([[0.0, 0.0, 1.0, 0.0, -1.0]])


def KineticEnergy(params, q, v):
    """Kinetic energy (5.1) [J], corrected: ``1/2 v^T M(q) v``.

    ``KE = 1/2 M (xp'^2 + yp'^2) + m r0 thl' (-xp' sin thl + yp' cos thl)
    + 1/2 I_l thl'^2 + 1/2 I_r thr'^2 + 1/2 I_p thp'^2``.

    Parameters
    ----------
    params : FlexibleJointParams
    q : (5,) array [m, m, rad, rad, rad]
    v : (5,) array [m/s, m/s, rad/s, rad/s, rad/s]
    """
    q = AsVector(q, _NQ, "q")
    v = AsVector(v, _NQ, "v")
    p = params
    return (
        0.5 * p.M * (v[0] * v[0] + v[1] * v[1])
        + p.m * p.r0 * v[2] * (-v[0] * sin(q[2]) + v[1] * cos(q[2]))
        + 0.5 * (p.I_l * v[2] * v[2] + p.I_r * v[3] * v[3] + p.I_p * v[4] * v[4])
    )


def PotentialEnergy(params, q):
    """Potential energy (5.2) [J] stored in the three springs.

    ``PE = 1/2 k1 (xp^2 + yp^2) + 1/2 k2 thp^2 + 1/2 k3 (thl - thr)^2``.

    Parameters
    ----------
    params : FlexibleJointParams
    q : (5,) array [m, m, rad, rad, rad]
    """
    q = AsVector(q, _NQ, "q")
    p = params
    d = q[2] - q[3]
    return 0.5 * (p.k1 * (q[0] * q[0] + q[1] * q[1]) + p.k2 * q[4] * q[4] + p.k3 * d * d)


def DissipationPower(params, v):
    """Power removed by the viscous frictions (twice Rayleigh's dissipation function), ``>= 0``.

    ``b1 (xp'^2 + yp'^2) + b2 thp'^2 + b3 (thl' - thr')^2 + b4 (thr' - thp')^2``, so that along
    solutions ``d/dt (KE + PE) = u (thr' - thp') - DissipationPower``.

    Parameters
    ----------
    params : FlexibleJointParams
    v : (5,) array [m/s, m/s, rad/s, rad/s, rad/s]

    Returns
    -------
    scalar [W]
    """
    v = AsVector(v, _NQ, "v")
    p = params
    d_lr = v[2] - v[3]
    d_rp = v[3] - v[4]
    return (
        p.b1 * (v[0] * v[0] + v[1] * v[1])
        + p.b2 * v[4] * v[4]
        + p.b3 * d_lr * d_lr
        + p.b4 * d_rp * d_rp
    )


def _SolveMassMatrix(params, q, r):
    """Solves ``M(q) a = r`` exactly for any scalar type (block structure of (5.15))."""
    p = params
    mr = p.m * p.r0
    s, c = sin(q[2]), cos(q[2])
    # Eliminate x_p'' and y_p'' from the link row (Schur complement, constant: s^2 + c^2 = 1).
    a_l = (r[2] + (mr / p.M) * (s * r[0] - c * r[1])) / p._link_schur()
    return np.array(
        [
            (r[0] + mr * s * a_l) / p.M,
            (r[1] - mr * c * a_l) / p.M,
            a_l,
            r[3] / p.I_r,
            r[4] / p.I_p,
        ]
    )


def _Accelerations(params, q, v, u):
    """``vdot = M(q)^-1 (B u - c(q, v))`` for any scalar type."""
    c = BiasTerm(params, q, v)
    # Element-wise (no numpy ufunc on object arrays, see the module notes).
    r = [-c[0], -c[1], -c[2], u - c[3], -u - c[4]]
    return _SolveMassMatrix(params, q, r)


def _ForwardDynamics(params, q, v, u):
    """``vdot`` of ``(5,)`` ``q``, ``v`` and the ``(1,)`` input ``u``."""
    return _Accelerations(params, q, v, u[0])


def _Output(params, q):
    """``y = theta_l - theta_p`` (5.14), ``(1,)``."""
    return np.array([q[2] - q[4]])


def CoordinateTransformation():
    """The linear change of coordinates (5.21)-(5.24), ``[y, ydot, eta, etadot] = M_phi [q, v]``.

    ``eta = [x_p, y_p, theta_l - theta_r, theta_p]`` (5.20): all the flexible modes.

    Returns
    -------
    (10, 10) ndarray [-]
        ``M_phi``; invertible (``q = [eta_0, eta_1, y + eta_3, y + eta_3 - eta_2, eta_3]``).
    """
    m_phi1 = np.array([[0.0, 0.0, 1.0, 0.0, -1.0]])
    m_phi2 = np.array(
        [
            [1.0, 0.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, -1.0, 0.0],
            [0.0, 0.0, 0.0, 0.0, 1.0],
        ]
    )
    z1 = np.zeros((1, _NQ))
    z2 = np.zeros((4, _NQ))
    return np.block([[m_phi1, z1], [z1, m_phi1], [m_phi2, z2], [z2, m_phi2]])


def ThesisReferenceDynamics(params, y, ydot, yddot, eta, etadot):
    """Reference dynamics (5.27) / (5.30) and inverse-dynamics output (5.25), corrected.

    In the coordinates (5.20), ``eta = [x_p, y_p, theta_lr, theta_p]`` with
    ``theta_lr = theta_l - theta_r`` (5.28), and with ``theta_l = theta_p + y``, the rows of (5.27)
    are rows 1-3 of (5.11) and the sum of its rows 4 and 5 (which eliminates ``u``):

    - ``M xp'' - m r0 thl'' sin thl - m r0 thl'^2 cos thl + b1 xp' + k1 xp = 0``
      (sign of the ``thl'^2`` term corrected),
    - ``M yp'' + m r0 thl'' cos thl - m r0 thl'^2 sin thl + b1 yp' + k1 yp = 0``,
    - ``I_l thl'' + m r0 (-xp'' sin thl + yp'' cos thl) + b3 thlr' + k3 thlr = 0``
      (the slip term ``-m r0 thl' (xp' cos thl + yp' sin thl)`` dropped),
    - ``(I_r + I_p) thp'' - I_r thlr'' + I_r y'' - b3 thlr' + b2 thp' - k3 thlr + k2 thp = 0``,

    where ``thl'' = thp'' + y''``.  They are solved for ``eta''`` in closed form.  The input follows
    from row 5 of (5.11), ``u = -(I_p thp'' + b2 thp' + k2 thp - b4 (thr' - thp'))`` with
    ``thr' - thp' = y' - thlr'``; this equals ``I_p (y'' - alpha)`` of (5.19), (5.25).

    With ``y = ydot = yddot = 0`` this is the zero dynamics (5.29).

    Parameters
    ----------
    params : FlexibleJointParams
    y, ydot, yddot : scalar [rad, rad/s, rad/s^2]
        The (desired) output ``theta_l - theta_p`` and its first two derivatives.
    eta : (4,) array [m, m, rad, rad]
        ``[x_p, y_p, theta_l - theta_r, theta_p]``.
    etadot : (4,) array [m/s, m/s, rad/s, rad/s]

    Returns
    -------
    eta_ddot : (4,) ndarray [m/s^2, m/s^2, rad/s^2, rad/s^2]
    u : scalar [N m]
        The motor torque that keeps ``y`` on the given trajectory.
    """
    eta = AsVector(eta, 4, "eta")
    etadot = AsVector(etadot, 4, "etadot")
    p = params
    mr = p.m * p.r0
    th_l = eta[3] + y
    w = etadot[3] + ydot  # theta_l'
    s, c = sin(th_l), cos(th_l)
    w2 = w * w
    # Everything of rows 1-4 except the eta'' terms.
    f1 = -mr * yddot * s - mr * w2 * c + p.b1 * etadot[0] + p.k1 * eta[0]
    f2 = mr * yddot * c - mr * w2 * s + p.b1 * etadot[1] + p.k1 * eta[1]
    f3 = p.I_l * yddot + p.b3 * etadot[2] + p.k3 * eta[2]
    f4 = p.I_r * yddot - p.b3 * etadot[2] + p.b2 * etadot[3] - p.k3 * eta[2] + p.k2 * eta[3]
    # Rows 1-3 in (xp'', yp'', thp'') have the link block of (5.15); row 4 then gives thlr''.
    a_p = -(f3 + (mr / p.M) * (s * f1 - c * f2)) / p._link_schur()
    a_x = (mr * s * a_p - f1) / p.M
    a_y = (-mr * c * a_p - f2) / p.M
    a_lr = ((p.I_r + p.I_p) * a_p + f4) / p.I_r
    u = -(p.I_p * a_p + p.b2 * etadot[3] + p.k2 * eta[3] - p.b4 * (ydot - etadot[2]))
    return np.array([a_x, a_y, a_lr, a_p]), u


@TemplateSystem.define("FlexibleJointPlant_")
def FlexibleJointPlant_(T):
    class Impl(MechanicalPlant_(T)):
        """Flexible-joint robot on a wobbly platform (thesis Ch. 5), scalar-generic.

        ``M(q) vdot + c(q, v) = B u`` with :func:`MassMatrix`, :func:`BiasTerm`,
        :func:`InputMatrix`; state ``x = [q, v]`` (10), ``q = [x_p, y_p, theta_l, theta_r,
        theta_p]``; output ``y = theta_l - theta_p`` (5.14).  No direct feedthrough.

        .. pydrake_system::

            name: FlexibleJointPlant
            input_ports:
            - u
            output_ports:
            - state
            - y

        - ``u`` (1): motor torque [N m], ``+u`` on the rotor, ``-u`` on the platform.
        - ``state`` (10): ``[q, v]`` [m, m, rad, rad, rad, m/s, m/s, rad/s, rad/s, rad/s].
        - ``y`` (1): ``theta_l - theta_p`` [rad].

        Parameters
        ----------
        params : FlexibleJointParams
            Physical parameters (Table 5.1 by default); kept by scalar conversion.

        Notes
        -----
        Implements the duck-typed mechanical protocol of
        ``drake_stableinv.inversion.mechanical`` (``num_positions``, ``MassMatrix``,
        ``BiasTerm``, ``InputMatrix``, ``OutputMatrix``).
        """

        _EQUATIONS = Equations(mass_matrix=MassMatrix, bias_term=BiasTerm,
                               input_matrix=InputMatrix, forward_dynamics=_ForwardDynamics,
                               output=_Output)

        def _construct(self, params=FlexibleJointParams(), converter=None):
            if not isinstance(params, FlexibleJointParams):
                raise TypeError(
                    f"params must be a FlexibleJointParams, got {type(params).__name__}"
                )
            self._DeclarePlant(params, converter, num_positions=_NQ, num_inputs=1, num_outputs=1)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, converter=converter)

        def OutputMatrix(self):
            """:func:`OutputMatrix`, ``(1, 5)``."""
            return OutputMatrix(self._params)

    return Impl


FlexibleJointPlant = FlexibleJointPlant_[None]


def ThesisReference() -> Cycloidal:
    """The thesis's reference (5.34): ``y_d = 2 (t - t0) - sin(2 pi (t - t0)) / pi`` on
    ``[t0, tf] = [1, 2]`` s, from 0 to 2 rad (a cycloid)."""
    return Cycloidal(1.0, 2.0, [0.0], [2.0])
