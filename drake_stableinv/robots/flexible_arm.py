"""Planar N-link flexible manipulator by the assumed-modes method (thesis Chapter 6).

Model (thesis Sec. 6.2, (6.1)-(6.33)), generalized from two links to ``N`` links with ``M_i``
modes each:

- link ``i`` is an Euler-Bernoulli beam of length ``l_i``, mass per length ``rho_i``, stiffness
  ``EI_i``, with a rigid hub of inertia ``i_b_i`` at its base and a point mass ``m_e_i`` (no rotary
  inertia) at its tip, moving in a horizontal plane (no gravity);
- its deflection is ``w_i(z, t) = sum_j phi_ij(z) q_ij(t)`` (6.7) with the admissible functions of
  :mod:`drake_stableinv.robots.assumed_modes` (default: the polynomials (6.8));
- ``theta_1`` is the angle of link 1's hub tangent from the world x axis; ``theta_i``
  (``i >= 2``) is the joint rotation measured from the tangent at the tip of link ``i - 1``, so
  the hub tangent of link ``i`` has the absolute angle
  ``phi_i = phi_{i-1} + w_{i-1}'(l_{i-1}) + theta_i``;
- a point of link ``i`` is at ``r_i(z) = r_b_i + z e_z_i + w_i(z) e_w_i`` (6.9)-(6.10) with
  ``e_z_i = (cos phi_i, sin phi_i)``, ``e_w_i = (-sin phi_i, cos phi_i)``, ``r_b_{i+1} = r_i(l_i)``;
- kinetic energy (6.3), (6.17)-(6.18): ``KE = sum_i 1/2 i_b_i phidot_i^2
  + 1/2 int rho*_i |v_i(z)|^2 dz`` with ``rho*_i = rho_i + m_e_i delta(z - l_i)``; elastic energy
  (6.4), (6.15)-(6.16): ``PE = 1/2 q^T K q``;
- equations of motion (6.24)-(6.29) in the form ``M(q) vdot + c(q, v) = B u`` with
  ``c = H(q, v) + K q + C v`` (Coriolis/centrifugal ``H``, stiffness, Rayleigh damping
  ``C = alpha_d K`` (6.25)-(6.27)); ``B = [I_N; 0]`` (joint torques);
- output (6.30) ``y_i = theta_i + arctan(w_i(l_i) / l_i)``, by default its small-deflection form
  (6.31)-(6.33) ``y = C q = theta + D_2 q``.

Kinematics.  ``kinematics="thesis"`` (default) uses the velocities (6.11)-(6.14), which drop the
``-w phidot e_z`` terms of the exact derivative of (6.9)-(6.10) (second order in the deflection);
``kinematics="exact"`` keeps them.  Both define a kinetic energy ``1/2 v^T M(q) v`` and the
Lagrange equations of either conserve ``KE + PE`` when undamped; they agree at ``q_flex = 0``.
(With the thesis kinematics ``M`` depends on ``q`` only through the relative link angles.)

Implementation.  The velocity of a point of link ``i`` is written in the basis
``b(z) = [1, z, phi_i1(z), ..., phi_iM(z)]``: ``v_i(z) = sum_k b_k(z) J_ik v``.  Then
``M = sum_i (i_b_i a_i a_i^T + sum_kl Q_i,kl J_ik^T J_il)`` with the exact modal Gram matrix
``Q_i = int rho*_i b b^T dz`` (the integrals (C.1)-(C.3) of Appendix C) and ``a_i`` the constant
Jacobian of ``phi_i``; the velocity-product terms follow from the same basis coefficients
(``sum Q J^T Jdot v`` plus, for the thesis's non-exact velocities, ``sum Q (Jdot - dV/dq)^T V``).
The same code serves an arm on a moving planar base (the Chapter 7 space robot,
:class:`FloatingBase`, :func:`ArmInertialTerms`).

Coordinates: ``q = [theta_1, ..., theta_N, q_11, ..., q_1M_1, q_21, ..., q_NM_N]`` (thesis (6.19)),
state ``x = [q, v]`` with ``v = qdot``; units rad and m (modal coordinates are tip-deflection-like
lengths when the modes are dimensionless).

Also: the linearized zero-dynamics matrices ``A1 = M_22 - M_21 D_2``, ``A2 = M_2 = C_q``,
``A3 = M_3 = K_q`` of (6.54)-(6.56) at a configuration, from (6.38)-(6.40).
"""

import functools
from dataclasses import dataclass, fields

import numpy as np
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from drake_stableinv.robots.assumed_modes import MODE_KINDS, LinkModes

__all__ = [
    "FlexibleArmParams",
    "TwoLinkParams",
    "FloatingBase",
    "FlexibleArm_",
    "FlexibleArm",
    "LinkModesOf",
    "MassMatrix",
    "BiasTerm",
    "ArmInertialTerms",
    "InputMatrix",
    "OutputMatrix",
    "StiffnessMatrix",
    "DampingMatrix",
    "ForwardDynamics",
    "TipAngles",
    "KineticEnergy",
    "PotentialEnergy",
    "TipPositions",
    "LinkPolylines",
    "LinearizeAtRest",
    "LinearizedZeroDynamicsMatrices",
]

KINEMATICS = ("thesis", "exact")
OUTPUTS = ("linear", "arctan")


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------


