"""Planar free-floating flexible space robot (thesis Chapter 7, Appendix C).

A rigid spacecraft (mass ``m_x0``, inertia ``i_x0`` about its mass centre) carries the two-link
flexible arm of :mod:`drake_stableinv.robots.flexible_arm` (reused: :func:`ArmInertialTerms` with a
:class:`FloatingBase`), with the clamped-free admissible functions (7.2)-(7.3), two per link.

Coordinates (7.4)-(7.5): ``psi = [x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]`` (world
position of the spacecraft mass centre [m], its attitude [rad], joint angles [rad], modal
coordinates [m]); state ``x = [psi, psidot]`` (18).  Equations of motion (7.6)-(7.15), (7.36):

    M(psi) psidd + H(psi, psid) + C psid + K psi = B_u u + B_1(theta0) u_bar,

``B_u = [0; I_2; 0]`` (7.10), ``K``, ``C = alpha_d K`` (7.11)-(7.14), ``B_1`` (7.40) the optional
spacecraft forces (along the body axes) and torque of the augmented dynamics (7.36).

Geometry (Appendix C, Fig. 7.1).  ``theta1`` is measured from the spacecraft's body *vertical*
axis, counter-clockwise, so the hub tangent of link 1 has the world angle
``pi/2 + theta0 + theta1``; the hub of link 1 is at ``(d, h)`` in the body frame.  These are the
readings under which Appendix C's formulas hold (``f_1(theta1) = h cos theta1 - d sin theta1`` is
the hub offset projected on link 1: ``h`` is along the vertical axis, although the prose calls it
horizontal; DESIGN.md erratum).  The offset is not given in the thesis: it is a parameter.

Output (7.16)-(7.17): the tip position relative to the hub of link 1 in the body frame,
``y = [y1, y2]`` with ``y2`` along the body vertical axis and ``y1`` along the direction a positive
joint rotation moves the tip (the body ``-x`` axis, as (7.16) prints ``y1 = l1 sin(...) + ...``):

- ``output="exact"`` (default): the true tip ``r_2(l2)`` of the kinematics (6.9)-(6.10),
  ``Y = e^{i phi1} (l1 + i w1(l1)) + e^{i phi2} (l2 + i w2(l2))`` (``Y = y2 + i y1``);
- ``output="thesis"``: (7.16)-(7.17), ``Y = l1 e^{i(theta1 + w1/l1)} + l2 e^{i(phi2 + w2/l2)}``.

The two agree to first order in the deflection.

Kinematics.  ``kinematics="exact"`` (default) uses the exact velocities of (6.9)-(6.10);
``"thesis"`` the velocities (6.11)-(6.14) that drop the ``-w phidot`` terms.  Appendix C's mass
matrix (:func:`AppendixCMassMatrix`, transcribed with its errata: ``B3`` printed transposed, ``h`` /
``d`` swapped in the prose) is the thesis-kinematics one; it equals the exact one at zero deflection.

Mode normalization.  The thesis's constants ``k_j`` of (7.2) multiply the whole bracket
(``k = (1, 0.01)``, Sec. 7.5.1); with them the modal coordinates are ``~1/6`` and ``~1`` times the
tip deflections of the two modes.

Zero-momentum reduction (exact).  Without external forces the linear momentum and the angular
momentum are conserved; from rest they are zero, and the three momentum equations
``M_vv vdot + M_vr rdot = 0`` (``r = [theta, q]``, ``v = [x0, y0, theta0]``) eliminate the
spacecraft: ``vdot = J_v(r) rdot`` in the body frame.  The arm then obeys the mechanical system

    M_r(r) rdd + c_r(r, rd) = B u,     M_r = M_rr - M_rv M_vv^-1 M_vr,
    c_r = H_r - M_rv M_vv^-1 H_v + K q + C qd       (H at psid = (J_v rd, rd)),

which is independent of ``(x0, y0, theta0)`` (symmetry).  Its linearization at a rest configuration
is the thesis's augmented-output-plus-nonholonomic-constraint construction (7.46)-(7.51)
(:func:`ThesisLinearZeroDynamics`).  Plants: :class:`SpaceRobotPlant` (the full 18-state model),
:class:`ZeroMomentumPlant` (the reduced 12-state model, coordinates ``r``) and
:class:`TipCoordinatePlant` (the same reduced model in the coordinates ``s = [y, q]`` of the
thesis's inverse kinematics (7.41)-(7.43), where the output is linear in the state, for the
nonlinear inverse).

Scalar types.  The plants convert to AutoDiffXd and Expression: the generic path goes through
:func:`~drake_stableinv.robots.flexible_arm.ArmInertialTerms`; floats use a vectorized
implementation of the same equations (batched over samples, for simulation and inversion), checked
against it in the tests.  (Single float samples also use the ArmInertialTerms path, which is
faster than the vectorized one for one sample.)
"""

import functools
from dataclasses import dataclass, fields

import numpy as np
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.robots.assumed_modes import LinkModes
from drake_stableinv.robots.flexible_arm import ArmInertialTerms, FlexibleArmParams, FloatingBase

__all__ = [
    "SpaceRobotParams",
    "SpaceRobotPlant_",
    "SpaceRobotPlant",
    "ZeroMomentumPlant_",
    "ZeroMomentumPlant",
    "TipCoordinatePlant_",
    "TipCoordinatePlant",
    "MassMatrix",
    "BiasTerm",
    "InertialTerms",
    "StiffnessMatrix",
    "DampingMatrix",
    "InputMatrix",
    "SpacecraftInputMatrix",
    "ForwardDynamics",
    "Momentum",
    "KineticEnergy",
    "PotentialEnergy",
    "TipPosition",
    "TipJacobian",
    "TipVelocityProduct",
    "InverseKinematics",
    "AppendixCMassMatrix",
    "ReducedMassMatrix",
    "ReducedBiasTerm",
    "ReducedForwardDynamics",
    "ReducedInputMatrix",
    "SpacecraftVelocityJacobian",
    "DecouplingMatrix",
    "SpacecraftRates",
    "FullStateFromReduced",
    "ReducedFromTipCoordinates",
    "TipCoordinatesFromReduced",
    "ReducedLinearization",
    "ThesisLinearZeroDynamics",
    "LinearZeroDynamics",
    "ArmPolylines",
    "SpacecraftOutline",
    "NUM_POSITIONS",
    "NUM_REDUCED",
]