def _FloatTuple(name, value):
    try:
        out = tuple(float(x) for x in np.atleast_1d(np.asarray(value, dtype=float)))
    except (TypeError, ValueError) as err:
        raise ValueError(f"FlexibleArmParams: {name} must be a sequence of numbers") from err
    return out


@dataclass(frozen=True)
class FlexibleArmParams:
    """Parameters of the planar N-link flexible arm (defaults: thesis Table 6.1, two links).

    Per-link fields are tuples of length ``N`` (link 1 first).  ``alpha_d`` and ``num_modes``
    accept a single value for all links and are stored as per-link tuples.

    Attributes
    ----------
    l : tuple of float
        Link lengths ``l_i`` [m].  Table 6.1: (1.0, 1.0).
    rho : tuple of float
        Mass per unit length ``rho_i`` [kg/m] (Table 6.1 prints kg/m^2).  (0.3, 0.1).
    EI : tuple of float
        Bending stiffness ``e_i`` [N m^2] (Table 6.1 prints N/m^2).  (3.9375, 0.4375).
    m_e : tuple of float
        Tip (end) point masses ``m_e_i`` [kg].  (0.15, 0.10).
    i_b : tuple of float
        Hub inertias ``i_b_i`` [kg m^2] (Table 6.1 prints kg m).  (0.200, 0.067).
    alpha_d : float or tuple of float
        Structural damping ratio, ``C_i = alpha_d_i K_i`` [s] (6.26)-(6.27).  0.01 (Sec. 6.4.1).
    num_modes : int or tuple of int
        Assumed modes per link ``M_i >= 0`` (0 gives a rigid link).  2 (Sec. 6.2.1).
    mode_kind : {"polynomial", "clamped_free"}
        Admissible functions: (6.8) or (7.2)-(7.3).
    mode_scale : float or {"tip", "mean_square"}
        Scale of the admissible functions, see
        :class:`~drake_stableinv.robots.assumed_modes.LinkModes` (1.0: ``(z/l)^(j+1)`` exactly
        as (6.8)).
    kinematics : {"thesis", "exact"}
        Velocities (6.11)-(6.14) (default) or the exact derivative of (6.9)-(6.10).
    output : {"linear", "arctan"}
        ``y = theta + D_2 q`` (6.32) (default) or ``y_i = theta_i + arctan(w_i(l_i)/l_i)`` (6.30).
    """

    l: tuple[float, ...] = (1.0, 1.0)
    rho: tuple[float, ...] = (0.3, 0.1)
    EI: tuple[float, ...] = (3.9375, 0.4375)
    m_e: tuple[float, ...] = (0.15, 0.10)
    i_b: tuple[float, ...] = (0.200, 0.067)
    alpha_d: float | tuple[float, ...] = 0.01
    num_modes: int | tuple[int, ...] = 2
    mode_kind: str = "polynomial"
    mode_scale: float | str = 1.0
    kinematics: str = "thesis"
    output: str = "linear"

    def __post_init__(self):
        per_link = ("l", "rho", "EI", "m_e", "i_b")
        for name in per_link:
            object.__setattr__(self, name, _FloatTuple(name, getattr(self, name)))
        N = len(self.l)
        if N < 1:
            raise ValueError("FlexibleArmParams: at least one link is needed")
        for name in per_link:
            if len(getattr(self, name)) != N:
                raise ValueError(
                    f"FlexibleArmParams: {name} has {len(getattr(self, name))} entries, l has {N}")
        for name in ("alpha_d", "num_modes"):
            value = getattr(self, name)
            if np.ndim(value) == 0:
                value = (value,) * N
            value = tuple(value)
            if len(value) != N:
                raise ValueError(f"FlexibleArmParams: {name} has {len(value)} entries, l has {N}")
            object.__setattr__(self, name, value)
        object.__setattr__(self, "alpha_d", tuple(float(a) for a in self.alpha_d))
        if any(int(m) != m or m < 0 for m in self.num_modes):
            raise ValueError(
                f"FlexibleArmParams: num_modes must be integers >= 0: {self.num_modes}")
        object.__setattr__(self, "num_modes", tuple(int(m) for m in self.num_modes))
        if any(x <= 0 for x in self.l):
            raise ValueError(f"FlexibleArmParams: l must be > 0: {self.l}")
        for name in ("rho", "EI", "m_e", "i_b", "alpha_d"):
            if any(x < 0 for x in getattr(self, name)):
                raise ValueError(f"FlexibleArmParams: {name} must be >= 0: {getattr(self, name)}")
        if self.mode_kind not in MODE_KINDS:
            raise ValueError(f"FlexibleArmParams: mode_kind must be one of {MODE_KINDS}")
        if self.kinematics not in KINEMATICS:
            raise ValueError(f"FlexibleArmParams: kinematics must be one of {KINEMATICS}")
        if self.output not in OUTPUTS:
            raise ValueError(f"FlexibleArmParams: output must be one of {OUTPUTS}")
        if not isinstance(self.mode_scale, str):
            try:
                object.__setattr__(self, "mode_scale", float(self.mode_scale))
            except TypeError as err:
                raise ValueError("FlexibleArmParams: mode_scale must be a number or a name of "
                                 "LinkModes' scales") from err
        # Build the modes once (validates mode_scale); the result is cached.
        _Chain(self, False)

    @property
    def num_links(self) -> int:
        """Number of links ``N``."""
        return len(self.l)

    @property
    def num_positions(self) -> int:
        """Number of generalized coordinates ``n = N + sum_i M_i``."""
        return len(self.l) + sum(self.num_modes)


@dataclass(frozen=True)
class TwoLinkParams:
    """The two-link arm of thesis Table 6.1 with flat, CLI-facing field names.

    The fields are the thesis's symbols (``--set NAME=VALUE`` of the command line); the model
    options (number and kind of modes, kinematics, output) are arguments of
    :meth:`ToArmParams`.  Units as in :class:`FlexibleArmParams`: ``l`` [m], ``rho`` [kg/m],
    ``EI`` [N m^2], ``m_e`` [kg], ``i_b`` [kg m^2], ``alpha_d`` [s].

    Attributes
    ----------
    l1, l2 : float
        Link lengths [m].  Table 6.1: 1.0, 1.0.
    rho1, rho2 : float
        Mass per unit length [kg/m].  0.3, 0.1.
    EI1, EI2 : float
        Bending stiffness [N m^2].  3.9375, 0.4375.
    m_e1, m_e2 : float
        Tip point masses [kg].  0.15, 0.10.
    i_b1, i_b2 : float
        Hub inertias [kg m^2].  0.200, 0.067.
    alpha_d : float
        Structural damping ratio of both links, ``C = alpha_d K`` [s].  0.01.
    """

    l1: float = 1.0
    l2: float = 1.0
    rho1: float = 0.3
    rho2: float = 0.1
    EI1: float = 3.9375
    EI2: float = 0.4375
    m_e1: float = 0.15
    m_e2: float = 0.10
    i_b1: float = 0.200
    i_b2: float = 0.067
    alpha_d: float = 0.01

    @classmethod
    def names(cls) -> tuple[str, ...]:
        """The field names, in order: ``l1 l2 rho1 rho2 EI1 EI2 m_e1 m_e2 i_b1 i_b2 alpha_d``."""
        return tuple(f.name for f in fields(cls))

    def ToArmParams(self, *, num_modes: int | tuple[int, int] = 2,
                    mode_kind: str = "polynomial", mode_scale: float | str = 1.0,
                    kinematics: str = "thesis", output: str = "linear") -> FlexibleArmParams:
        """The general :class:`FlexibleArmParams` of this two-link arm.

        Parameters
        ----------
        num_modes : int or (int, int)
            Assumed modes per link (2: the thesis's).
        mode_kind : {"polynomial", "clamped_free"}
            Admissible functions (6.8) or (7.2)-(7.3).
        mode_scale : float or {"tip", "mean_square"}
            Scale of the admissible functions (:class:`FlexibleArmParams`).
        kinematics : {"thesis", "exact"}
            Velocities (6.11)-(6.14) or the exact ones.
        output : {"linear", "arctan"}
            Output (6.32) or (6.30).

        Returns
        -------
        FlexibleArmParams
        """
        return FlexibleArmParams(
            l=(self.l1, self.l2), rho=(self.rho1, self.rho2), EI=(self.EI1, self.EI2),
            m_e=(self.m_e1, self.m_e2), i_b=(self.i_b1, self.i_b2), alpha_d=self.alpha_d,
            num_modes=num_modes, mode_kind=mode_kind, mode_scale=mode_scale,
            kinematics=kinematics, output=output)

    @classmethod
    def FromArmParams(cls, params: FlexibleArmParams) -> "TwoLinkParams":
        """The flat parameters of a two-link :class:`FlexibleArmParams` (one ``alpha_d``).

        Parameters
        ----------
        params : FlexibleArmParams
            Two links with a common ``alpha_d`` (the model options are dropped).

        Returns
        -------
        TwoLinkParams

        Raises
        ------
        ValueError
            Not two links, or different ``alpha_d`` per link.
        """
        if params.num_links != 2 or params.alpha_d[0] != params.alpha_d[1]:
            raise ValueError("TwoLinkParams: needs two links with a common alpha_d")
        return cls(l1=params.l[0], l2=params.l[1], rho1=params.rho[0], rho2=params.rho[1],
                   EI1=params.EI[0], EI2=params.EI[1], m_e1=params.m_e[0], m_e2=params.m_e[1],
                   i_b1=params.i_b[0], i_b2=params.i_b[1], alpha_d=params.alpha_d[0])


@dataclass(frozen=True)
class FloatingBase:
    """A planar rigid base carrying the arm (for the Chapter 7 space robot).

    The base has its own coordinates ``(x0, y0, theta0)`` [m, m, rad] placed *before* the arm's,
    ``q = [x0, y0, theta0, theta_1, ..., q_NM]``.  The hub of link 1 is at
    ``(x0, y0) + R(theta0) offset`` and link 1's hub tangent has the absolute angle
    ``theta0 + angle + theta_1``.  The base body's own mass and inertia are *not* included by
    :func:`ArmInertialTerms` (add ``diag(m0, m0, I0)`` for a base whose reference point is its mass
    centre).

    Attributes
    ----------
    offset : tuple of float
        Hub of link 1 in the base frame [m] (Appendix C's ``(h, d)``).
    angle : float
        Angle of the ``theta_1 = 0`` direction in the base frame [rad] (``pi/2`` for Fig. 7.1's
        "from the vertical axis of the body frame").
    """

    offset: tuple[float, float] = (0.0, 0.0)
    angle: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "offset", tuple(float(x) for x in self.offset))
        object.__setattr__(self, "angle", float(self.angle))
        if len(self.offset) != 2:
            raise ValueError("FloatingBase: offset must have two entries")