NUM_POSITIONS = 9  #: ``psi`` = [x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]
NUM_REDUCED = 6  #: ``r`` = [theta1, theta2, q11, q12, q21, q22]
_KINEMATICS = ("exact", "thesis")
_OUTPUTS = ("exact", "thesis")


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SpaceRobotParams:
    """Parameters of the flexible space robot (defaults: thesis Sec. 7.5.1).

    Attributes
    ----------
    m_x0 : float
        Spacecraft mass [kg].  100.
    i_x0 : float
        Spacecraft moment of inertia about its mass centre [kg m^2].  150.
    l1, l2 : float
        Link lengths [m].  5, 5.
    rho1, rho2 : float
        Mass per unit length [kg/m].  0.2, 0.2.
    EI1, EI2 : float
        Bending stiffness ``e_i`` [N m^2] (the thesis prints N/m^2).  40, 40.
    m_e1, m_e2 : float
        Tip masses [kg].  0.1, 0.1.
    i_b1, i_b2 : float
        Hub inertias [kg m^2].  20, 20.
    alpha_d : float
        Damping ratio of both links, ``C_i = alpha_d K_i`` [s] (7.14).  0.025.
    k1, k2 : float
        Constants of the admissible functions (7.2), multiplying the whole bracket (dimensionless).
        1, 0.01 (Sec. 7.5.1).
    h, d : float
        Hub of link 1 in the spacecraft body frame [m]: ``h`` along the body vertical axis (the
        ``theta1 = 0`` direction), ``d`` along the body ``x`` axis (Appendix C's formulas).  Not
        given by the thesis; default ``h = 1.5, d = 0``: the centre of the top face of a uniform
        square spacecraft with the thesis's mass and inertia (side ``sqrt(6 i_x0 / m_x0) = 3`` m).
    kinematics : {"exact", "thesis"}
        Exact velocities of (6.9)-(6.10) (default) or (6.11)-(6.14) (Appendix C's model).
    output : {"exact", "thesis"}
        The true tip position (default) or (7.16)-(7.17).
    """

    m_x0: float = 100.0
    i_x0: float = 150.0
    l1: float = 5.0
    l2: float = 5.0
    rho1: float = 0.2
    rho2: float = 0.2
    EI1: float = 40.0
    EI2: float = 40.0
    m_e1: float = 0.1
    m_e2: float = 0.1
    i_b1: float = 20.0
    i_b2: float = 20.0
    alpha_d: float = 0.025
    k1: float = 1.0
    k2: float = 0.01
    h: float = 1.5
    d: float = 0.0
    kinematics: str = "exact"
    output: str = "exact"

    def __post_init__(self):
        for f in fields(self):
            if f.name in ("kinematics", "output"):
                continue
            value = getattr(self, f.name)
            try:
                value = float(value)
            except (TypeError, ValueError) as err:
                raise ValueError(f"SpaceRobotParams: {f.name} must be a number") from err
            if not np.isfinite(value):
                raise ValueError(f"SpaceRobotParams: {f.name} must be finite, got {value}")
            object.__setattr__(self, f.name, value)
        for name in ("m_x0", "i_x0", "l1", "l2"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SpaceRobotParams: {name} must be > 0, got {getattr(self, name)}")
        for name in ("rho1", "rho2", "EI1", "EI2", "m_e1", "m_e2", "i_b1", "i_b2", "alpha_d"):
            if getattr(self, name) < 0:
                raise ValueError(f"SpaceRobotParams: {name} must be >= 0, got {getattr(self, name)}")
        if self.k1 == 0 or self.k2 == 0:
            raise ValueError("SpaceRobotParams: k1 and k2 must be nonzero")
        if self.kinematics not in _KINEMATICS:
            raise ValueError(f"SpaceRobotParams: kinematics must be one of {_KINEMATICS}")
        if self.output not in _OUTPUTS:
            raise ValueError(f"SpaceRobotParams: output must be one of {_OUTPUTS}")

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """Field names (the ``--set`` names of the command line)."""
        return tuple(f.name for f in fields(cls))

    def ArmParams(self) -> FlexibleArmParams:
        """The arm as :class:`FlexibleArmParams` with *unit* mode constants (the constants
        ``k_j`` are applied by a change of coordinates, see :func:`_ModeScaling`)."""
        return FlexibleArmParams(
            l=(self.l1, self.l2), rho=(self.rho1, self.rho2), EI=(self.EI1, self.EI2),
            m_e=(self.m_e1, self.m_e2), i_b=(self.i_b1, self.i_b2), alpha_d=self.alpha_d,
            num_modes=2, mode_kind="clamped_free", mode_scale=1.0, kinematics=self.kinematics,
            output="linear")

    def Base(self) -> FloatingBase:
        """The spacecraft as the arm's :class:`FloatingBase`: hub at ``(d, h)``, angle ``pi/2``."""
        return FloatingBase(offset=(self.d, self.h), angle=np.pi / 2)

    def Modes(self) -> tuple[LinkModes, LinkModes]:
        """The admissible functions (7.2) of both links, with the constants ``(k1, k2)``."""
        return _Data(self).modes


# --------------------------------------------------------------------------------------------
# Precomputed data
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Model:
    modes: tuple
    Q: tuple            # per link (4, 4) Gram matrix int rho* b b^T, b = [1, z, sigma_1, sigma_2]
    b_tip: tuple        # per link (4,) basis at z = l
    sig_tip: tuple      # per link (2,) sigma(l)
    slope: tuple        # per link (2,) sigma'(l)
    l: tuple
    i_b: tuple
    K: np.ndarray       # (9, 9)
    C: np.ndarray       # (9, 9)
    Bu: np.ndarray      # (9, 2)
    scaling: np.ndarray  # (9,) coordinates of ArmInertialTerms = scaling * psi
    exact: bool
    exact_output: bool
    arm: FlexibleArmParams
    base: FloatingBase


@functools.lru_cache(maxsize=64)
def _Data(params: SpaceRobotParams) -> _Model:
    modes, Q, b_tip, sig, slope = [], [], [], [], []
    per = ((params.l1, params.rho1, params.EI1, params.m_e1),
           (params.l2, params.rho2, params.EI2, params.m_e2))
    for l, rho, EI, me in per:
        m = LinkModes(kind="clamped_free", num_modes=2, l=l, rho=rho, EI=EI,
                      scale=(params.k1, params.k2))
        q = np.zeros((4, 4))
        q[0, 0] = m.mass
        q[0, 1] = q[1, 0] = m.static_moment
        q[1, 1] = m.hub_inertia
        q[0, 2:] = q[2:, 0] = m.mass_integral
        q[1, 2:] = q[2:, 1] = m.first_moment
        q[2:, 2:] = m.mass_matrix
        bt = np.concatenate([[1.0, l], m.tip_value])
        q = q + me * np.outer(bt, bt)
        modes.append(m)
        Q.append(_Frozen(q))
        b_tip.append(_Frozen(bt))
        sig.append(_Frozen(m.tip_value.copy()))
        slope.append(_Frozen(m.tip_slope.copy()))
    K = np.zeros((9, 9))
    K[5:7, 5:7] = modes[0].stiffness_matrix
    K[7:9, 7:9] = modes[1].stiffness_matrix
    Bu = np.zeros((9, 2))
    Bu[3, 0] = Bu[4, 1] = 1.0
    scaling = np.array([1, 1, 1, 1, 1, params.k1, params.k2, params.k1, params.k2], dtype=float)
    return _Model(modes=tuple(modes), Q=tuple(Q), b_tip=tuple(b_tip), sig_tip=tuple(sig),
                  slope=tuple(slope), l=(params.l1, params.l2), i_b=(params.i_b1, params.i_b2),
                  K=_Frozen(K), C=_Frozen(params.alpha_d * K), Bu=_Frozen(Bu),
                  scaling=_Frozen(scaling), exact=params.kinematics == "exact",
                  exact_output=params.output == "exact", arm=params.ArmParams(),
                  base=params.Base())


def _Frozen(a):
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _IsGeneric(*arrays) -> bool:
    return any(np.asarray(a).dtype == object for a in arrays)


def _ObjectMath(fn):
    """Silence numpy's floating-point status checks on object (AutoDiff / Expression) arrays
    (spurious 'invalid value' warnings after pydrake symbolic arithmetic; see CONVENTIONS.md)."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        if any(isinstance(x, np.ndarray | list | tuple) and _IsGeneric(x)
               for x in (*args, *kwargs.values())):
            with np.errstate(all="ignore"):
                return fn(*args, **kwargs)
        return fn(*args, **kwargs)

    return wrapper


def _AsVector(x, n, name):
    x = np.asarray(x)
    if x.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {x.shape}")
    if x.dtype != object:
        x = x.astype(float, copy=False)
    return x


def _Solve(A, b):
    """``A x = b`` (``A`` symmetric positive definite); object arrays by elimination."""
    if A.dtype != object and np.asarray(b).dtype != object:
        return np.linalg.solve(A, b)
    A = np.array(A, dtype=object)
    x = np.array(b, dtype=object)
    n = A.shape[0]
    for k in range(n - 1):
        f = A[k + 1:, k] / A[k, k]
        A[k + 1:, k + 1:] -= np.outer(f, A[k, k + 1:])
        if x.ndim > 1:
            x[k + 1:] -= np.outer(f, x[k])
        else:
            x[k + 1:] -= f * x[k]
    for k in range(n - 1, -1, -1):
        x[k] = (x[k] - A[k, k + 1:] @ x[k + 1:]) / A[k, k]
    return x


# --------------------------------------------------------------------------------------------
# Inertial terms: generic (through ArmInertialTerms) and vectorized float
# --------------------------------------------------------------------------------------------


def _GenericInertial(params, psi, v):
    """``M``, ``H`` of arm and spacecraft through flexible_arm.ArmInertialTerms (any scalar)."""
    data = _Data(params)
    s = data.scaling
    M_hat, H_hat = ArmInertialTerms(data.arm, s * psi, s * v, base=data.base)
    M = s[:, None] * M_hat * s[None, :]
    H = s * H_hat
    M[0, 0] = M[0, 0] + params.m_x0
    M[1, 1] = M[1, 1] + params.m_x0
    M[2, 2] = M[2, 2] + params.i_x0
    return M, H


def _BatchInertial(params, psi, v, want_bias=True):
    """Vectorized ``M (K, 9, 9)`` and ``H (9, K)`` for float ``psi, v (9, K)``.

    The same construction as flexible_arm's ``_Inertial`` (point velocity of link ``i`` in the
    basis ``b(z) = [1, z, sigma_i1, sigma_i2]``, ``M = sum Q_kl J_k^T J_l + i_b a a^T``,
    ``H = sum Q_kl J_k^T (Jdot v)_l``), for the exact or the thesis kinematics.
    """
    data = _Data(params)
    n, Kn = psi.shape
    M = np.zeros((Kn, n, n))
    H = np.zeros((n, Kn))
    a = np.zeros(n)
    a[2] = 1.0
    c0, s0 = np.cos(psi[2]), np.sin(psi[2])
    ox, oy = params.d, params.h
    p = np.array([c0 * ox - s0 * oy, s0 * ox + c0 * oy])  # (2, K)
    J_b = np.zeros((2, n, Kn))
    J_b[0, 0] = 1.0
    J_b[1, 1] = 1.0
    J_b[0, 2] = -p[1]
    J_b[1, 2] = p[0]
    A_b = -(v[2] ** 2) * p
    D_b = np.zeros((2, n, Kn))
    exact = data.exact
    phi0 = np.pi / 2
    for i in range(2):
        th = 3 + i
        a[th] += 1.0
        cols = np.arange(5 + 2 * i, 7 + 2 * i)
        phi = phi0 + a @ psi
        phid = a @ v
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-ez[1], ez[0]])
        qi, vi = psi[cols], v[cols]
        Jc = np.zeros((4, 2, n, Kn))
        Jc[0] = J_b
        Jc[1] = ew[:, None, :] * a[None, :, None]
        ez_a = ez[:, None, :] * a[None, :, None]
        for j in range(2):
            Jc[2 + j, :, cols[j]] = ew
            if exact:
                Jc[2 + j] -= qi[j][None, None, :] * ez_a
        Q = data.Q[i]
        QJ = np.einsum("kl,lanK->kanK", Q, Jc)
        M += np.einsum("kanK,kamK->Knm", Jc, QJ)
        M += data.i_b[i] * np.outer(a, a)[None]
        if want_bias:
            Ac = np.zeros((4, 2, Kn))
            Ac[0] = A_b
            Ac[1] = -(phid**2) * ez
            for j in range(2):
                if exact:
                    Ac[2 + j] = -(phid**2) * qi[j] * ew - 2.0 * phid * vi[j] * ez
                else:
                    Ac[2 + j] = -phid * vi[j] * ez
            H += np.einsum("kanK,kaK->nK", QJ, Ac)
            if not exact:
                Dc = np.zeros((4, 2, n, Kn))
                Dc[0] = D_b
                for j in range(2):
                    Dc[2 + j] = vi[j][None, None, :] * ez_a
                    Dc[2 + j, 0, cols[j]] -= phid * ez[0]
                    Dc[2 + j, 1, cols[j]] -= phid * ez[1]
                Vc = np.einsum("kanK,nK->kaK", Jc, v)
                H += np.einsum("kanK,kl,laK->nK", Dc, Q, Vc)
                D_b = np.einsum("k,kanK->anK", data.b_tip[i], Dc)
            A_b = np.einsum("k,kaK->aK", data.b_tip[i], Ac)
        J_b = np.einsum("k,kanK->anK", data.b_tip[i], Jc)
        a[cols] += data.slope[i]
    M[:, 0, 0] += params.m_x0
    M[:, 1, 1] += params.m_x0
    M[:, 2, 2] += params.i_x0
    return M, H


@_ObjectMath
def InertialTerms(params: SpaceRobotParams, psi, v):
    """Mass matrix and velocity-product terms of the whole robot.

    Parameters
    ----------
    params : SpaceRobotParams
    psi, v : (9,) arrays (float, AutoDiffXd or Expression)
        Coordinates (7.4) and their rates.

    Returns
    -------
    M : (9, 9) array
        ``M(psi)`` [kg, kg m, kg m^2], symmetric positive definite (Appendix C).
    H : (9,) array
        ``H(psi, psidot)`` (7.15).
    """
    psi = _AsVector(psi, 9, "psi")
    v = _AsVector(v, 9, "v")
    return _GenericInertial(params, psi, v)


@_ObjectMath
def MassMatrix(params: SpaceRobotParams, psi) -> np.ndarray:
    """``M(psi)``, ``(9, 9)`` (spacecraft included).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    psi : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m].

    Returns
    -------
    (9, 9) ndarray
        The symmetric positive definite inertia matrix (Appendix C; with ``params.kinematics``)
        [kg, kg m, kg m^2], of the scalar type of ``psi``.

    Raises
    ------
    ValueError
        ``psi`` does not have shape ``(9,)``.
    """
    psi = _AsVector(psi, 9, "psi")
    return _GenericInertial(params, psi, np.zeros(9))[0]


def StiffnessMatrix(params: SpaceRobotParams) -> np.ndarray:
    """``K`` (7.11)-(7.12), ``(9, 9)`` [N/m].

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.

    Returns
    -------
    (9, 9) ndarray
        Read-only; nonzero only in the modal block ``K_q = diag(K_1, K_2)`` (rows/columns 5-8).
    """
    return _Data(params).K


def DampingMatrix(params: SpaceRobotParams) -> np.ndarray:
    """``C = alpha_d K`` (7.13)-(7.14), ``(9, 9)`` [N s/m].

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.  One damping ratio ``alpha_d`` for both links.

    Returns
    -------
    (9, 9) ndarray
        Read-only.
    """
    return _Data(params).C


def InputMatrix(params: SpaceRobotParams) -> np.ndarray:
    """Joint-torque distribution ``B_u`` (7.10), ``(9, 2)``.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.

    Returns
    -------
    (9, 2) ndarray
        Read-only ``[0_(2x3), I_2, 0_(2x4)]^T``: the torques ``u`` act on ``theta1, theta2``.
    """
    return _Data(params).Bu


@_ObjectMath
def SpacecraftInputMatrix(params: SpaceRobotParams, psi) -> np.ndarray:
    """``[B_1(theta0); 0]`` (7.40), ``(9, 3)``: body-axis forces [N] and torque [N m] on the
    spacecraft mass centre.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot (the matrix does not depend on it).
    psi : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m].  Only ``theta0 = psi[2]`` is used.

    Returns
    -------
    (9, 3) ndarray
        ``B_1(theta0)`` (the rotation by ``theta0``) in rows 0-2, zeros below.
    """
    psi = _AsVector(psi, 9, "psi")
    c, s = np.cos(psi[2]), np.sin(psi[2])
    B = np.zeros((9, 3), dtype=psi.dtype)
    B[0, 0], B[0, 1] = c, -s
    B[1, 0], B[1, 1] = s, c
    B[2, 2] = 1.0
    return B


@_ObjectMath
def BiasTerm(params: SpaceRobotParams, psi, v) -> np.ndarray:
    """``c = H(psi, psidot) + C psidot + K psi`` (7.9), ``(9,)``.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    psi, v : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m] and their rates ``psidot`` [m/s, rad/s].

    Returns
    -------
    (9,) ndarray
        ``c`` [N, N m] with ``H`` of (7.15), so that ``M psidd + c = B_u u`` (7.9).
    """
    data = _Data(params)
    _, H = InertialTerms(params, psi, v)
    return H + data.K @ _AsVector(psi, 9, "psi") + data.C @ _AsVector(v, 9, "v")


@_ObjectMath
def ForwardDynamics(params: SpaceRobotParams, psi, v, u, u_bar=None) -> np.ndarray:
    """``psidd = M^-1 (B_u u + B_1 u_bar - c)``, ``(9,)``; ``u`` (2,) [N m], ``u_bar`` (3,) or None.

    The equations of motion (7.9), with the spacecraft forces of the augmented dynamics (7.36).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    psi, v : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m] and their rates ``psidot`` [m/s, rad/s].
    u : (2,) array_like
        Joint torques [N m].
    u_bar : (3,) array_like, optional
        Body-axis forces [N] and torque [N m] on the spacecraft (7.40); None (default): none, the
        free-floating robot.

    Returns
    -------
    (9,) ndarray
        ``psidd`` [m/s^2, rad/s^2].

    Raises
    ------
    ValueError
        An argument of the wrong shape.
    """
    data = _Data(params)
    psi = _AsVector(psi, 9, "psi")
    v = _AsVector(v, 9, "v")
    u = _AsVector(u, 2, "u")
    M, H = InertialTerms(params, psi, v)
    rhs = data.Bu @ u - (H + data.K @ psi + data.C @ v)
    if u_bar is not None:
        rhs = rhs + SpacecraftInputMatrix(params, psi) @ _AsVector(u_bar, 3, "u_bar")
    return _Solve(M, rhs)


@_ObjectMath
def Momentum(params: SpaceRobotParams, psi, v) -> np.ndarray:
    """World linear momentum ``(P_x, P_y)`` [kg m/s] and angular momentum about the world origin
    ``L`` [kg m^2/s] of the whole robot, ``(3,)``.

    ``[P; L_c] = M[:3] psidot`` are the momenta conjugate to ``(x0, y0, theta0)`` (``L_c`` about
    the spacecraft mass centre); ``L = L_c + x0 P_y - y0 P_x``.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    psi, v : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m] and their rates ``psidot`` [m/s, rad/s].

    Returns
    -------
    (3,) ndarray
        ``[P_x, P_y, L]``; conserved without external forces.
    """
    psi = _AsVector(psi, 9, "psi")
    v = _AsVector(v, 9, "v")
    p = MassMatrix(params, psi)[:3] @ v
    return np.array([p[0], p[1], p[2] + psi[0] * p[1] - psi[1] * p[0]])


@_ObjectMath
def KineticEnergy(params: SpaceRobotParams, psi, v):
    """``1/2 psidot^T M(psi) psidot`` [J].

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    psi, v : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m] and their rates ``psidot`` [m/s, rad/s].

    Returns
    -------
    scalar
        The kinetic energy of spacecraft and arm [J].
    """
    v = _AsVector(v, 9, "v")
    return 0.5 * (v @ (MassMatrix(params, psi) @ v))


@_ObjectMath
def PotentialEnergy(params: SpaceRobotParams, psi):
    """Elastic energy ``1/2 psi^T K psi`` [J].

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    psi : (9,) array_like (float, AutoDiffXd or Expression)
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m].

    Returns
    -------
    scalar
        The strain energy of the two links [J] (no gravity in orbit).
    """
    psi = _AsVector(psi, 9, "psi")
    return 0.5 * (psi @ (_Data(params).K @ psi))


# --------------------------------------------------------------------------------------------
# Output (7.16)-(7.17), its derivatives and the inverse kinematics (7.41)-(7.43)
# --------------------------------------------------------------------------------------------
# Planar vectors are pairs (re, im) of "Y = y2 + i y1" (real axis: the body vertical axis).


def _Rot(phi, re, im):
    """``e^{i phi} (re + i im)``."""
    c, s = np.cos(phi), np.sin(phi)
    return c * re - s * im, s * re + c * im


def _Arm(params, r):
    """Pieces of the output: per link ``(angle, (re, im) of the link's tip vector)``.

    ``r`` is ``[theta1, theta2, q11, q12, q21, q22]`` (any trailing shape)."""
    data = _Data(params)
    th1, th2 = r[0], r[1]
    q1, q2 = r[2:4], r[4:6]
    w1 = data.sig_tip[0] @ q1 if q1.ndim == 1 else np.tensordot(data.sig_tip[0], q1, 1)
    w2 = data.sig_tip[1] @ q2 if q2.ndim == 1 else np.tensordot(data.sig_tip[1], q2, 1)
    s1 = data.slope[0] @ q1 if q1.ndim == 1 else np.tensordot(data.slope[0], q1, 1)
    l1, l2 = data.l
    phi1 = th1
    phi2 = th1 + th2 + s1
    if data.exact_output:
        Y1 = _Rot(phi1, l1, w1)
        Y2 = _Rot(phi2, l2, w2)
    else:
        Y1 = _Rot(phi1 + w1 / l1, l1, 0.0)
        Y2 = _Rot(phi2 + w2 / l2, l2, 0.0)
    return (phi1, Y1, w1), (phi2, Y2, w2)


def _Reduced(x):
    """``r`` from ``psi`` (9) or ``r`` (6)."""
    x = np.asarray(x)
    return x[3:] if x.shape[0] == 9 else x


@_ObjectMath
def TipPosition(params: SpaceRobotParams, r) -> np.ndarray:
    """Output ``y = [y1, y2]`` [m] (7.16)-(7.17) of ``r`` (6) or ``psi`` (9); trailing sample axes
    allowed (``(6, K)`` gives ``(2, K)``).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot; ``params.output`` selects the exact tip or (7.16)-(7.17).
    r : (6,) or (6, K) array_like, or (9,) / (9, K)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m], or the
        full ``psi`` (its spacecraft pose is not used: the output is in the body frame).

    Returns
    -------
    (2,) or (2, K) ndarray
        The tip relative to the hub of link 1 in the body frame [m].
    """
    r = _Reduced(r)
    (_, Y1, _), (_, Y2, _) = _Arm(params, r)
    return np.array([Y1[1] + Y2[1], Y1[0] + Y2[0]])


@_ObjectMath
def TipJacobian(params: SpaceRobotParams, r) -> np.ndarray:
    """``dy/dr``, ``(2, 6)`` (or ``(2, 6, K)``).

    The Jacobian of :func:`TipPosition` with respect to the arm coordinates ``r``.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r : (6,) or (6, K) array_like, or (9,) / (9, K)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] (or
        ``psi``, whose first three entries are ignored).

    Returns
    -------
    (2, 6) or (2, 6, K) ndarray
        [m/rad, m/m]; columns in the order of ``r``.
    """
    data = _Data(params)
    r = _Reduced(r)
    (phi1, Y1, _), (phi2, Y2, _) = _Arm(params, r)
    Yre, Yim = Y1[0] + Y2[0], Y1[1] + Y2[1]
    cols = []
    # d/dtheta1: i Y ; d/dtheta2: i Y2  (i (re, im) = (-im, re))
    cols.append((-Yim, Yre))
    cols.append((-Y2[1], Y2[0]))
    l1, l2 = data.l
    for j in range(2):
        sj, dj = data.sig_tip[0][j], data.slope[0][j]
        if data.exact_output:
            e = _Rot(phi1, 0.0, sj)  # e^{i phi1} i sigma
        else:
            e = (-Y1[1] * sj / l1, Y1[0] * sj / l1)  # i Y1 sigma / l1
        cols.append((e[0] - dj * Y2[1], e[1] + dj * Y2[0]))
    for j in range(2):
        sj = data.sig_tip[1][j]
        if data.exact_output:
            e = _Rot(phi2, 0.0, sj)
        else:
            e = (-Y2[1] * sj / l2, Y2[0] * sj / l2)
        cols.append(e)
    shape = np.shape(Yre)
    dt = object if _IsGeneric(r) else float
    J = np.zeros((2, 6) + shape, dtype=dt)
    for k, (re, im) in enumerate(cols):
        J[0, k] = im
        J[1, k] = re
    return J


@_ObjectMath
def TipVelocityProduct(params: SpaceRobotParams, r, rdot) -> np.ndarray:
    """``d/dt(dy/dr) rdot`` so that ``ydd = (dy/dr) rdd + TipVelocityProduct``, ``(2,)`` (or
    ``(2, K)``).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r : (6,) or (6, K) array_like, or (9,) / (9, K)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] (or
        ``psi``, whose first three entries are ignored).
    rdot : array_like, the shape of ``r``
        Rates ``rdot`` [rad/s, m/s].

    Returns
    -------
    (2,) or (2, K) ndarray
        The velocity-product part of the tip acceleration [m/s^2].
    """
    data = _Data(params)
    r = _Reduced(r)
    rdot = _Reduced(rdot)
    (phi1, Y1, _), (phi2, Y2, _) = _Arm(params, r)

    def dot(vec, x):
        return vec @ x if x.ndim == 1 else np.tensordot(vec, x, 1)

    phid1 = rdot[0]
    phid2 = rdot[0] + rdot[1] + dot(data.slope[0], rdot[2:4])
    wd1 = dot(data.sig_tip[0], rdot[2:4])
    wd2 = dot(data.sig_tip[1], rdot[4:6])
    l1, l2 = data.l
    if data.exact_output:
        e1 = _Rot(phi1, 1.0, 0.0)
        e2 = _Rot(phi2, 1.0, 0.0)
        re = -(phid1**2) * Y1[0] - 2.0 * phid1 * wd1 * e1[0] - (phid2**2) * Y2[0] \
            - 2.0 * phid2 * wd2 * e2[0]
        im = -(phid1**2) * Y1[1] - 2.0 * phid1 * wd1 * e1[1] - (phid2**2) * Y2[1] \
            - 2.0 * phid2 * wd2 * e2[1]
    else:
        a1 = phid1 + wd1 / l1
        a2 = phid2 + wd2 / l2
        re = -(a1**2) * Y1[0] - (a2**2) * Y2[0]
        im = -(a1**2) * Y1[1] - (a2**2) * Y2[1]
    return np.array([im, re])


@_ObjectMath
def InverseKinematics(params: SpaceRobotParams, y, q, out_of_reach: str = "raise") -> np.ndarray:
    """Joint angles ``theta`` with ``TipPosition([theta, q]) = y`` (thesis (7.41)-(7.43)).

    The branch with the (virtual) elbow angle in ``(0, pi)`` (``theta2 > 0`` for the rigid arm),
    as (7.42).  Trailing sample axes allowed.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot; ``params.output`` selects the output that is inverted.
    y : (2,) array [m]
    q : (4,) array [m]
    out_of_reach : {"raise", "nan"}
        For float inputs out of reach: raise, or return NaN there (the dynamics of
        :class:`TipCoordinatePlant` do, so that the inversion's monitor reports it).

    Returns
    -------
    theta : (2,) array [rad]

    Raises
    ------
    ValueError
        ``y`` out of reach (float inputs, ``out_of_reach="raise"``).
    """
    data = _Data(params)
    y = np.asarray(y)
    q = np.asarray(q)

    def dot(vec, x):
        return vec @ x if x.ndim == 1 else np.tensordot(vec, x, 1)

    w1 = dot(data.sig_tip[0], q[0:2])
    w2 = dot(data.sig_tip[1], q[2:4])
    s1 = dot(data.slope[0], q[0:2])
    l1, l2 = data.l
    if data.exact_output:
        a = np.sqrt(l1 * l1 + w1 * w1)
        b = np.sqrt(l2 * l2 + w2 * w2)
        beta1 = np.arctan2(w1, l1 + 0.0 * w1)
        beta2 = np.arctan2(w2, l2 + 0.0 * w2)
    else:
        a, b = l1, l2
        beta1, beta2 = w1 / l1, w2 / l2
    rho2 = y[0] * y[0] + y[1] * y[1]
    cg = (rho2 - a * a - b * b) / (2.0 * a * b)
    if not _IsGeneric(y, q):
        bad = ~(np.abs(cg) <= 1.0)
        if np.any(bad):
            if out_of_reach == "raise":
                raise ValueError("InverseKinematics: tip position out of reach")
            cg = np.where(bad, np.nan, cg)
    gamma = np.arccos(cg)
    direction = np.arctan2(y[0], y[1])
    alpha1 = direction - np.arctan2(b * np.sin(gamma), a + b * np.cos(gamma))
    theta1 = alpha1 - beta1
    theta2 = alpha1 + gamma - beta2 - theta1 - s1
    return np.array([theta1, theta2])


# --------------------------------------------------------------------------------------------
# Appendix C (transcription) -- the thesis-kinematics mass matrix
# --------------------------------------------------------------------------------------------


def AppendixCMassMatrix(params: SpaceRobotParams, psi) -> np.ndarray:
    """The inertia matrix of Appendix C, ``M = U Mbar U^T`` (C.1)-(C.7), float ``(9, 9)``.

    Transcribed with the readings of DESIGN.md: ``U`` has ``B3^T`` in its (3, 2) block (the printed
    ``B3`` is transposed) and ``h`` is the hub offset along the body vertical axis (the formulas,
    not the prose).  Appendix C drops the deflection terms of the rotational Jacobians, so this is
    the model with ``kinematics="thesis"``; it equals the exact one at zero deflection.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot (``params.kinematics`` is not used: always the thesis's kinematics).
    psi : (9,) array_like of float
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m].

    Returns
    -------
    (9, 9) ndarray
        [kg, kg m, kg m^2].
    """
    data = _Data(params)
    psi = np.asarray(psi, dtype=float)
    th0, th1, th2 = psi[2], psi[3], psi[4]
    q1 = psi[5:7]
    m1, m2 = data.modes
    l1 = params.l1
    sig1 = data.sig_tip[0]
    sig2 = data.sig_tip[1]
    me1, me2 = params.m_e1, params.m_e2
    mx0, ix0 = params.m_x0, params.i_x0
    mx1 = m1.mass + me1
    mx2 = m2.mass + me2
    ix1 = m1.hub_inertia + me1 * params.l1**2
    ix2 = m2.hub_inertia + me2 * params.l2**2
    iy1 = m1.static_moment + me1 * params.l1
    iy2 = m2.static_moment + me2 * params.l2
    N1 = m1.first_moment + me1 * params.l1 * sig1
    N2 = m2.first_moment + me2 * params.l2 * sig2
    N3 = m1.mass_integral + me1 * sig1
    N4 = m2.mass_integral + me2 * sig2
    M1 = m1.mass_matrix + me1 * np.outer(sig1, sig1)
    M2 = m2.mass_matrix + me2 * np.outer(sig2, sig2)
    ib1, ib2 = params.i_b1, params.i_b2
    h, d = params.h, params.d
    tb2 = th2 + data.slope[0] @ q1

    def f1(x):
        return h * np.cos(x) - d * np.sin(x)

    def f2(x):
        return h * np.cos(x) + d * np.sin(x)

    def f3(x):
        return -h * np.sin(x) + d * np.cos(x)

    c01, s01 = np.cos(th0 + th1), np.sin(th0 + th1)
    c012, s012 = np.cos(th0 + th1 + tb2), np.sin(th0 + th1 + tb2)
    cb2 = np.cos(tb2)
    A = iy1 + mx2 * l1
    Mb = np.zeros((9, 9))
    Mb[0, 0] = Mb[1, 1] = mx0 + mx1 + mx2
    Mb[0, 2] = -(mx1 + mx2) * f2(th0) - A * c01 - iy2 * c012
    Mb[0, 3] = -A * c01 - iy2 * c012
    Mb[0, 4] = -iy2 * c012
    Mb[0, 5:7] = -(N3 + mx2 * sig1) * c01
    Mb[0, 7:9] = -N4 * c012
    Mb[1, 2] = (mx1 + mx2) * f3(th0) - A * s01 - iy2 * s012
    Mb[1, 3] = -A * s01 - iy2 * s012
    Mb[1, 4] = -iy2 * s012
    Mb[1, 5:7] = -(N3 + mx2 * sig1) * s01
    Mb[1, 7:9] = -N4 * s012
    Mb[2, 2] = (ix0 + ix1 + ix2 + ib1 + ib2 + mx1 * (h * h + d * d) + mx2 * (h * h + d * d + l1 * l1)
                + 2 * A * f1(th1) + 2 * iy2 * f1(th1 + tb2) + 2 * iy2 * l1 * cb2)
    Mb[2, 3] = (ix1 + ix2 + ib1 + ib2 + mx2 * l1 * l1 + A * f1(th1) + iy2 * f1(th1 + tb2)
                + 2 * iy2 * l1 * cb2)
    Mb[2, 4] = ix2 + ib2 + iy2 * f1(th1 + tb2) + iy2 * l1 * cb2
    Mb[2, 5:7] = N1 + mx2 * l1 * sig1 + (N3 + mx2 * sig1) * f1(th1) + iy2 * sig1 * cb2
    Mb[2, 7:9] = N2 + N4 * l1 * cb2 + N4 * f1(th1 + tb2)
    Mb[3, 3] = ix1 + ix2 + ib1 + ib2 + mx2 * l1 * l1 + 2 * iy2 * l1 * cb2
    Mb[3, 4] = ix2 + ib2 + iy2 * l1 * cb2
    Mb[3, 5:7] = N1 + mx2 * l1 * sig1 + iy2 * sig1 * cb2
    Mb[3, 7:9] = N2 + N4 * l1 * cb2
    Mb[4, 4] = ix2 + ib2
    Mb[4, 5:7] = iy2 * sig1 * cb2
    Mb[4, 7:9] = N2
    Mb[5:7, 5:7] = M1 + mx2 * np.outer(sig1, sig1)
    Mb[5:7, 7:9] = np.outer(sig1, N4) * cb2
    Mb[7:9, 7:9] = M2
    Mb = np.triu(Mb) + np.triu(Mb, 1).T
    U = np.eye(9)
    U[5:7, 4] = data.slope[0]  # B3^T in the (3, 2) block
    return U @ Mb @ U.T


# --------------------------------------------------------------------------------------------
# Zero-momentum reduction
# --------------------------------------------------------------------------------------------


def FullStateFromReduced(params: SpaceRobotParams, r, rdot, pose=(0.0, 0.0, 0.0)):
    """``(psi, psidot)`` of the full robot with the spacecraft at ``pose = (x0, y0, theta0)`` and
    zero momentum: ``vdot = R(theta0) J_v(r) rdot`` (float).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r, rdot : (6,) array_like of float
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].
    pose : (3,) array_like of float
        Spacecraft pose ``(x0, y0, theta0)`` [m, m, rad] (default the origin).

    Returns
    -------
    psi, psidot : (9,) ndarrays
        Zero linear and angular momentum (:func:`Momentum`).
    """
    r = np.asarray(r, dtype=float)
    rdot = np.asarray(rdot, dtype=float)
    psi = np.concatenate([np.asarray(pose, dtype=float), r])
    vb = SpacecraftVelocityJacobian(params, r) @ rdot
    c, s = np.cos(pose[2]), np.sin(pose[2])
    vw = np.array([c * vb[0] - s * vb[1], s * vb[0] + c * vb[1], vb[2]])
    return psi, np.concatenate([vw, rdot])


def _PsiOfR(r):
    """``psi = [0, 0, 0, r]`` (the reduced model is invariant under the spacecraft pose)."""
    if r.ndim == 1:
        z = np.zeros(3, dtype=r.dtype)
        return np.concatenate([z, r])
    return np.concatenate([np.zeros((3,) + r.shape[1:], dtype=r.dtype), r])


def _ReducedTermsGeneric(params, r, rdot):
    psi = _PsiOfR(r)
    M0 = MassMatrix(params, psi)
    Mvv, Mvr = M0[:3, :3], M0[:3, 3:]
    Jv = -_Solve(Mvv, Mvr)  # (3, 6)
    vv = Jv @ rdot
    M, H = InertialTerms(params, psi, np.concatenate([vv, rdot]))
    Mvv, Mvr, Mrr = M[:3, :3], M[:3, 3:], M[3:, 3:]
    X = _Solve(Mvv, np.column_stack([Mvr, H[:3]]))
    Mr = Mrr - Mvr.T @ X[:, :6]
    data = _Data(params)
    cr = H[3:] - Mvr.T @ X[:, 6] + data.K[3:, 3:] @ r + data.C[3:, 3:] @ rdot
    return Mr, cr, Jv


def _ReducedTermsBatch(params, r, rdot, want_bias=True):
    """Batched ``M_r (K, 6, 6)``, ``c_r (6, K)``, ``J_v (K, 3, 6)`` for float ``(6, K)``."""
    psi = _PsiOfR(r)
    M0, _ = _BatchInertial(params, psi, np.zeros_like(psi), want_bias=False)
    Mvv, Mvr = M0[:, :3, :3], M0[:, :3, 3:]
    Jv = -np.linalg.solve(Mvv, Mvr)
    Mr = M0[:, 3:, 3:] + np.einsum("Kvi,Kvj->Kij", Mvr, Jv)
    if not want_bias:
        return Mr, None, Jv
    vv = np.einsum("Kvi,iK->vK", Jv, rdot)
    _, H = _BatchInertial(params, psi, np.concatenate([vv, rdot]))
    data = _Data(params)
    # c_r = H_r - Mvr^T Mvv^-1 H_v = H_r + Jv^T H_v
    cr = H[3:] + np.einsum("Kvi,vK->iK", Jv, H[:3]) + data.K[3:, 3:] @ r + data.C[3:, 3:] @ rdot
    return Mr, cr, Jv


@_ObjectMath
def ReducedMassMatrix(params: SpaceRobotParams, r) -> np.ndarray:
    """``M_r(r) = M_rr - M_rv M_vv^-1 M_vr``, ``(6, 6)`` (zero-momentum reduction).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r : (6,) array_like (float, AutoDiffXd or Expression)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m].

    Returns
    -------
    (6, 6) ndarray
        Symmetric positive definite [kg m^2, kg m, kg]; independent of the spacecraft pose.
    """
    r = _AsVector(r, 6, "r")
    return _ReducedTermsGeneric(params, r, np.zeros(6))[0]


@_ObjectMath
def ReducedBiasTerm(params: SpaceRobotParams, r, rdot) -> np.ndarray:
    """``c_r(r, rdot)``, ``(6,)``: ``M_r rdd + c_r = B u`` on the zero-momentum manifold.

    ``c_r = H_r - M_rv M_vv^-1 H_v + K q + C qdot`` with ``H`` at ``psidot = (J_v rdot, rdot)``
    (module docstring).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r, rdot : (6,) array_like (float, AutoDiffXd or Expression)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].

    Returns
    -------
    (6,) ndarray
        [N m, N m, N, N, N, N].
    """
    r = _AsVector(r, 6, "r")
    rdot = _AsVector(rdot, 6, "rdot")
    return _ReducedTermsGeneric(params, r, rdot)[1]


def ReducedInputMatrix(params: SpaceRobotParams) -> np.ndarray:
    """``B = [I_2; 0]``, ``(6, 2)``.

    The joint-torque distribution of the zero-momentum reduction (the last six rows of ``B_u``).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.

    Returns
    -------
    (6, 2) ndarray
        Read-only.
    """
    return _Data(params).Bu[3:]


@_ObjectMath
def ReducedForwardDynamics(params: SpaceRobotParams, r, rdot, u) -> np.ndarray:
    """``rdd = M_r^-1 (B u - c_r)``, ``(6,)``.

    Exact for the free-floating robot at zero linear and angular momentum.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r, rdot : (6,) array_like (float, AutoDiffXd or Expression)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].
    u : (2,) array_like
        Joint torques [N m].

    Returns
    -------
    (6,) ndarray
        ``rdd`` [rad/s^2, m/s^2].

    Raises
    ------
    ValueError
        An argument of the wrong shape.
    """
    r = _AsVector(r, 6, "r")
    rdot = _AsVector(rdot, 6, "rdot")
    u = _AsVector(u, 2, "u")
    Mr, cr, _ = _ReducedTermsGeneric(params, r, rdot)
    return _Solve(Mr, ReducedInputMatrix(params) @ u - cr)


def _ReducedForwardBatch(params, r, rdot, u):
    Mr, cr, _ = _ReducedTermsBatch(params, r, rdot)
    rhs = (ReducedInputMatrix(params) @ u - cr).T[:, :, None]
    return np.linalg.solve(Mr, rhs)[:, :, 0].T


@_ObjectMath
def SpacecraftVelocityJacobian(params: SpaceRobotParams, r) -> np.ndarray:
    """``J_v(r)``, ``(3, 6)``: ``[xdot0, ydot0]`` in the *body* frame and ``thetadot0`` from
    ``rdot`` at zero momentum, ``J_v = -M_vv^-1 M_vr`` at ``theta0 = 0``.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r : (6,) array_like (float, AutoDiffXd or Expression)
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m].

    Returns
    -------
    (3, 6) ndarray
        [m/rad, m/m; rad/rad, rad/m]; rotate the first two rows by ``theta0`` for world-frame
        rates (:func:`SpacecraftRates`).
    """
    r = _AsVector(r, 6, "r")
    return _ReducedTermsGeneric(params, r, np.zeros(6))[2]


def DecouplingMatrix(params: SpaceRobotParams, r) -> np.ndarray:
    """``beta(r) = (dy/dr) M_r(r)^-1 B`` (2.13) of the reduced model: ``ydd = beta u + ...``;
    ``(2, 2)``, or ``(K, 2, 2)`` for ``r (6, K)`` (float).  Singular where the vector relative
    degree (2, 2) is lost.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r : (6,) or (6, K) array_like of float
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m].

    Returns
    -------
    (2, 2) or (K, 2, 2) ndarray
        ``beta`` [(m/s^2) / (N m)].
    """
    r = np.asarray(r, dtype=float)
    single = r.ndim == 1
    R = r[:, None] if single else r
    Mr, _, _ = _ReducedTermsBatch(params, R, np.zeros_like(R), want_bias=False)
    B = np.broadcast_to(ReducedInputMatrix(params), (R.shape[1], 6, 2))
    beta = np.einsum("ijK,Kjk->Kik", TipJacobian(params, R), np.linalg.solve(Mr, B))
    return beta[0] if single else beta


def SpacecraftRates(params: SpaceRobotParams, theta0, r, rdot) -> np.ndarray:
    """World-frame spacecraft rates ``[xdot0, ydot0, thetadot0]`` at zero momentum; batched:
    ``theta0 (K,)``, ``r, rdot (6, K)`` give ``(3, K)``.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    theta0 : float or (K,) array_like
        Spacecraft attitude [rad] (orients the body-frame velocity).
    r, rdot : (6,) or (6, K) array_like of float
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].

    Returns
    -------
    (3,) or (3, K) ndarray
        ``[xdot0, ydot0, thetadot0]`` [m/s, m/s, rad/s], ``R(theta0) J_v(r) rdot``.
    """
    r = np.asarray(r, dtype=float)
    rdot = np.asarray(rdot, dtype=float)
    single = r.ndim == 1
    if single:
        r, rdot, theta0 = r[:, None], rdot[:, None], np.atleast_1d(theta0)
    _, _, Jv = _ReducedTermsBatch(params, r, rdot, want_bias=False)
    vb = np.einsum("Kvi,iK->vK", Jv, rdot)
    c, s = np.cos(theta0), np.sin(theta0)
    out = np.array([c * vb[0] - s * vb[1], s * vb[0] + c * vb[1], vb[2]])
    return out[:, 0] if single else out


# --------------------------------------------------------------------------------------------
# Tip coordinates s = [y, q] (the chart of the inverse kinematics (7.41)-(7.43))
# --------------------------------------------------------------------------------------------


def ReducedFromTipCoordinates(params: SpaceRobotParams, s, sdot, out_of_reach: str = "raise"):
    """``(r, rdot)`` from ``s = [y, q]``, ``sdot`` (float, trailing sample axes allowed).

    The inverse of :func:`TipCoordinatesFromReduced`, through :func:`InverseKinematics` (elbow
    branch of (7.42)) and ``thetadot = (dy/dtheta)^-1 (ydot - (dy/dq) qdot)``.

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    s, sdot : (6,) or (6, K) array_like of float
        Tip coordinates ``[y1, y2, q11, q12, q21, q22]`` [m] and their rates [m/s].
    out_of_reach : {"raise", "nan"}
        As in :func:`InverseKinematics`: raise, or return NaN joint angles and rates where ``y``
        is out of reach.

    Returns
    -------
    r, rdot : ndarrays, the shape of ``s``
        ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and rates [rad/s, m/s].

    Raises
    ------
    ValueError
        ``y`` out of reach (``out_of_reach="raise"``).
    """
    s = np.asarray(s, dtype=float)
    sdot = np.asarray(sdot, dtype=float)
    theta = InverseKinematics(params, s[:2], s[2:], out_of_reach)
    r = np.concatenate([theta, s[2:]], axis=0)
    J = TipJacobian(params, r)
    Jt, Jq = J[:, :2], J[:, 2:]
    if r.ndim == 1:
        thd = np.linalg.solve(Jt, sdot[:2] - Jq @ sdot[2:])
    else:
        rhs = sdot[:2] - np.einsum("ijK,jK->iK", Jq, sdot[2:])
        thd = np.linalg.solve(np.moveaxis(Jt, -1, 0), rhs.T[:, :, None])[:, :, 0].T
    return r, np.concatenate([thd, sdot[2:]], axis=0)


def TipCoordinatesFromReduced(params: SpaceRobotParams, r, rdot):
    """``(s, sdot)`` from ``(r, rdot)`` (float or generic, trailing sample axes allowed).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    r, rdot : (6,) or (6, K) array_like
        Arm coordinates ``[theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m] and
        their rates [rad/s, m/s].

    Returns
    -------
    s, sdot : ndarrays, the shape of ``r``
        ``s = [y, q]`` (:func:`TipPosition`) [m] and ``sdot = [(dy/dr) rdot, qdot]`` [m/s].
    """
    r = np.asarray(r)
    rdot = np.asarray(rdot)
    y = TipPosition(params, r)
    J = TipJacobian(params, r)
    yd = J @ rdot if r.ndim == 1 else np.einsum("ijK,jK->iK", J, rdot)
    return np.concatenate([y, r[2:]], axis=0), np.concatenate([yd, rdot[2:]], axis=0)


def _TipCoordinateDerivativesBatch(params, x, u):
    """``xdot`` of the tip-coordinate plant, ``x (12, K)``, ``u (2, K)``."""
    s, sd = x[:6], x[6:]
    with np.errstate(invalid="ignore"):
        r, rd = ReducedFromTipCoordinates(params, s, sd, out_of_reach="nan")
    bad = ~np.all(np.isfinite(r), axis=0)
    if np.any(bad):  # out of reach: NaN derivatives there (keep the linear algebra finite)
        r[:, bad] = 0.0
        rd[:, bad] = 0.0
        r[1, bad] = 1.0
    rdd = _ReducedForwardBatch(params, r, rd, u)
    J = TipJacobian(params, r)
    ydd = np.einsum("ijK,jK->iK", J, rdd) + TipVelocityProduct(params, r, rd)
    out = np.concatenate([sd, ydd, rdd[2:]], axis=0)
    out[6:, bad] = np.nan
    return out


# --------------------------------------------------------------------------------------------
# Linearizations: reduced model and the thesis's construction (7.46)-(7.51)
# --------------------------------------------------------------------------------------------


def ReducedLinearization(params: SpaceRobotParams, theta):
    """``xdot = A x + B u``, ``y - y(theta) = C x`` of the reduced model at rest at
    ``r = [theta, 0]`` (``x = [r, rdot]`` minus the rest point).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    theta : (2,) array_like of float
        Joint angles of the rest point [rad] (``q = 0``).

    Returns
    -------
    A : (12, 12), B : (12, 2), C : (2, 12) ndarrays
    """
    r0 = np.concatenate([np.asarray(theta, dtype=float), np.zeros(4)])
    Mr = ReducedMassMatrix(params, r0)
    data = _Data(params)
    K, Cd = data.K[3:, 3:], data.C[3:, 3:]
    Minv = np.linalg.inv(Mr)
    A = np.block([[np.zeros((6, 6)), np.eye(6)], [-Minv @ K, -Minv @ Cd]])
    B = np.vstack([np.zeros((6, 2)), Minv @ ReducedInputMatrix(params)])
    C = np.hstack([TipJacobian(params, r0), np.zeros((2, 6))])
    return A, B, C


@dataclass(frozen=True)
class LinearZeroDynamics:
    """Linearized zero dynamics ``M1 qdd + M2 qd + M3 q + M4 ydd_d = 0`` (7.50) and the inverse
    input ``u_d = G_q qdd + G_y ydd_d`` (linearized (7.45)), at a rest configuration.

    Attributes
    ----------
    M1, M2, M3 : (4, 4) ndarrays
    M4 : (4, 2) ndarray
    A_q : (8, 8) ndarray
        ``qbar = [q, qdot]``: ``qbar_dot = A_q qbar + B_q ydd_d`` (7.51).
    B_q : (8, 2) ndarray
    G_q, G_y : ndarrays
        ``(2, 4)`` and ``(2, 2)``.
    M_theta, M_y : ndarrays
        ``(2, 4)`` and ``(2, 2)``.  Linearized inverse kinematics
        ``theta = theta_lin + M_y (y - y_lin) + M_theta q`` (7.43).
    J_v : (3, 6) ndarray
        Spacecraft rates ``vdot = J_v rdot`` at zero momentum (world frame at ``theta0_lin``).
    theta, theta0 : tuple of float
        The linearization point [rad].
    y : (2,) ndarray
        The output there [m].
    """

    M1: np.ndarray
    M2: np.ndarray
    M3: np.ndarray
    M4: np.ndarray
    A_q: np.ndarray
    B_q: np.ndarray
    G_q: np.ndarray
    G_y: np.ndarray
    M_theta: np.ndarray
    M_y: np.ndarray
    J_v: np.ndarray
    theta: tuple
    theta0: float
    y: np.ndarray


def ThesisLinearZeroDynamics(params: SpaceRobotParams, theta_lin, theta0_lin) -> LinearZeroDynamics:
    """The thesis's construction (7.46)-(7.51) at ``q = 0``, ``theta = theta_lin``, spacecraft
    attitude ``theta0_lin``: linearize the inverse dynamics (7.44)-(7.46) of the augmented system
    (``v`` as an output, ``u_bar = 0`` as a constraint) and eliminate ``vdd`` with (7.49).

    Uses the full mass matrix ``M^0`` (9 x 9) at the linearization point and the linearized
    inverse kinematics (7.43).  (Equivalent to the linearization of the zero-momentum reduction,
    as the tests verify; the result does not depend on ``theta0_lin`` except ``J_v``.)

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    theta_lin : (2,) array_like of float
        Joint angles of the linearization point [rad] (thesis: (25, 45) deg).
    theta0_lin : float
        Spacecraft attitude of the linearization point [rad] (thesis: 30 deg).

    Returns
    -------
    LinearZeroDynamics
    """
    theta_lin = np.asarray(theta_lin, dtype=float)
    psi0 = np.concatenate([[0.0, 0.0, float(theta0_lin)], theta_lin, np.zeros(4)])
    M = MassMatrix(params, psi0)
    data = _Data(params)
    r0 = psi0[3:]
    Jy = TipJacobian(params, r0)
    Jt, Jq = Jy[:, :2], Jy[:, 2:]
    M_y = np.linalg.inv(Jt)
    M_th = -M_y @ Jq
    M11, M12, M13 = M[:3, :3], M[:3, 3:5], M[:3, 5:]
    M21, M22, M23 = M[3:5, :3], M[3:5, 3:5], M[3:5, 5:]
    M31, M32, M33 = M[5:, :3], M[5:, 3:5], M[5:, 5:]
    Cq, Kq = data.C[5:, 5:], data.K[5:, 5:]
    # (7.49): vdd = -M11^-1 [(M12 M_theta + M13) qdd + M12 M_y ydd]
    Vq = -np.linalg.solve(M11, M12 @ M_th + M13)
    Vy = -np.linalg.solve(M11, M12 @ M_y)
    # (7.47) with (7.49) -> (7.50)
    M1 = M32 @ M_th + M33 + M31 @ Vq
    M4 = M32 @ M_y + M31 @ Vy
    M2, M3 = Cq.copy(), Kq.copy()
    # linearized (7.45): u = (M22 M_theta + M23) qdd + M22 M_y ydd + M21 vdd
    G_q = M22 @ M_th + M23 + M21 @ Vq
    G_y = M22 @ M_y + M21 @ Vy
    A_q = np.block([[np.zeros((4, 4)), np.eye(4)],
                    [-np.linalg.solve(M1, M3), -np.linalg.solve(M1, M2)]])
    B_q = np.vstack([np.zeros((4, 2)), -np.linalg.solve(M1, M4)])
    J_v = -np.linalg.solve(M11, M[:3, 3:])
    return LinearZeroDynamics(M1=M1, M2=M2, M3=M3, M4=M4, A_q=A_q, B_q=B_q, G_q=G_q, G_y=G_y,
                              M_theta=M_th, M_y=M_y, J_v=J_v, theta=tuple(theta_lin),
                              theta0=float(theta0_lin), y=TipPosition(params, r0))


# --------------------------------------------------------------------------------------------
# Geometry for drawing
# --------------------------------------------------------------------------------------------


def _BodyToWorld(psi, pts):
    c, s = np.cos(psi[2]), np.sin(psi[2])
    return np.column_stack([psi[0] + c * pts[:, 0] - s * pts[:, 1],
                            psi[1] + s * pts[:, 0] + c * pts[:, 1]])


def ArmPolylines(params: SpaceRobotParams, psi, num_points: int = 21) -> list[np.ndarray]:
    """World points ``(num_points, 2)`` [m] of each deformed link (6.9)-(6.10).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot.
    psi : (9,) array_like of float
        Coordinates (7.4) ``[x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
        [m, m, rad, rad, rad, m, m, m, m].
    num_points : int
        Points per link, uniform in ``z`` from hub to tip.

    Returns
    -------
    list of two (num_points, 2) ndarrays
        Links 1 and 2, world ``(x, y)`` [m] (for drawing).
    """
    data = _Data(params)
    psi = np.asarray(psi, dtype=float)
    base = np.array([[params.d, params.h]])
    hub = _BodyToWorld(psi, base)[0]
    phi = np.pi / 2 + psi[2] + psi[3]
    out = []
    for i in range(2):
        qi = psi[5 + 2 * i:7 + 2 * i]
        m = data.modes[i]
        z = np.linspace(0.0, m.l, num_points)
        w = m.phi(z).T @ qi
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-ez[1], ez[0]])
        pts = hub[None, :] + z[:, None] * ez[None, :] + w[:, None] * ew[None, :]
        out.append(pts)
        hub = pts[-1]
        phi = phi + data.slope[i] @ qi + (psi[4] if i == 0 else 0.0)
    return out


def SpacecraftOutline(params: SpaceRobotParams, psi) -> np.ndarray:
    """World corners ``(5, 2)`` [m] of a square spacecraft of side ``sqrt(6 i_x0 / m_x0)`` (closed
    polygon, for drawing).

    Parameters
    ----------
    params : SpaceRobotParams
        The robot (its ``m_x0``, ``i_x0``).
    psi : (9,) array_like of float
        Coordinates (7.4); only the pose ``(x0, y0, theta0)`` [m, m, rad] is used.

    Returns
    -------
    (5, 2) ndarray
        World ``(x, y)`` [m], the first corner repeated.
    """
    a = 0.5 * np.sqrt(6.0 * params.i_x0 / params.m_x0)
    pts = np.array([[-a, -a], [a, -a], [a, a], [-a, a], [-a, -a]])
    return _BodyToWorld(np.asarray(psi, dtype=float), pts)


# --------------------------------------------------------------------------------------------
# Drake systems
# --------------------------------------------------------------------------------------------


def _CheckParams(params):
    if not isinstance(params, SpaceRobotParams):
        raise TypeError(f"params must be SpaceRobotParams, got {type(params).__name__}")


@TemplateSystem.define("SpaceRobotPlant_")
def SpaceRobotPlant_(T):
    """Scalar-generic free-floating flexible space robot (7.9), (7.18), (7.36).

    .. pydrake_system::

        name: SpaceRobotPlant
        input_ports:
        - u
        - u_bar (optional)
        output_ports:
        - state
        - y

    Ports: ``u`` joint torques ``(2,)`` [N m]; ``u_bar`` (only with ``spacecraft_input=True``)
    body-axis forces [N] and torque [N m] on the spacecraft (7.36), (7.40); ``state``
    ``x = [psi, psidot]`` ``(18,)``; ``y`` the tip relative to the hub of link 1 in the body frame
    ``(2,)`` [m] (7.16)-(7.17).

    The output is not linear in ``psi``, so the plant offers ``num_positions``, ``MassMatrix``,
    ``BiasTerm`` and ``InputMatrix`` but not ``OutputMatrix`` of the mechanical protocol.
    """

    class Impl(LeafSystem_[T]):
        """Free-floating flexible space robot ``M psidd + H + C psidot + K psi = B_u u (+ B_1 u_bar)``
        (7.9), (7.36), output (7.16)-(7.17).

        Ports: input ``u``, joint torques ``(2,)`` [N m]; optional input ``u_bar``
        (``spacecraft_input=True``), body-axis forces [N] and torque [N m] on the spacecraft
        ``(3,)``; outputs ``state``, ``x = [psi, psidot]`` ``(18,)``, and ``y``, the tip relative
        to the hub of link 1 in the body frame ``(2,)`` [m].  Implements ``num_positions``,
        ``MassMatrix``, ``BiasTerm`` and ``InputMatrix`` of the mechanical protocol (the output is
        not linear, so no ``OutputMatrix``).

        Parameters
        ----------
        params : SpaceRobotParams
            The robot (default: Sec. 7.5.1); kept by scalar conversion.
        spacecraft_input : bool
            Declare the ``u_bar`` input port of the augmented dynamics (7.36) (default False:
            no external forces).

        Raises
        ------
        TypeError
            ``params`` is not a :class:`SpaceRobotParams`.
        """

        def _construct(self, params: SpaceRobotParams = SpaceRobotParams(),
                       spacecraft_input: bool = False, converter=None):
            LeafSystem_[T].__init__(self, converter)
            _CheckParams(params)
            self._params = params
            self._spacecraft_input = bool(spacecraft_input)
            self.DeclareContinuousState(9, 9, 0)
            self._u_port = self.DeclareVectorInputPort("u", 2)
            self._ubar_port = (self.DeclareVectorInputPort("u_bar", 3)
                               if self._spacecraft_input else None)
            state_only = {self.all_state_ticket()}
            self._state_port = self.DeclareVectorOutputPort(
                "state", 18, self._CalcState, prerequisites_of_calc=state_only)
            self._y_port = self.DeclareVectorOutputPort(
                "y", 2, self._CalcY, prerequisites_of_calc=state_only)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, other._spacecraft_input, converter=converter)

        def get_u_input_port(self):
            """The input port ``u``, joint torques ``(2,)`` [N m]."""
            return self._u_port

        def get_u_bar_input_port(self):
            """The input port ``u_bar`` ``(3,)`` [N, N, N m] (7.36), or None without
            ``spacecraft_input``."""
            return self._ubar_port

        def get_state_output_port(self):
            """The output port ``state``, ``x = [psi, psidot]`` ``(18,)``."""
            return self._state_port

        def get_y_output_port(self):
            """The output port ``y``, the tip in the body frame ``(2,)`` [m] (7.16)-(7.17)."""
            return self._y_port

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self._u_port.Eval(context)
            u_bar = self._ubar_port.Eval(context) if self._ubar_port is not None else None
            vdot = ForwardDynamics(self._params, x[:9], x[9:], u, u_bar)
            derivatives.get_mutable_vector().SetFromVector(np.concatenate([x[9:], vdot]))

        def _CalcState(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetFromVector(TipPosition(self._params, x[3:9]))

        def params(self) -> SpaceRobotParams:
            """The parameters (kept by scalar conversion)."""
            return self._params

        def num_positions(self) -> int:
            """The number of generalized coordinates, 9 (``psi``)."""
            return 9

        def MassMatrix(self, q):
            """:func:`MassMatrix` of this robot.

            Parameters
            ----------
            q : (9,) array_like
                ``psi = [x0, y0, theta0, theta1, theta2, q11, q12, q21, q22]``
                [m, m, rad, rad, rad, m, m, m, m].

            Returns
            -------
            (9, 9) ndarray
            """
            return MassMatrix(self._params, q)

        def BiasTerm(self, q, v):
            """:func:`BiasTerm` of this robot, ``c = H + C psidot + K psi``.

            Parameters
            ----------
            q, v : (9,) array_like
                ``psi`` [m, rad] and ``psidot`` [m/s, rad/s].

            Returns
            -------
            (9,) ndarray
            """
            return BiasTerm(self._params, q, v)

        def InputMatrix(self):
            """:func:`InputMatrix` ``B_u`` ``(9, 2)`` of this robot."""
            return InputMatrix(self._params)

    return Impl


SpaceRobotPlant = SpaceRobotPlant_[None]


@TemplateSystem.define("ZeroMomentumPlant_")
def ZeroMomentumPlant_(T):
    """Scalar-generic zero-momentum reduction of the space robot: ``M_r(r) rdd + c_r = B u``.

    .. pydrake_system::

        name: ZeroMomentumPlant
        input_ports:
        - u
        output_ports:
        - state
        - y

    State ``x = [r, rdot]`` ``(12,)`` with ``r = [theta1, theta2, q11, q12, q21, q22]``; ``y`` as
    :class:`SpaceRobotPlant`.  Exact for the full robot at zero linear and angular momentum.
    """

    class Impl(LeafSystem_[T]):
        """Zero-momentum reduction of the space robot, ``M_r(r) rdd + c_r(r, rdot) = B u``.

        Ports: input ``u``, joint torques ``(2,)`` [N m]; outputs ``state``, ``x = [r, rdot]``
        ``(12,)`` with ``r = [theta1, theta2, q11, q12, q21, q22]``, and ``y``, the tip in the
        body frame ``(2,)`` [m] (7.16)-(7.17).  Implements the mechanical protocol's
        ``num_positions``, ``MassMatrix``, ``BiasTerm`` and ``InputMatrix``.

        Parameters
        ----------
        params : SpaceRobotParams
            The robot (default: Sec. 7.5.1); kept by scalar conversion.

        Raises
        ------
        TypeError
            ``params`` is not a :class:`SpaceRobotParams`.
        """

        def _construct(self, params: SpaceRobotParams = SpaceRobotParams(), converter=None):
            LeafSystem_[T].__init__(self, converter)
            _CheckParams(params)
            self._params = params
            self.DeclareContinuousState(6, 6, 0)
            self._u_port = self.DeclareVectorInputPort("u", 2)
            state_only = {self.all_state_ticket()}
            self._state_port = self.DeclareVectorOutputPort(
                "state", 12, self._CalcState, prerequisites_of_calc=state_only)
            self._y_port = self.DeclareVectorOutputPort(
                "y", 2, self._CalcY, prerequisites_of_calc=state_only)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, converter=converter)

        def get_u_input_port(self):
            """The input port ``u``, joint torques ``(2,)`` [N m]."""
            return self._u_port

        def get_state_output_port(self):
            """The output port ``state``, ``x = [r, rdot]`` ``(12,)``."""
            return self._state_port

        def get_y_output_port(self):
            """The output port ``y``, the tip in the body frame ``(2,)`` [m] (7.16)-(7.17)."""
            return self._y_port

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self._u_port.Eval(context)
            rdd = ReducedForwardDynamics(self._params, x[:6], x[6:], u)
            derivatives.get_mutable_vector().SetFromVector(np.concatenate([x[6:], rdd]))

        def _CalcState(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetFromVector(TipPosition(self._params, x[:6]))

        def params(self) -> SpaceRobotParams:
            """The parameters (kept by scalar conversion)."""
            return self._params

        def num_positions(self) -> int:
            """The number of generalized coordinates, 6 (``r``)."""
            return 6

        def MassMatrix(self, q):
            """:func:`ReducedMassMatrix` ``M_r`` of this robot.

            Parameters
            ----------
            q : (6,) array_like
                ``r = [theta1, theta2, q11, q12, q21, q22]`` [rad, rad, m, m, m, m].

            Returns
            -------
            (6, 6) ndarray
            """
            return ReducedMassMatrix(self._params, q)

        def BiasTerm(self, q, v):
            """:func:`ReducedBiasTerm` ``c_r`` of this robot.

            Parameters
            ----------
            q, v : (6,) array_like
                ``r`` [rad, m] and ``rdot`` [rad/s, m/s].

            Returns
            -------
            (6,) ndarray
            """
            return ReducedBiasTerm(self._params, q, v)

        def InputMatrix(self):
            """:func:`ReducedInputMatrix` ``B = [I_2; 0]`` ``(6, 2)``."""
            return ReducedInputMatrix(self._params)

    return Impl


ZeroMomentumPlant = ZeroMomentumPlant_[None]


@TemplateSystem.define("TipCoordinatePlant_")
def TipCoordinatePlant_(T):
    """The zero-momentum reduction in the coordinates ``s = [y, q]`` (7.41)-(7.43).

    .. pydrake_system::

        name: TipCoordinatePlant
        input_ports:
        - u
        output_ports:
        - state
        - y

    State ``x = [y, q, ydot, qdot]`` ``(12,)``; output ``y = x[:2]`` (linear in the state, so that
    the generic reference dynamics of the nonlinear inverse applies).  The chart is the
    inverse-kinematics branch with the virtual elbow angle in ``(0, pi)``.  Float evaluation
    only (the inverse kinematics uses ``arccos``), with the vectorized hook
    ``CalcTimeDerivativesBatch(x, u)`` used by the nonlinear inverse.
    """

    class Impl(LeafSystem_[T]):
        """The zero-momentum reduction in the tip coordinates ``s = [y, q]`` (7.41)-(7.43).

        Ports: input ``u``, joint torques ``(2,)`` [N m]; outputs ``state``,
        ``x = [y, q, ydot, qdot]`` ``(12,)``, and ``y = x[:2]`` ``(2,)`` [m].  Where ``y`` is out
        of reach (float evaluation) the time derivatives of the rates are NaN.

        Parameters
        ----------
        params : SpaceRobotParams
            The robot (default: Sec. 7.5.1); kept by scalar conversion.

        Raises
        ------
        TypeError
            ``params`` is not a :class:`SpaceRobotParams`.
        """

        def _construct(self, params: SpaceRobotParams = SpaceRobotParams(), converter=None):
            LeafSystem_[T].__init__(self, converter)
            _CheckParams(params)
            self._params = params
            self.DeclareContinuousState(6, 6, 0)
            self._u_port = self.DeclareVectorInputPort("u", 2)
            state_only = {self.all_state_ticket()}
            self._state_port = self.DeclareVectorOutputPort(
                "state", 12, self._CalcState, prerequisites_of_calc=state_only)
            self._y_port = self.DeclareVectorOutputPort(
                "y", 2, self._CalcY, prerequisites_of_calc=state_only)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, converter=converter)

        def get_u_input_port(self):
            """The input port ``u``, joint torques ``(2,)`` [N m]."""
            return self._u_port

        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self._u_port.Eval(context)
            if x.dtype == object or np.asarray(u).dtype == object:
                xdot = _TipCoordinateDerivativesGeneric(self._params, x, u)
            else:
                xdot = _TipCoordinateDerivativesBatch(self._params, x[:, None], u[:, None])[:, 0]
            derivatives.get_mutable_vector().SetFromVector(xdot)

        def _CalcState(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetFromVector(x[:2])

        def CalcTimeDerivativesBatch(self, x, u):
            """Vectorized ``xdot (12, K)`` of float ``x (12, K)``, ``u (2, K)``.

            Parameters
            ----------
            x : (12, K) array_like of float
                States ``[y, q, ydot, qdot]`` [m, m/s], one column per sample.
            u : (2, K) array_like of float
                Joint torques [N m].

            Returns
            -------
            (12, K) ndarray
                ``xdot``; the last six rows are NaN in the columns where ``y`` is out of reach.
            """
            return _TipCoordinateDerivativesBatch(self._params, np.asarray(x, dtype=float),
                                                  np.asarray(u, dtype=float))

        def CalcOutputBatch(self, x):
            """Vectorized ``y (2, K)``.

            Parameters
            ----------
            x : (12, K) array_like
                States ``[y, q, ydot, qdot]``, one column per sample.

            Returns
            -------
            (2, K) ndarray
                ``y = x[:2]`` [m] (a copy).
            """
            return np.asarray(x, dtype=float)[:2].copy()

        def params(self) -> SpaceRobotParams:
            """The parameters (kept by scalar conversion)."""
            return self._params

    return Impl


@_ObjectMath
def _TipCoordinateDerivativesGeneric(params, x, u):
    s, sd = x[:6], x[6:]
    theta = InverseKinematics(params, s[:2], s[2:])
    r = np.concatenate([theta, s[2:]])
    J = TipJacobian(params, r)
    Jt, Jq = J[:, :2], J[:, 2:]
    thd = _Solve2(Jt, sd[:2] - Jq @ sd[2:])
    rd = np.concatenate([thd, sd[2:]])
    rdd = ReducedForwardDynamics(params, r, rd, u)
    ydd = J @ rdd + TipVelocityProduct(params, r, rd)
    return np.concatenate([sd, ydd, rdd[2:]])


def _Solve2(A, b):
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    return np.array([(A[1, 1] * b[0] - A[0, 1] * b[1]) / det,
                     (A[0, 0] * b[1] - A[1, 0] * b[0]) / det])


TipCoordinatePlant = TipCoordinatePlant_[None]