# --------------------------------------------------------------------------------------------
# Precomputed model data
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _LinkData:
    modes: LinkModes
    theta: int          # index of theta_i in q
    q0: int             # index of q_i1 in q
    M: int              # number of modes
    Q: np.ndarray       # (M+2, M+2) Gram matrix int rho* b b^T
    b_tip: np.ndarray   # (M+2,) basis at z = l
    slope: np.ndarray   # (M,) phi'(l)
    i_b: float
    alpha_d: float
    rows: np.ndarray    # (M,) basis rows 2..M+1 of the modes
    cols: np.ndarray    # (M,) their columns in q


@dataclass(frozen=True, eq=False)
class _ChainData:
    links: tuple
    n: int
    nb: int             # number of base coordinates (0 or 3)
    N: int
    exact: bool


def LinkModesOf(params: FlexibleArmParams) -> tuple[LinkModes, ...]:
    """The :class:`~drake_stableinv.robots.assumed_modes.LinkModes` of each link (cached).

    Parameters
    ----------
    params : FlexibleArmParams

    Returns
    -------
    tuple of LinkModes
        Link 1 first; ``LinkModes(mode_kind, num_modes[i], l[i], rho[i], EI[i], mode_scale)``.
    """
    return tuple(link.modes for link in _Chain(params, False).links)


@functools.lru_cache(maxsize=256)
def _Chain(params: FlexibleArmParams, floating: bool) -> _ChainData:
    N = len(params.l)
    nb = 3 if floating else 0
    links = []
    q0 = nb + N
    for i in range(N):
        Mi = params.num_modes[i]
        modes = LinkModes(kind=params.mode_kind, num_modes=Mi, l=params.l[i], rho=params.rho[i],
                          EI=params.EI[i], scale=params.mode_scale)
        l, me = params.l[i], params.m_e[i]
        Q = np.zeros((Mi + 2, Mi + 2))
        Q[0, 0] = modes.mass
        Q[0, 1] = Q[1, 0] = modes.static_moment
        Q[1, 1] = modes.hub_inertia
        Q[0, 2:] = Q[2:, 0] = modes.mass_integral
        Q[1, 2:] = Q[2:, 1] = modes.first_moment
        Q[2:, 2:] = modes.mass_matrix
        b_tip = np.concatenate([[1.0, l], modes.tip_value])
        Q = Q + me * np.outer(b_tip, b_tip)
        for arr in (Q, b_tip):
            arr.setflags(write=False)
        slope = modes.tip_slope.copy()
        slope.setflags(write=False)
        links.append(_LinkData(modes=modes, theta=nb + i, q0=q0, M=Mi, Q=Q, b_tip=b_tip,
                               slope=slope, i_b=params.i_b[i], alpha_d=params.alpha_d[i],
                               rows=np.arange(2, Mi + 2), cols=np.arange(q0, q0 + Mi)))
        q0 += Mi
    return _ChainData(links=tuple(links), n=q0, nb=nb, N=N, exact=params.kinematics == "exact")


def _IsGeneric(*arrays) -> bool:
    return any(np.asarray(a).dtype == object for a in arrays)


def _ObjectMath(fn):
    """Run ``fn`` under ``np.errstate(all="ignore")`` when an argument is an object array.

    numpy reports the floating-point status after object-dtype loops; pydrake's symbolic
    arithmetic can leave the IEEE "invalid" flag set (observed under pytest), which numpy turns
    into a spurious RuntimeWarning.  Object arithmetic does no IEEE math of numpy's own, so the
    check is meaningless there; the float path is unaffected.
    """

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


# --------------------------------------------------------------------------------------------
# Inertial terms (the core shared by the fixed-base arm and an arm on a moving base)
# --------------------------------------------------------------------------------------------


def _Inertial(chain: _ChainData, q, v, base: FloatingBase | None, want_bias: bool):
    """Mass matrix and velocity-product terms ``H(q, v)`` of the arm (base body excluded)."""
    n = chain.n
    dt = object if _IsGeneric(q, v) else float
    M = np.zeros((n, n), dtype=dt)
    h = np.zeros(n, dtype=dt)
    a = np.zeros(n)  # Jacobian of the current hub angle (constant)
    J_b = np.zeros((2, n), dtype=dt)  # velocity Jacobian of the current hub point
    A_b = np.zeros(2, dtype=dt)       # its velocity-product acceleration Jdot v
    D_b = np.zeros((2, n), dtype=dt)  # Jdot - dV/dq (nonzero only for the thesis kinematics)
    phi0 = 0.0
    if base is not None:
        a[2] = 1.0
        phi0 = base.angle
        c0, s0 = np.cos(q[2]), np.sin(q[2])
        ox, oy = base.offset
        p = np.array([c0 * ox - s0 * oy, s0 * ox + c0 * oy])
        J_b[0, 0] = 1.0
        J_b[1, 1] = 1.0
        J_b[0, 2] = -p[1]
        J_b[1, 2] = p[0]
        A_b = -(v[2] * v[2]) * p
    exact = chain.exact
    for link in chain.links:
        a[link.theta] += 1.0
        Mi, q0, K = link.M, link.q0, link.M + 2
        sl = slice(q0, q0 + Mi)
        rows, cols = link.rows, link.cols
        phi = phi0 + a @ q
        phid = a @ v
        c, s = np.cos(phi), np.sin(phi)
        ez = np.array([c, s])
        ew = np.array([-s, c])
        qi, vi = q[sl], v[sl]
        # Basis coefficients of the point velocity Jacobian, J(z) = sum_k b_k(z) Jc[k].
        Jc = np.zeros((K, 2, n), dtype=dt)
        Jc[0] = J_b
        Jc[1] = ew[:, None] * a[None, :]
        Jc[rows, 0, cols] = ew[0]
        Jc[rows, 1, cols] = ew[1]
        ez_a = ez[:, None] * a[None, :]
        if exact and Mi:
            Jc[2:] -= qi[:, None, None] * ez_a[None]
        Jf = Jc.reshape(K, 2 * n)
        QJ = (link.Q @ Jf).reshape(2 * K, n)
        M += Jc.reshape(2 * K, n).T @ QJ
        if link.i_b:
            M += link.i_b * (a[:, None] * a[None, :])
        if want_bias:
            # Velocity-product accelerations Jdot v, in the same basis.
            Ac = np.zeros((K, 2), dtype=dt)
            Ac[0] = A_b
            Ac[1] = -(phid * phid) * ez
            if Mi:
                if exact:
                    Ac[2:] = (-(phid * phid) * qi[:, None] * ew[None, :]
                              - (2.0 * phid) * vi[:, None] * ez[None, :])
                else:
                    Ac[2:] = -phid * vi[:, None] * ez[None, :]
            h += QJ.T @ Ac.reshape(2 * K)
            if not exact:
                # Thesis velocities are not exact derivatives: add (Jdot - dV/dq)^T V.
                Dc = np.zeros((K, 2, n), dtype=dt)
                Dc[0] = D_b
                if Mi:
                    Dc[2:] = vi[:, None, None] * ez_a[None]
                    Dc[rows, 0, cols] -= phid * ez[0]
                    Dc[rows, 1, cols] -= phid * ez[1]
                Df = Dc.reshape(K, 2 * n)
                Vc = (Jf.reshape(2 * K, n) @ v).reshape(K, 2)
                h += Df.reshape(2 * K, n).T @ (link.Q @ Vc).reshape(2 * K)
                D_b = (link.b_tip @ Df).reshape(2, n)
            A_b = link.b_tip @ Ac
        J_b = (link.b_tip @ Jf).reshape(2, n)
        a[sl] += link.slope
    return M, h


@_ObjectMath
def ArmInertialTerms(params: FlexibleArmParams, q, v, base: FloatingBase | None = None):
    """Mass matrix and Coriolis/centrifugal terms of the arm, optionally on a moving base.

    ``KE = 1/2 v^T M(q) v`` and ``d/dt dKE/dv - dKE/dq = M vdot + H(q, v)``.

    Parameters
    ----------
    params : FlexibleArmParams
    q, v : (n,) arrays of float, AutoDiffXd or Expression
        Coordinates and velocities; without ``base`` the arm's layout (module docstring), with
        ``base`` the base's ``(x0, y0, theta0)`` first: ``n = 3 + N + sum M_i``.
    base : FloatingBase or None
        ``None``: the hub of link 1 is fixed at the origin and ``theta_1`` is measured from the
        world x axis.

    Returns
    -------
    M : (n, n) array
        Symmetric positive (semi)definite mass matrix of the links, hubs and tip masses
        [kg, kg m, kg m^2] (the base body's own inertia is excluded).
    H : (n,) array
        Velocity-product terms (no stiffness, damping or input).
    """
    chain = _Chain(params, base is not None)
    q = _AsVector(q, chain.n, "q")
    v = _AsVector(v, chain.n, "v")
    return _Inertial(chain, q, v, base, True)


# --------------------------------------------------------------------------------------------
# The model's equations, functions of (params, q, v)
# --------------------------------------------------------------------------------------------


@_ObjectMath
def MassMatrix(params: FlexibleArmParams, q) -> np.ndarray:
    """Mass matrix ``M(q)`` (6.21), symmetric positive definite.

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like of float, AutoDiffXd or Expression
        Generalized coordinates ``[theta, q_flex]`` [rad, m].

    Returns
    -------
    (n, n) ndarray
        [kg m^2 on the angles, kg on the modal coordinates, kg m mixed].
    """
    chain = _Chain(params, False)
    q = _AsVector(q, chain.n, "q")
    return _Inertial(chain, q, np.zeros(chain.n), None, False)[0]


@functools.lru_cache(maxsize=256)
def _StiffnessDamping(params: FlexibleArmParams):
    chain = _Chain(params, False)
    K = np.zeros((chain.n, chain.n))
    C = np.zeros((chain.n, chain.n))
    for link in chain.links:
        sl = slice(link.q0, link.q0 + link.M)
        K[sl, sl] = link.modes.stiffness_matrix
        C[sl, sl] = link.alpha_d * link.modes.stiffness_matrix
    K.setflags(write=False)
    C.setflags(write=False)
    return K, C


def StiffnessMatrix(params: FlexibleArmParams) -> np.ndarray:
    """Stiffness matrix ``K`` (6.22)-(6.23): zero on the joint angles, ``K_q`` (6.15)-(6.16) blocks.

    Parameters
    ----------
    params : FlexibleArmParams

    Returns
    -------
    (n, n) ndarray
        Read-only [N/m on the modal coordinates].
    """
    return _StiffnessDamping(params)[0]


def DampingMatrix(params: FlexibleArmParams) -> np.ndarray:
    """Rayleigh damping matrix ``C = alpha_d K`` (6.26)-(6.27).

    Parameters
    ----------
    params : FlexibleArmParams

    Returns
    -------
    (n, n) ndarray
        Read-only [N s/m on the modal coordinates].
    """
    return _StiffnessDamping(params)[1]


@_ObjectMath
def BiasTerm(params: FlexibleArmParams, q, v) -> np.ndarray:
    """``c(q, v) = H(q, v) + K q + C v`` so that ``M(q) vdot + c(q, v) = B u`` (6.29).

    Parameters
    ----------
    params : FlexibleArmParams
    q, v : (n,) array_like of float, AutoDiffXd or Expression
        Coordinates [rad, m] and their rates [rad/s, m/s].

    Returns
    -------
    (n,) ndarray
        [N m on the joint angles, N on the modal coordinates].
    """
    chain = _Chain(params, False)
    q = _AsVector(q, chain.n, "q")
    v = _AsVector(v, chain.n, "v")
    K, C = _StiffnessDamping(params)
    return _Inertial(chain, q, v, None, True)[1] + K @ q + C @ v


@functools.lru_cache(maxsize=256)
def _InputOutputMatrices(params: FlexibleArmParams):
    chain = _Chain(params, False)
    B = np.zeros((chain.n, chain.N))
    Cy = np.zeros((chain.N, chain.n))
    for i, link in enumerate(chain.links):
        B[link.theta, i] = 1.0
        Cy[i, link.theta] = 1.0
        Cy[i, link.q0:link.q0 + link.M] = link.modes.tip_value / link.modes.l
    B.setflags(write=False)
    Cy.setflags(write=False)
    return B, Cy


def InputMatrix(params: FlexibleArmParams) -> np.ndarray:
    """Torque distribution matrix ``B_u = [I_N; 0]`` (6.24).

    Parameters
    ----------
    params : FlexibleArmParams

    Returns
    -------
    (n, N) ndarray
        Read-only.
    """
    return _InputOutputMatrices(params)[0]


def OutputMatrix(params: FlexibleArmParams) -> np.ndarray:
    """Output matrix ``D = [I_N, D_2]`` of the small-deflection output (6.32)-(6.33).

    ``D_2`` holds ``phi_ij(l_i) / l_i`` (the tip deflection over the link length).

    Parameters
    ----------
    params : FlexibleArmParams

    Returns
    -------
    (N, n) ndarray
        Read-only [1/m on the modal coordinates].
    """
    return _InputOutputMatrices(params)[1]


@_ObjectMath
def TipAngles(params: FlexibleArmParams, q) -> np.ndarray:
    """The output ``y``: (6.32) ``theta + D_2 q`` for ``output="linear"``, (6.30) for ``"arctan"``.

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like of float, AutoDiffXd or Expression
        Generalized coordinates [rad, m].

    Returns
    -------
    (N,) ndarray
        Tip angles [rad].
    """
    chain = _Chain(params, False)
    q = _AsVector(q, chain.n, "q")
    Cy = OutputMatrix(params)
    if params.output == "linear":
        return Cy @ q
    theta = q[chain.nb:chain.nb + chain.N]
    ratio = Cy[:, chain.N:] @ q[chain.N:]
    return theta + np.arctan(ratio)


def _SolveGeneric(A, b):
    """Solve ``A x = b`` for object arrays by Gaussian elimination without pivoting (A SPD)."""
    A = np.array(A, dtype=object)
    x = np.array(b, dtype=object)
    n = x.shape[0]
    for k in range(n - 1):
        f = A[k + 1:, k] / A[k, k]
        A[k + 1:, k + 1:] -= np.outer(f, A[k, k + 1:])
        x[k + 1:] -= f * x[k]
    for k in range(n - 1, -1, -1):
        x[k] = (x[k] - A[k, k + 1:] @ x[k + 1:]) / A[k, k]
    return x


@_ObjectMath
def ForwardDynamics(params: FlexibleArmParams, q, v, u) -> np.ndarray:
    """Accelerations ``vdot = M(q)^-1 (B u - c(q, v))`` (6.29).

    Parameters
    ----------
    params : FlexibleArmParams
    q, v : (n,) array_like of float, AutoDiffXd or Expression
        Coordinates [rad, m] and rates [rad/s, m/s].
    u : (N,) array_like
        Joint torques [N m].

    Returns
    -------
    (n,) ndarray
        [rad/s^2, m/s^2].
    """
    chain = _Chain(params, False)
    q = _AsVector(q, chain.n, "q")
    v = _AsVector(v, chain.n, "v")
    u = _AsVector(u, chain.N, "u")
    K, C = _StiffnessDamping(params)
    M, h = _Inertial(chain, q, v, None, True)
    rhs = InputMatrix(params) @ u - (h + K @ q + C @ v)
    if M.dtype == object or rhs.dtype == object:
        return _SolveGeneric(M, rhs)
    return np.linalg.solve(M, rhs)


@_ObjectMath
def KineticEnergy(params: FlexibleArmParams, q, v):
    """Kinetic energy ``1/2 v^T M(q) v`` (6.21).

    Parameters
    ----------
    params : FlexibleArmParams
    q, v : (n,) array_like
        Coordinates [rad, m] and rates [rad/s, m/s].

    Returns
    -------
    scalar
        [J].
    """
    v = _AsVector(v, _Chain(params, False).n, "v")
    return 0.5 * (v @ (MassMatrix(params, q) @ v))


@_ObjectMath
def PotentialEnergy(params: FlexibleArmParams, q):
    """Elastic energy ``1/2 q^T K q`` (6.20); there is no gravity.

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like
        Generalized coordinates [rad, m].

    Returns
    -------
    scalar
        [J].
    """
    q = _AsVector(q, _Chain(params, False).n, "q")
    return 0.5 * (q @ (StiffnessMatrix(params) @ q))


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------


def _Frames(params, q, base_pose):
    """Per link: hub position, hub tangent angle; the positions (6.9)-(6.10)."""
    chain = _Chain(params, False)
    q = _AsVector(q, chain.n, "q")
    rb = np.array([base_pose[0], base_pose[1]], dtype=q.dtype if q.dtype == object else float)
    phi = base_pose[2]
    out = []
    for link in chain.links:
        phi = phi + q[link.theta]
        qi = q[link.q0:link.q0 + link.M]
        out.append((rb, phi, qi, link))
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-np.sin(phi), np.cos(phi)])
        w_tip = link.modes.tip_value @ qi
        rb = rb + link.modes.l * ez + w_tip * ew
        phi = phi + link.slope @ qi
    return out, rb


@_ObjectMath
def TipPositions(params: FlexibleArmParams, q, base_pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World positions of the link tips ``r_i(l_i)`` (6.9)-(6.10).

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like
        Generalized coordinates [rad, m].
    base_pose : (3,) array_like
        ``(x, y, angle)`` [m, m, rad] of link 1's hub frame (``theta_1`` is measured from
        ``angle``); the default is the fixed arm's.

    Returns
    -------
    (N, 2) ndarray
        [m], link 1 first.
    """
    frames, last = _Frames(params, q, base_pose)
    tips = [f[0] for f in frames[1:]] + [last]
    return np.array(tips)


@_ObjectMath
def LinkPolylines(params: FlexibleArmParams, q, num_points: int = 21,
                  base_pose=(0.0, 0.0, 0.0)) -> list[np.ndarray]:
    """Deformed shape of each link (6.9)-(6.10), for drawing and Meshcat.

    Parameters
    ----------
    params : FlexibleArmParams
    q : (n,) array_like
        Generalized coordinates [rad, m].
    num_points : int
        Points per link, at ``z = linspace(0, l_i, num_points)``.
    base_pose : (3,) array_like
        ``(x, y, angle)`` [m, m, rad] of link 1's hub frame.

    Returns
    -------
    list of (num_points, 2) ndarray
        World points ``r_i(z)`` [m] of each link, hub first.
    """
    frames, _ = _Frames(params, q, base_pose)
    out = []
    for rb, phi, qi, link in frames:
        z = np.linspace(0.0, link.modes.l, num_points)
        w = link.modes.phi(z).T @ qi if link.M else np.zeros(num_points)
        ez = np.array([np.cos(phi), np.sin(phi)])
        ew = np.array([-np.sin(phi), np.cos(phi)])
        out.append(rb[None, :] + z[:, None] * ez[None, :] + w[:, None] * ew[None, :])
    return out


# --------------------------------------------------------------------------------------------
# Linearizations
# --------------------------------------------------------------------------------------------


def LinearizeAtRest(params: FlexibleArmParams, q0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Linearization ``xdot = A x + B u``, ``y = C x`` about rest at ``q0`` (``v = 0``, ``u = 0``).

    ``q0`` must be an equilibrium (undeflected, ``q_flex = 0``, any ``theta``).  At rest the
    velocity-product terms have zero derivative, so ``A = [[0, I], [-M^-1 K, -M^-1 C]]``,
    ``B = [0; M^-1 B_u]`` and ``C = [dy/dq, 0]``.

    Parameters
    ----------
    params : FlexibleArmParams
    q0 : (n,) array_like
        Joint angles [rad] followed by zero deflections.

    Returns
    -------
    A : (2n, 2n) ndarray
    B : (2n, N) ndarray
    C : (N, 2n) ndarray

    Raises
    ------
    ValueError
        Non-zero deflection coordinates in ``q0``.
    """
    chain = _Chain(params, False)
    q0 = _AsVector(q0, chain.n, "q0")
    if np.any(q0[chain.N:] != 0):
        raise ValueError("LinearizeAtRest: q0 must have zero deflection coordinates")
    n = chain.n
    M = MassMatrix(params, q0)
    K, C = _StiffnessDamping(params)
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n, n)), np.eye(n)], [-Minv @ K, -Minv @ C]])
    B = np.vstack([np.zeros((n, chain.N)), Minv @ InputMatrix(params)])
    Cx = np.hstack([OutputMatrix(params), np.zeros((chain.N, n))])  # arctan: same slope at q=0
    return A, B, Cx


def LinearizedZeroDynamicsMatrices(params: FlexibleArmParams, y):
    """Matrices of the linearized zero dynamics ``A1 qddot + A2 qdot + A3 q = 0`` (6.54).

    From the reference dynamics (6.38)-(6.40) at the output equilibrium ``y`` (all derivatives
    zero, ``q = 0``, so ``theta = y``): ``A1 = M_1 = M_22 - M_21 D_2`` (6.39), ``A2 = M_2 = C_q``,
    ``A3 = M_3 = K_q`` (6.55)-(6.56).  ``A1`` is not symmetric.

    Parameters
    ----------
    params : FlexibleArmParams
    y : (N,) array_like
        Output (tip-angle) equilibrium [rad], e.g. ``[0, pi/2]``.

    Returns
    -------
    A1, A2, A3 : (m, m) ndarrays, ``m = sum_i M_i``
    """
    chain = _Chain(params, False)
    N = chain.N
    y = _AsVector(y, N, "y")
    q = np.concatenate([y, np.zeros(chain.n - N)])
    M = MassMatrix(params, q)
    K, C = _StiffnessDamping(params)
    D2 = OutputMatrix(params)[:, N:]
    A1 = M[N:, N:] - M[N:, :N] @ D2
    return A1, C[N:, N:].copy(), K[N:, N:].copy()


# --------------------------------------------------------------------------------------------
# The Drake system
# --------------------------------------------------------------------------------------------


@TemplateSystem.define("FlexibleArm_")
def FlexibleArm_(T):
    """Scalar-generic planar flexible arm ``M(q) vdot + c(q, v) = B u`` (thesis (6.29), (6.32)).

    .. pydrake_system::

        name: FlexibleArm
        input_ports:
        - u
        output_ports:
        - state
        - y

    Ports: ``u`` joint torques ``(N,)`` [N m]; ``state`` ``x = [q, v]`` ``(2n,)``; ``y`` tip angles
    ``(N,)`` [rad] (:func:`TipAngles`).  Continuous state ``x = [q, v]``.
    """

    class Impl(LeafSystem_[T]):
        """Planar flexible arm ``M(q) vdot + c(q, v) = B u`` (thesis (6.29), (6.32)).

        Ports: input ``u``, joint torques ``(N,)`` [N m]; outputs ``state``, ``x = [q, v]``
        ``(2 n,)``, and ``y``, tip angles ``(N,)`` [rad] (:func:`TipAngles`).  Continuous state
        ``x = [q, v]``.  Implements the mechanical protocol of
        :mod:`drake_stableinv.inversion.mechanical`.

        Parameters
        ----------
        params : FlexibleArmParams
            The arm (default: Table 6.1, two modes per link); kept by scalar conversion.

        Raises
        ------
        TypeError
            ``params`` is not a :class:`FlexibleArmParams` (e.g. a :class:`TwoLinkParams`:
            use its ``ToArmParams()``).
        """

        def _construct(self, params: FlexibleArmParams = FlexibleArmParams(), converter=None):
            LeafSystem_[T].__init__(self, converter)
            if not isinstance(params, FlexibleArmParams):
                raise TypeError(
                    "FlexibleArm: params must be FlexibleArmParams (use TwoLinkParams.ToArmParams)")
            self._params = params
            n, N = params.num_positions, params.num_links
            self._n, self._N = n, N
            self.DeclareContinuousState(n, n, 0)
            self._u_port = self.DeclareVectorInputPort("u", N)
            state_only = {self.all_state_ticket()}
            self._state_port = self.DeclareVectorOutputPort(
                "state", 2 * n, self._CalcState, prerequisites_of_calc=state_only)
            self._y_port = self.DeclareVectorOutputPort(
                "y", N, self._CalcY, prerequisites_of_calc=state_only)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other._params, converter=converter)

        # ---- ports ----
        def get_u_input_port(self):
            """The input port ``u``, joint torques ``(N,)`` [N m]."""
            return self._u_port

        def get_state_output_port(self):
            """The output port ``state``, ``x = [q, v]`` ``(2 n,)``."""
            return self._state_port

        def get_y_output_port(self):
            """The output port ``y``, tip angles ``(N,)`` [rad]."""
            return self._y_port

        # ---- calculations ----
        def DoCalcTimeDerivatives(self, context, derivatives):
            x = context.get_continuous_state_vector().CopyToVector()
            u = self._u_port.Eval(context)
            q, v = x[:self._n], x[self._n:]
            vdot = ForwardDynamics(self._params, q, v, u)
            derivatives.get_mutable_vector().SetFromVector(np.concatenate([v, vdot]))

        def _CalcState(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

        def _CalcY(self, context, output):
            x = context.get_continuous_state_vector().CopyToVector()
            output.SetFromVector(TipAngles(self._params, x[:self._n]))

        # ---- accessors and the mechanical protocol ----
        def params(self) -> FlexibleArmParams:
            """The parameters (kept by scalar conversion)."""
            return self._params

        def num_positions(self) -> int:
            """The number of generalized coordinates ``n = N + sum_i M_i``."""
            return self._n

        def MassMatrix(self, q):
            """:func:`MassMatrix` of this arm.

            Parameters
            ----------
            q : (n,) array_like
                Generalized coordinates [rad, m].

            Returns
            -------
            (n, n) ndarray
            """
            return MassMatrix(self._params, q)

        def BiasTerm(self, q, v):
            """:func:`BiasTerm` of this arm, ``c = H + K q + C v``.

            Parameters
            ----------
            q, v : (n,) array_like
                Coordinates [rad, m] and rates [rad/s, m/s].

            Returns
            -------
            (n,) ndarray
            """
            return BiasTerm(self._params, q, v)

        def InputMatrix(self):
            """:func:`InputMatrix` ``B_u`` ``(n, N)`` of this arm."""
            return InputMatrix(self._params)

        def OutputMatrix(self):
            """:func:`OutputMatrix` ``D`` ``(N, n)`` of this arm (the output's slope at
            ``q_flex = 0`` for ``output="arctan"``)."""
            return OutputMatrix(self._params)

    return Impl


FlexibleArm = FlexibleArm_[None]
